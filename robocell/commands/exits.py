"""The exit codes of every robocell command, in one place."""

from __future__ import annotations

from robocell.lfd.errors import RobocellError

#: Exit codes (the sysexits.h convention): 0 done, 1 the command ran and its check failed (a demo that did
#: not recover, a failed fault scenario), 2 usage (argparse), and for errors:
EXIT_BAD_INPUT = 65  # EX_DATAERR: the input failed a check, here or at a service
EXIT_NOT_FOUND = 66  # EX_NOINPUT: an unknown skill, demonstration, model version or file
EXIT_UNAVAILABLE = 69  # EX_UNAVAILABLE: no service answered in time, or it was busy
EXIT_INTERNAL = 70  # EX_SOFTWARE: a service failed on its own (internal_error)
EXIT_IO = 74  # EX_IOERR: a file could not be read or written (the operating system's reason, with its path)
#: Error codes of services' ErrorReplies that are not bad input.
_CODE_EXITS = {
    "not_found": EXIT_NOT_FOUND,
    "unavailable": EXIT_UNAVAILABLE,
    "busy": EXIT_UNAVAILABLE,
    "deadline_exceeded": EXIT_UNAVAILABLE,
    "internal_error": EXIT_INTERNAL,
    "remote_error": EXIT_INTERNAL,
}

EXIT_USAGE = 2  # as argparse: an option's value failed a check (the error's field names the option)


def exit_code_of(error: RobocellError) -> int:
    """The exit code for an error: usage (its field is a --option), not found, unavailable, internal, or
    else bad input."""
    if str(error.field or "").startswith("--"):
        return EXIT_USAGE
    return _CODE_EXITS.get(error.code, EXIT_BAD_INPUT)
