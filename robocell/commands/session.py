"""What the commands that talk to a running cell share: the Zenoh session their options describe, and
where `robocell up` keeps its data and listens by default."""

from __future__ import annotations

import sys
from contextlib import contextmanager

DEFAULT_DATA_DIR = "robocell-data"
#: How long a command waits for its router by default, seconds: the processes of a cell may start in any order.
DEFAULT_ROUTER_WAIT_S = 10.0


def default_endpoint() -> str:
    """Where `robocell up` listens by default."""
    from robocell.services.zenoh_session import DEFAULT_PORT, loopback_endpoint

    return loopback_endpoint(DEFAULT_PORT)


def add_session_arguments(parser) -> None:
    """The options of a command that talks to a running cell: the Zenoh options every robocell process takes
    (services.zenoh_session.add_zenoh_arguments) and --wait, how long to wait for the router."""
    from robocell.services.zenoh_session import add_zenoh_arguments

    add_zenoh_arguments(parser)
    parser.add_argument(
        "--wait",
        type=float,
        default=DEFAULT_ROUTER_WAIT_S,
        metavar="S",
        help=f"how long to wait for the router before giving up (default {DEFAULT_ROUTER_WAIT_S:g} s)",
    )


@contextmanager
def command_session(args):
    """A Zenoh session from the command's options (default: connect to `robocell up` on loopback), waiting
    ``--wait`` seconds for the router."""
    from robocell.lfd.errors import InputError
    from robocell.services.zenoh_session import config_from_args, open_session

    if not args.wait > 0:  # also NaN
        raise InputError(
            f"--wait must be a positive number of seconds, got {args.wait}", field="--wait", value=args.wait
        )
    session = open_session(config_from_args(args, default_connect=default_endpoint()), timeout=args.wait)
    try:
        yield session
    finally:
        session.close()


def progress(done: int, total: int, what: str) -> None:
    """``what: done/total`` updated in place on a terminal's stderr; nothing when stderr is a file or a
    pipe (a log gets no carriage returns)."""
    if not sys.stderr.isatty():
        return
    end = "\n" if done == total else ""
    print(f"\r{what}: {done}/{total}", end=end, file=sys.stderr, flush=True)
