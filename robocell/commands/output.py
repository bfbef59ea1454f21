"""Writing what a command produces: one place, so every `--json` / `--plot` path behaves the same."""

from __future__ import annotations

import contextlib
import json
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


def prepare_output(path: str | Path) -> Path:
    """``path`` as a Path whose parent folder exists."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path
