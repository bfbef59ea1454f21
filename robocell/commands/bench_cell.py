"""`robocell bench cell --seeds N`: generated obstacle scenarios recovered with every method in the
PyBullet cell; prints success rate, smallest clearance and deviation from the demos away from the obstacle."""

from __future__ import annotations

import sys

from robocell.commands.output import write_json


def register_bench(bench_sub) -> None:
    from robocell.cell_sim import VIA_SOURCES
    from robocell.schemas import METHOD_NAMES

    parser = bench_sub.add_parser("cell", help="recovery success in generated cell scenarios, per method")
    parser.add_argument("--seeds", type=int, default=10, help="number of generated scenarios (default 10)")
    parser.add_argument(
        "--seed-start",
        type=int,
        default=None,
        help="first scenario seed (default 1000: a range the code was not tuned on)",
    )
    parser.add_argument(
        "--via", choices=VIA_SOURCES, default="geometry", help="where the via-points come from (default geometry)"
    )
    parser.add_argument(
        "--methods", default=",".join(METHOD_NAMES), help="comma-separated methods (default %(default)s)"
    )
    parser.add_argument("--json", default=None, metavar="OUT", help="write the figures and every run as JSON")
    parser.set_defaults(func=run)


def run(args) -> int:
    from robocell.bench.cell import BENCH_METHODS, DEFAULT_SEED_START, run_bench
    from robocell.lfd.errors import InputError

    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    unknown = [m for m in methods if m not in BENCH_METHODS]
    if unknown or not methods:
        raise InputError(
            f"--methods must name some of {', '.join(BENCH_METHODS)}; got {args.methods!r}",
            field="--methods",
            value=args.methods,
        )
    if args.seeds < 1:
        raise InputError(f"--seeds must be at least 1, got {args.seeds}", field="--seeds", value=args.seeds)
    start = DEFAULT_SEED_START if args.seed_start is None else args.seed_start
    result = run_bench(
        args.seeds,
        seed_start=start,
        methods=methods,
        via_source=args.via,
        progress=lambda text: print(text, file=sys.stderr, flush=True),
    )
    print(format_table(result))
    write_json(args.json, result, label="figures:")
    return 0


def format_table(result: dict) -> str:
    seeds = result["seeds"]
    lines = [
        f"cell benchmark: {len(seeds)} generated scenarios (seeds {seeds[0]}..{seeds[-1]}), via-points from "
        f"{result['via_source']}; success = placed in the container and no contact after recovery",
        f"{'method':<7} {'success':>8} {'nominal hit':>11} {'placed':>7} {'contact':>8} {'min clr mm':>10} "
        f"{'med clr mm':>10} {'dev away mm':>11} {'band exc mm':>11} {'plan ms':>8}  faults",
    ]

    def mm(value):
        return "-" if value is None else f"{1000 * value:.1f}"

    for method, m in result["methods"].items():
        faults = ", ".join(f"{k} {v}" for k, v in m["faults"].items()) or "-"
        plan = "-" if m["median_plan_ms"] is None else f"{m['median_plan_ms']:.1f}"
        lines.append(
            f"{method:<7} {m['success_rate']:>8.0%} {m['nominal_collided_rate']:>11.0%} "
            f"{m['placed_rate']:>7.0%} {m['contact_rate']:>8.0%} {mm(m['min_clearance_m']):>10} "
            f"{mm(m['median_clearance_m']):>10} {mm(m['mean_deviation_away_m']):>11} "
            f"{mm(m['max_band_excess_away_m']):>11} {plan:>8}  {faults}"
        )
    lines.append(f"training {result['train_s']:.1f} s, total {result['wall_s']:.1f} s")
    return "\n".join(lines)
