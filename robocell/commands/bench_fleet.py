"""`robocell bench fleet`: many simulated cells over linked Zenoh routers, with 1, 2, 4 recovery replicas
per cell (the harness is robocell.bench.fleet)."""

from __future__ import annotations

from pathlib import Path

from robocell.commands.output import write_json
from robocell.lfd.errors import InputError


def register_bench(sub) -> None:
    p = sub.add_parser(
        "fleet", help="simulated cells over linked Zenoh routers: qps, p50/p99, errors by recovery replica count"
    )
    p.add_argument("--cells", type=int, default=16, help="simulated cells, one client process each (default 16)")
    p.add_argument("--routers", type=int, default=2, help="Zenoh routers linked to each other (default 2)")
    p.add_argument(
        "--replicas",
        type=int,
        nargs="+",
        default=[1, 2, 4],
        help="recovery replicas per cell, one run for each count (default 1 2 4)",
    )
    p.add_argument("--seconds", type=float, default=20.0, help="measured duration of each run (default 20)")
    p.add_argument("--json", type=Path, metavar="OUT", help="write the figures as JSON here (- for stdout)")
    p.set_defaults(func=run)


def run(args) -> int:
    from robocell.bench.fleet import fleet

    for name in ("cells", "routers"):
        if getattr(args, name) < 1:
            raise InputError(
                f"--{name} must be at least 1, got {getattr(args, name)}", field=f"--{name}", value=getattr(args, name)
            )
    if min(args.replicas) < 1:
        raise InputError(
            f"--replicas must be at least 1, got {min(args.replicas)}", field="--replicas", value=args.replicas
        )
    if not args.seconds > 0:
        raise InputError(f"--seconds must be positive, got {args.seconds}", field="--seconds", value=args.seconds)
    figures = fleet(args.cells, args.routers, tuple(args.replicas), args.seconds)
    print(f"fleet: {args.cells} cells over {args.routers} linked routers, {args.seconds:g} s per run")
    header = f"{'replicas':>8} | {'qps':>7} | {'p50 ms':>7} | {'p99 ms':>7} | {'errors':>6} | {'qps/cell min..max':>17}"
    print(header)
    print("-" * len(header))
    base = figures["runs"][0]["qps"]
    for row in figures["runs"]:
        per_cell = [cell["qps"] for cell in row["per_cell"].values()]
        print(
            f"{row['replicas']:>8} | {row['qps']:>7.0f} | {row['p50_ms']:>7.1f} | {row['p99_ms']:>7.1f} | "
            f"{row['errors']:>6} | {min(per_cell):>8.1f}..{max(per_cell):<8.1f} x{row['qps'] / base:.2f}"
        )
    write_json(args.json, figures)
    return 0
