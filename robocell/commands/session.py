"""What the commands that talk to a running cell share: the Zenoh session their options describe, and
where `robocell up` keeps its data and listens by default."""

from __future__ import annotations

import sys
from contextlib import contextmanager

DEFAULT_DATA_DIR = "robocell-data"


def default_endpoint() -> str:
    """Where `robocell up` listens by default."""
    from robocell.services.zenoh_session import DEFAULT_PORT, loopback_endpoint

    return loopback_endpoint(DEFAULT_PORT)


@contextmanager
def command_session(args):
    """A Zenoh session from the command's options (default: connect to `robocell up` on loopback)."""
    from robocell.services.zenoh_session import config_from_args, open_session

    session = open_session(config_from_args(args, default_connect=default_endpoint()), timeout=10.0)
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
