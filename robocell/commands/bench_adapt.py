"""`robocell bench adapt`: leave one demo out, plan through via-points taken from it, score every method."""

from __future__ import annotations

import sys
from pathlib import Path

from robocell.commands.options import comma_numbers
from robocell.commands.output import write_json
from robocell.data import RAIL_P01_DIR


def register_bench(sub) -> None:
    p = sub.add_parser(
        "adapt", help="leave-one-out adaptation: error to the left-out demo through its via-points, prior coverage"
    )
    p.add_argument(
        "--data",
        type=Path,
        default=RAIL_P01_DIR,
        help="folder of task folders of CSV demos (t,x,y,z,...); default: vendored RAIL participant 1",
    )
    p.add_argument("--via", default="1,3,5", help="comma-separated via-point counts (default %(default)s)")
    p.add_argument("--max-demos", type=int, default=6, help="leave one out over the first min(N, available) demos")
    p.add_argument("--points", type=int, default=100, help="aligned grid length")
    p.add_argument(
        "--joint-alignment",
        action="store_true",
        help="align all demos together before leaving one out (the left-out demo leaks into the training "
        "alignment; only to compare with figures measured that way)",
    )
    p.add_argument(
        "--pc-reach",
        type=float,
        help="mpgpr_pc reach as a fraction of the duration (default lfd.mpgpr_pc.DEFAULT_REACH_FRACTION)",
    )
    p.add_argument(
        "--pc-criterion",
        choices=("adaptation", "adaptation_mixture", "likelihood"),
        default="adaptation",
        help="how mpgpr_pc's weights are fitted (default %(default)s)",
    )
    p.add_argument(
        "--pc-mixture",
        choices=("evidence", "none"),
        default="evidence",
        help="mpgpr_pc's local scale: chosen per request by the via-points' evidence among "
        "lfd.mpgpr_pc.LOCAL_SCALE_MIXTURE, or none (the fitted Gaussian prior); default %(default)s",
    )
    p.add_argument(
        "--pc-amplitude",
        choices=("student", "gaussian"),
        default="student",
        help="the leave-one-out predictive that scales mpgpr_pc's band (lfd.mpgpr_pc.AMPLITUDES; default %(default)s)",
    )
    p.add_argument(
        "--pc-scale-prior",
        choices=("fixed", "dof", "weights"),
        default="fixed",
        help="the prior on mpgpr_pc's local scale members: the inverse-gamma with nu = 1 (fixed), or learned from "
        "each training set's inner leave-one-out via-points (dof: nu; weights: categorical, by EM); "
        "lfd.mpgpr_pc.SCALE_PRIORS, default %(default)s",
    )
    p.add_argument("--json", type=Path, help="write the figures as JSON here")
    p.add_argument("--plots", type=Path, help="folder for one PNG per task (first fold, 3 via-points or the first)")
    p.set_defaults(func=run)


def run(args) -> int:
    from threadpoolctl import threadpool_limits

    from robocell.bench.adapt import adapt_benchmark, plot_folds, plot_task

    counts = comma_numbers(args.via, "--via", "positive integers", int, lambda n: n >= 1)
    with threadpool_limits(limits=1):
        result = adapt_benchmark(
            args.data,
            counts,
            max_demos=args.max_demos,
            n_points=args.points,
            joint=args.joint_alignment,
            learn_options=learn_options(args),
            progress=lambda text: print(text, file=sys.stderr, flush=True),
        )
    print(format_table(result))
    if args.plots:
        for name, r in result["tasks"].items():
            n = 3 if 3 in counts else counts[0]
            path = plot_task(
                args.plots / f"adapt_{name}.png", f"{name}: left-out demo 1 of {r['M']}, {n} via-points", r["figure"], n
            )
            print(f"wrote {path}")
        print(f"wrote {plot_folds(args.plots / 'adapt_folds.png', result, 3 if 3 in counts else counts[0])}")
    write_json(args.json, to_json(result))
    return 0


def learn_options(args) -> dict:
    """The learn_skill keyword arguments the mpgpr_pc options ask for."""
    from robocell.lfd.errors import InputError
    from robocell.lfd.mpgpr_pc import LOCAL_SCALE_MIXTURE, NO_MIXTURE

    options = {"pc_criterion": args.pc_criterion, "pc_amplitude": args.pc_amplitude}
    options["pc_scale_prior"] = args.pc_scale_prior
    options["pc_local_mixture"] = LOCAL_SCALE_MIXTURE if args.pc_mixture == "evidence" else NO_MIXTURE
    if args.pc_reach is not None:
        if not args.pc_reach > 0:
            raise InputError(
                f"--pc-reach must be positive (or inf), got {args.pc_reach!r}", field="--pc-reach", value=args.pc_reach
            )
        options["pc_reach_fraction"] = args.pc_reach
    return options


def to_json(result: dict) -> dict:
    return {
        "tasks": {
            name: {
                "M": r["M"],
                "alignment": r["alignment"],
                "n_via": {str(n): row for n, row in r["n_via"].items()},
                "band_width_cm": r["band_width_cm"],
                "folds": {
                    "rmse_cm": {str(n): row for n, row in r["folds"]["rmse_cm"].items()},
                    "pc": [
                        None if pc is None else {**pc, "local_scale": {str(n): s for n, s in pc["local_scale"].items()}}
                        for pc in r["folds"]["pc"]
                    ],
                },
            }
            for name, r in result["tasks"].items()
        }
    }


def format_table(result: dict) -> str:
    lines = []
    for name, r in result["tasks"].items():
        methods = list(r["band_width_cm"])
        lines.append(f"{name} (M = {r['M']}, leave one out, {r['alignment']} alignment)")
        lines.append(f"  {'':<22}" + "".join(f"{m:>10}" for m in methods))
        for n, row in r["n_via"].items():
            lines.append(f"  {f'RMSE cm, {n} via':<22}" + "".join(f"{row['rmse_cm'][m]:>10.2f}" for m in methods))
            lines.append(f"  {'  se over folds':<22}" + "".join(f"{row['rmse_se_cm'][m]:>10.2f}" for m in methods))
            lines.append(
                f"  {f'via miss mm, {n} via':<22}" + "".join(f"{row['via_miss_mm'][m]:>10.2f}" for m in methods)
            )
        row = next(iter(r["n_via"].values()))
        lines.append(f"  {'prior 2-sd coverage':<22}" + "".join(f"{row['coverage_2sd'][m]:>10.0%}" for m in methods))
        lines.append(f"  {'prior band width cm':<22}" + "".join(f"{r['band_width_cm'][m]:>10.2f}" for m in methods))
    return "\n".join(lines)
