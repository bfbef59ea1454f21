"""`robocell bench ...`: every benchmark prints its figures and can write them as JSON."""

from __future__ import annotations

import importlib

# Modules under robocell.commands that add `bench` subcommands via register_bench(subparsers).
BENCH_MODULES = [
    "bench_lfd",
    "bench_adapt",
    "bench_reach",
    "bench_services",
    "bench_cell",
    "bench_faults",
    "bench_pose",
    "bench_scaling",
    "bench_abuse",
    "bench_peers",
    "bench_fleet",
]


def register(sub) -> None:
    parser = sub.add_parser("bench", help="run a benchmark and print its figures")
    bench_sub = parser.add_subparsers(dest="bench", required=True)
    for name in BENCH_MODULES:
        importlib.import_module(f"robocell.commands.{name}").register_bench(bench_sub)
