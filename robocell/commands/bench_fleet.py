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
    p.add_argument(
        "--ask",
        choices=("one", "every"),
        nargs="+",
        default=["one"],
        help="how a client asks the replicas, one run for each: one live replica per request (default), or "
        "every replica at once, the first good reply taken (the baseline)",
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
    figures = fleet(args.cells, args.routers, tuple(args.replicas), args.seconds, asks=tuple(args.ask))
    print(f"fleet: {args.cells} cells over {args.routers} linked routers, {args.seconds:g} s per run")
    header = (
        f"{'replicas':>8} | {'ask':>5} | {'qps':>7} | {'p50 ms':>7} | {'p99 ms':>7} | {'errors':>6} | "
        f"{'qps/cell min..max':>17} | {'ratio':>5} | {'cores busy':>10} | {'service CPU ms/req':>18} | load"
    )
    print(header)
    print("-" * len(header))
    base = {}  # the first run of each way of asking: the ratios' reference
    for row in figures["runs"]:
        per_cell = [cell["qps"] for cell in row["per_cell"].values()]
        cpu = row["cpu"]
        base.setdefault(row["ask"], row["qps"])
        print(
            f"{row['replicas']:>8} | {row['ask']:>5} | {row['qps']:>7.0f} | {row['p50_ms']:>7.1f} | "
            f"{row['p99_ms']:>7.1f} | {row['errors']:>6} | {min(per_cell):>8.1f}..{max(per_cell):<8.1f} | "
            f"{row['qps'] / base[row['ask']]:>5.2f} | "
            f"{cpu['cores_busy']:>10.2f} | {cpu['service_ms_per_request']:>18.2f} | {cpu['load_average_1min']:.1f}"
        )
    write_json(args.json, figures)
    return 0
