"""`robocell bench reach`: mpgpr_pc's reach swept, leave-one-out error against the cell's deviation."""

from __future__ import annotations

import sys
from pathlib import Path

from robocell.commands.options import comma_names, comma_numbers
from robocell.commands.output import write_json
from robocell.data import RAIL_P01_DIR


def register_bench(sub) -> None:
    p = sub.add_parser("reach", help="mpgpr_pc's reach swept: leave-one-out error and the cell's deviation")
    p.add_argument("--data", type=Path, default=RAIL_P01_DIR, help="folder of task folders (default RAIL p01)")
    p.add_argument(
        "--fractions", default="0.05,0.1,0.2,0.5,inf", help="reach as fractions of the duration (default %(default)s)"
    )
    p.add_argument("--seeds", type=int, default=10, help="cell scenarios per reach (0: no cell runs)")
    p.add_argument(
        "--demos-cache",
        default=None,
        metavar="DIR",
        help="the cell's recorded demonstrations: read from DIR when there, else recorded and written there",
    )
    p.add_argument(
        "--variants",
        default="default",
        help="comma-separated mpgpr_pc variants run side by side (of bench.reach.VARIANTS: default = learn_skill's "
        "defaults, gaussian = no local scale mixture, gaussian_amplitude = the band scaled by the Gaussian "
        "leave-one-out likelihood; default %(default)s)",
    )
    p.add_argument("--json", type=Path, help="write the figures as JSON here")
    p.add_argument("--plot", type=Path, help="write the figure (PNG) here")
    p.set_defaults(func=run)


def parse_fractions(text: str) -> tuple[float, ...]:
    return comma_numbers(text, "--fractions", "positive numbers or inf", float, lambda v: v > 0)


def parse_variants(text: str) -> dict[str, dict]:
    from robocell.bench.reach import VARIANTS

    return {name: VARIANTS[name] for name in comma_names(text, "--variants", VARIANTS)}


def run(args) -> int:
    from threadpoolctl import threadpool_limits

    from robocell.bench.reach import adapt_along_reach, cell_along_reach, plot_reach

    fractions = parse_fractions(args.fractions)
    variants = parse_variants(args.variants)
    say = lambda text: print(text, file=sys.stderr, flush=True)  # noqa: E731
    with threadpool_limits(limits=1):
        adapt = {name: adapt_along_reach(args.data, fractions, progress=say, options=o) for name, o in variants.items()}
        cell = (
            cell_along_reach(fractions, seeds=args.seeds, progress=say, demos_cache=args.demos_cache, variants=variants)
            if args.seeds > 0
            else None
        )
    for name, tasks in adapt.items():
        print(f"mpgpr_pc {name}: reach / duration" + "".join(f"{f:>9g}" for f in fractions) + "     mpgpr")
        for task, r in tasks.items():
            print(f"LOO cm {task:<14} " + "".join(f"{v:>9.2f}" for v in r["mpgpr_pc"]) + f"{r['mpgpr']:>10.2f}")
            print(f"coverage {task:<12} " + "".join(f"{v:>9.0%}" for v in r["coverage_2sd"]))
    if cell is not None:
        print(format_cell(fractions, cell))
    if args.plot:
        print(f"wrote {plot_reach(args.plot, fractions, adapt, cell)}")
    finite = [f if f != float("inf") else None for f in fractions]  # JSON has no inf: None is reach = inf
    write_json(args.json, {"fractions": finite, "adapt": adapt, "cell": cell})
    return 0


def format_cell(fractions, cell: dict) -> str:
    """The cell's rows of the sweep: each mpgpr_pc variant per reach, then the reference planners (a column
    each)."""
    from robocell.bench.reach import REFERENCE_METHODS

    references = [m for m in REFERENCE_METHODS if m in cell]
    first = next(iter(cell["variants"].values()), [])
    spread = cell["via_spread"]["max_m"]
    lines = [
        f"cell ({first[0]['runs'] if first else 0} scenarios; demos digest {cell['recording']['digest'][:16]}; "
        f"via-points along the demos' mean, largest spread between runs "
        f"{'-' if spread is None else format(1000 * spread, '.2f')} mm)"
    ]

    def mm(summary, key):
        value = summary[key]
        return "-" if value is None else f"{1000 * value:.1f}"

    for name, rows in cell["variants"].items():
        lines.append(
            f"{'mpgpr_pc ' + name:<22}"
            + "".join(f"{f:>9g}" for f in fractions)
            + "".join(f"{m:>10}" for m in references)
        )
        for label, key in (
            ("dev away mm", "mean_deviation_away_m"),
            ("band excess away mm", "max_band_excess_away_m"),
            ("workspace margin mm", "min_workspace_margin_m"),
        ):
            lines.append(
                f"{'cell ' + label:<22}"
                + "".join(f"{mm(r, key):>9}" for r in rows)
                + "".join(f"{mm(cell[m], key):>10}" for m in references)
            )
        lines.append(
            f"{'cell success':<22}"
            + "".join(f"{r['success_rate']:>9.0%}" for r in rows)
            + "".join(f"{cell[m]['success_rate']:>10.0%}" for m in references)
        )
        for f, r in zip(fractions, rows):
            if r["faults"]:
                lines.append(f"faults mpgpr_pc {name} {f:g}: " + ", ".join(f"{k} {v}" for k, v in r["faults"].items()))
    for m in references:
        if cell[m]["faults"]:
            lines.append(f"faults {m}: " + ", ".join(f"{k} {v}" for k, v in cell[m]["faults"].items()))
    return "\n".join(lines)
