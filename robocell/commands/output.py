"""Writing what a command produces: one place, so every `--json` / `--plot` path behaves the same."""

from __future__ import annotations

import contextlib
import json
import os
import sys
from pathlib import Path

#: The ``--json`` argument that means standard output.
STDOUT = "-"


def write_json(path: str | Path | None, data, label: str = "wrote") -> None:
    """Write ``data`` as indented JSON to ``path`` (parent folders made as needed), or to standard output
    when ``path`` is ``-``; nothing if path is None."""
    if path is None:
        return
    text = (data if isinstance(data, str) else json.dumps(data, indent=2, default=float)).rstrip("\n") + "\n"
    if str(path) == STDOUT:
        stream = _json_stream or sys.stdout
        stream.write(text)
        stream.flush()
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    print(f"{label} {path}")


# Standard output as it was before stdout_carries_json redirected print() to stderr.
_json_stream = None


@contextlib.contextmanager
def stdout_carries_json(args):
    """While a command runs with ``--json -``: its print() output goes to stderr and write_json to the real
    stdout, so that stdout is exactly one JSON document. Otherwise nothing changes."""
    global _json_stream
    if str(getattr(args, "json", None)) != STDOUT:
        yield
        return
    _json_stream = sys.stdout
    try:
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        _json_stream = None


def checked_output(path: str | Path | None, option: str, figure: bool = False) -> None:
    """Refuse, naming ``option``, an output file that cannot be written, before the work that fills it (a
    benchmark or a demo of minutes must not fail at its end): its folder is made, and a file not there yet is
    created and removed again. With ``figure`` its extension must be one matplotlib writes. None and ``-``
    (standard output) pass."""
    from robocell.lfd.errors import InputError

    if path is None or str(path) == STDOUT:
        return
    path = Path(path)
    if figure:
        from matplotlib.backend_bases import FigureCanvasBase

        formats = FigureCanvasBase.get_supported_filetypes()
        if path.suffix.lstrip(".").lower() not in formats:
            raise InputError(
                f"{option} {str(path)!r}: a figure is written as one of {', '.join('.' + f for f in sorted(formats))}",
                field=option,
                value=str(path),
            )
    try:
        prepare_output(path)
        if path.is_dir():
            raise IsADirectoryError(21, "is a folder, give a file", str(path))
        if not path.exists():
            path.open("x").close()
            path.unlink()
        elif not os.access(path, os.W_OK):
            raise PermissionError(13, "not writable", str(path))
    except OSError as exc:
        raise InputError(
            f"{option} {str(path)!r} cannot be written: {exc.strerror}", field=option, value=str(path)
        ) from None


def prepare_output(path: str | Path) -> Path:
    """``path`` as a Path whose parent folder exists."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path
