"""The `robocell` command: one subcommand module per concern under robocell/commands/.

Each module exposes ``register(subparsers)``, which adds its parser(s) and sets ``func`` to a callable
taking the parsed namespace and returning an exit code. Every module is imported to build the parser, so
each keeps its heavy imports (pybullet, zenoh) inside the functions that run a command.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from robocell import __version__
from robocell.commands.exits import EXIT_IO, exit_code_of
from robocell.commands.output import checked_output, stdout_carries_json
from robocell.lfd.errors import RobocellError

# Modules under robocell.commands, each registering its subcommands (`robocell --help` lists them).
COMMAND_MODULES = ("up", "serve", "import_", "record", "train", "recover", "skills", "health", "bench", "demo", "ros2")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="robocell",
        description="Learn robot anomaly-recovery skills (MP-GPR) from a few demonstrations and serve recovery "
        "paths over Zenoh.",
    )
    parser.add_argument("--version", action="version", version=f"robocell {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for module_name in COMMAND_MODULES:
        importlib.import_module(f"robocell.commands.{module_name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if isinstance(getattr(args, "cell", None), str):  # every key expression holds it: one chunk, no wildcard
            from robocell.commands.options import name_option

            name_option(args.cell, "--cell")
        checked_output(getattr(args, "json", None), "--json")
        checked_output(getattr(args, "plot", None), "--plot", figure=True)
        with stdout_carries_json(args):
            return int(args.func(args) or 0)
    except RobocellError as exc:
        print(f"robocell: error: {exc}", file=sys.stderr)
        return exit_code_of(exc)
    except OSError as exc:  # a path the user gave that cannot be read or written: the OS says why, with the path
        print(f"robocell: error: {exc}", file=sys.stderr)
        return EXIT_IO
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
