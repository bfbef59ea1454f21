"""`robocell bench scaling`: fit and plan time against demos, grid length, dimension and via-points."""

from __future__ import annotations

import sys
from pathlib import Path

from robocell.commands.output import write_json


def register_bench(sub) -> None:
    p = sub.add_parser("scaling", help="fit time against M, N, D and plan time against query points and via-points")
    p.add_argument("--json", type=Path, help="write the figures as JSON here")
    p.add_argument("--plot", type=Path, default=Path("out/scaling.png"), help="log-log figure (PNG)")
    p.add_argument("--demos", type=int, nargs="+", help="demo counts M (default 5 20 50)")
    p.add_argument("--points", type=int, nargs="+", help="grid lengths N (default 100 300 1000)")
    p.add_argument("--dims", type=int, nargs="+", help="dimensions D (default 3 6)")
    p.add_argument("--via", type=int, nargs="+", help="via-point counts (default 1 10 100)")
    p.add_argument("--repeats", type=int, default=20, help="plans per size; the best is reported")
    p.add_argument(
        "--compare",
        type=int,
        nargs=3,
        metavar=("M", "N", "D"),
        help="instead: fit one size's hyperparameters through the dense factor and the Kalman filter, side by side",
    )
    p.set_defaults(func=run_scaling)


def run_scaling(args) -> int:
    from threadpoolctl import threadpool_info, threadpool_limits

    from robocell.bench import scaling as bench

    def progress(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    options = {
        key: tuple(value)
        for key, value in (
            ("demo_counts", args.demos),
            ("grid_lengths", args.points),
            ("dimensions", args.dims),
            ("via_counts", args.via),
        )
        if value
    }
    with threadpool_limits(limits=1):
        progress("BLAS threads: " + ", ".join(f"{i['internal_api']}={i['num_threads']}" for i in threadpool_info()))
        if args.compare:
            progress("fitting through the dense factor, then through the Kalman filter ...")
            return print_comparison(bench.compare_likelihood_methods(*args.compare), args.json)
        figures = bench.scaling(repeats=args.repeats, progress=progress, **options)
    print(f"{'M':>4} {'N':>6} {'D':>3} | {'fit s':>8} | {'hyperparameters s':>17}")
    for row in figures["fit"]:
        print(f"{row['M']:>4} {row['N']:>6} {row['D']:>3} | {row['fit_s']:>8.3f} | {row['hyperparameters_s']:>17.3f}")
    print(f"{'query points':>12} {'via-points':>10} | {'MP-GPR plan ms':>14}")
    for row in figures["plan"]:
        print(f"{row['N']:>12} {row['n_via']:>10} | {row['plan_ms']:>14.3f}")
    e = figures["exponents"]
    print(f"fitted exponents of fit time: N^{e['N']:.2f} M^{e['M']:.2f} D^{e['D']:.2f} (least squares, log-log)")
    for target in figures["targets"]:
        verdict = "met" if target["met"] else "NOT met"
        print(f"target: {target['target']}: {target['value']:.3f} {target['unit']}, {verdict}")
    if not figures["targets"]:
        print("targets: not checked (their sizes were not run)")
    if args.plot:
        print(f"wrote {bench.plot_scaling(args.plot, figures)}")
    write_json(args.json, figures)
    return 0


def print_comparison(result: dict, json_path) -> int:
    print(f"hyperparameters of M = {result['M']}, N = {result['N']}, D = {result['D']}, one BLAS thread")
    for method in ("dense", "filter"):
        r = result[method]
        print(
            f"  {method:<6} {r['seconds']:8.2f} s  {r['iterations']:3d} iterations  log-likelihood "
            f"{r['log_likelihood']:.6f}  lengthscales {', '.join(f'{v:.5g}' for v in r['lengthscales'])} s"
        )
    dense, filtered = result["dense"], result["filter"]
    import numpy as np

    gap = max(np.max(np.abs(np.log(filtered[k]) - np.log(dense[k]))) for k in ("lengthscales", "noise"))
    print(
        f"  dense / filter time: {dense['seconds'] / filtered['seconds']:.2f}x;  log-likelihood difference "
        f"{filtered['log_likelihood'] - dense['log_likelihood']:.3g} nats;  largest relative hyperparameter "
        f"difference {np.expm1(gap):.2g}"
    )
    write_json(json_path, result)
    return 0
