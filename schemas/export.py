"""Export the JSON Schema of every message to schemas/json/ (``python -m robocell.schemas.export [--check]``).

Non-Python clients (Rust, C++, the zenoh CLI) validate against these files; tests/schemas/test_schemas.py fails
when they disagree with the models.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from robocell.schemas.messages import ALL_MESSAGES

JSON_DIR = Path(__file__).resolve().parent / "json"


def json_schemas() -> dict[str, str]:
    """File name -> JSON Schema text (sorted keys, trailing newline) for every message."""
    texts = {}
    for name, cls in ALL_MESSAGES.items():
        schema = cls.model_json_schema(mode="validation")
        schema["$id"] = f"https://robocell.invalid/schemas/{name}.json"
        texts[f"{name}.json"] = json.dumps(schema, indent=2, sort_keys=True) + "\n"
    return texts


def export_json_schemas(directory: Path = JSON_DIR) -> list[Path]:
    """Write every schema to ``directory``; remove stale .json files there. Returns the written paths."""
    directory.mkdir(parents=True, exist_ok=True)
    texts = json_schemas()
    for stale in directory.glob("*.json"):
        if stale.name not in texts:
            stale.unlink()
    written = []
    for name, text in texts.items():
        path = directory / name
        path.write_text(text)
        written.append(path)
    return written


def stale_schema_files(directory: Path = JSON_DIR) -> list[str]:
    """Names of files in ``directory`` that are missing, extra or differ from the models."""
    texts = json_schemas()
    present = {p.name for p in directory.glob("*.json")}
    stale = sorted(present - set(texts))
    for name, text in texts.items():
        path = directory / name
        if not path.exists() or path.read_text() != text:
            stale.append(name)
    return stale


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m robocell.schemas.export", description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only report files that disagree with the models")
    parser.add_argument("--dir", type=Path, default=JSON_DIR)
    args = parser.parse_args(argv)
    if args.check:
        stale = stale_schema_files(args.dir)
        for name in stale:
            print(f"stale: {args.dir / name}")
        return 1 if stale else 0
    for path in export_json_schemas(args.dir):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
