"""Writing what a command produces: one place, so every `--json` / `--plot` path behaves the same."""

from __future__ import annotations

import json
from pathlib import Path


def write_json(path: str | Path | None, data, label: str = "wrote") -> None:
    """Write ``data`` as indented JSON to ``path`` (parent folders made as needed); nothing if path is None."""
    if path is None:
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = data if isinstance(data, str) else json.dumps(data, indent=2, default=float)
    path.write_text(text.rstrip("\n") + "\n")
    print(f"{label} {path}")


def prepare_output(path: str | Path) -> Path:
    """``path`` as a Path whose parent folder exists."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path
