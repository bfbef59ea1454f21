"""The `robocell` command: one subcommand module per concern under robocell/commands/.

Each module exposes ``register(subparsers)``, which adds its parser(s) and sets ``func`` to a callable
taking the parsed namespace and returning an exit code. Modules are imported lazily by name so that a
command's heavy imports (pybullet, zenoh) cost nothing to the others.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from lfd.errors import RobocellError

# Subcommand -> module under robocell.commands that registers it.
COMMAND_MODULES = {
    "bench": "bench",
    "up": "services_cmd",
    "serve": "services_cmd",
    "import": "services_cmd",
    "record": "services_cmd",
    "train": "services_cmd",
    "recover": "services_cmd",
    "demo": "demo",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="robocell",
        description="Learn robot anomaly-recovery skills (MP-GPR) from a few demonstrations and serve recovery "
                    "paths over Zenoh.")
    sub = parser.add_subparsers(dest="command", required=True)
    for module_name in dict.fromkeys(COMMAND_MODULES.values()):
        try:
            module = importlib.import_module(f"robocell.commands.{module_name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"robocell.commands.{module_name}":
                raise
            continue  # command not built yet
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except RobocellError as exc:
        print(f"robocell: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
