"""`robocell bench table1`, `bench viapoints` and `bench alignment`: the paper's benchmarks."""

from __future__ import annotations

import sys
from pathlib import Path

from robocell.commands.output import write_json
from robocell.data import RAIL_P01_DIR
from robocell.lfd.demos import load_demo_dir


def register_bench(sub) -> None:
    p = sub.add_parser("table1", help="RMSE and variability of MP-GPR, ProMP, KMP, GMR per task (paper Table 1)")
    p.add_argument(
        "--data",
        type=Path,
        default=RAIL_P01_DIR,
        help="folder of task folders of CSV demos (t,x,y,z,...); default: vendored RAIL participant 1",
    )
    p.add_argument("--json", type=Path, help="write the figures as JSON here")
    p.add_argument(
        "--plots", type=Path, default=Path("out/table1"), help="folder for one PNG per task (default out/table1)"
    )
    p.add_argument(
        "--max-demos", type=int, default=5, help="use the first min(N, available) demos per task (default 5)"
    )
    p.add_argument("--points", type=int, default=100, help="aligned samples per demo (N of eq. 9; default 100)")
    p.set_defaults(func=run_table1)
    v = sub.add_parser("viapoints", help="ms per added via-point: MP-GPR incremental, refit, faithful KMP")
    v.add_argument("--data", type=Path, default=RAIL_P01_DIR / "reaching", help="folder of CSV demos of one task")
    v.add_argument("--json", type=Path, help="write the figures as JSON here")
    v.add_argument("--via", type=int, default=42, help="number of via-points")
    v.add_argument("--points", type=int, default=100, help="query grid length")
    v.add_argument("--repeats", type=int, default=5, help="runs of each method; the best is reported")
    v.set_defaults(func=run_viapoints)
    a = sub.add_parser("alignment", help="RMSE floor (per-point mean of the aligned demos) per alignment and task")
    a.add_argument(
        "--data",
        type=Path,
        default=RAIL_P01_DIR,
        help="folder of task folders of CSV demos; default: vendored RAIL p01",
    )
    a.add_argument("--json", type=Path, help="write the figures as JSON here")
    a.add_argument("--max-demos", type=int, default=5, help="use the first min(N, available) demos per task")
    a.add_argument("--points", type=int, default=100, help="aligned samples per demo (N of eq. 9)")
    a.set_defaults(func=run_alignment)


def run_table1(args) -> int:
    from robocell.bench.paper import PAPER_TABLE1, table1
    from robocell.lfd.plots import plot_methods
    from robocell.lfd.skill import METHODS

    def progress(task, i, total):
        print(
            f"[{i + 1}/{total}] {task}: aligning, fitting GMM, MP-GPR hyperparameters, ProMP ...",
            file=sys.stderr,
            flush=True,
        )

    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):  # fit times comparable across machines and runs
        result = table1(args.data, max_demos=args.max_demos, progress=progress, n_points=args.points)
    tasks = result["tasks"]
    header = (
        f"{'task':<10}{'M':>3} | "
        + " ".join(f"{'RMSE ' + m:>12}" for m in METHODS)
        + " | "
        + " ".join(f"{'V ' + m:>10}" for m in METHODS)
        + f" | {'fit s':>6}"
    )
    print(header)
    print("-" * len(header))
    for name, r in tasks.items():
        print(
            f"{name:<10}{r['M']:>3} | "
            + " ".join(f"{r['rmse'][m]:>12.3f}" for m in METHODS)
            + " | "
            + " ".join(f"{r['variability'][m]:>10.3f}" for m in METHODS)
            + f" | {r['fit_s']:>6.2f}"
        )
        paper = PAPER_TABLE1.get(name)
        if paper:
            print(
                f"{'  paper':<10}{5:>3} | "
                + " ".join(f"{paper['rmse'][m]:>12.3f}" if m in paper["rmse"] else f"{'-':>12}" for m in METHODS)
                + " | "
                + " ".join(
                    f"{paper['variability'][m]:>10.3f}" if m in paper["variability"] else f"{'-':>10}" for m in METHODS
                )
                + " |"
            )
    print_variability_conventions(tasks, PAPER_TABLE1)
    if args.plots:
        for name, r in tasks.items():
            path = plot_methods(
                args.plots / f"{name}.png", f"{name} (M = {r['M']})", r["times"], r["demos"], r["plans"]
            )
            print(f"wrote {path}")
    write_json(
        args.json,
        {
            "tasks": {
                name: {
                    "M": r["M"],
                    "rmse": r["rmse"],
                    "variability": r["variability"],
                    "variability_conventions": r["conventions"],
                    "fit_s": r["fit_s"],
                }
                for name, r in tasks.items()
            }
        },
    )
    return 0


def _against(value: float, reference: float | None) -> str:
    """``value`` and its relative difference from ``reference`` (a paper figure), in a fixed width."""
    if reference is None:
        return f"{value:>7.3f} {'':>16}"
    return f"{value:>7.3f} ({reference:.3f}: {100 * (value / reference - 1):+6.1f} %)"


def print_variability_conventions(tasks: dict, paper_table: dict) -> None:
    """Which reported variance reproduces the paper's variability figures (relative differences)."""
    print()
    print("variability (eq. 10) of other covariances; in brackets the paper's figure it is compared with")
    header = (
        f"{'task':<10}{'M':>3} | {'2 x V promp (paper promp)':<27} | {'V gmr total (paper mpgpr)':<27} | "
        f"{'V sum h^2 C':>11} {'V sum h C':>10} {'mpgpr/total':>11} | {'mean max h':>10}"
    )
    print(header)
    print("-" * len(header))
    for name, r in tasks.items():
        c = r["conventions"]
        paper = paper_table.get(name, {}).get("variability", {})
        print(
            f"{name:<10}{r['M']:>3} | {_against(c['promp_two_sd'], paper.get('promp')):<27} | "
            f"{_against(c['gmr_total'], paper.get('mpgpr')):<27} | {c['squared_responsibilities']:>11.3f} "
            f"{c['gmr_within']:>10.3f} {100 * (r['variability']['mpgpr'] / c['gmr_total'] - 1):>+9.1f} % | "
            f"{c['mean_largest_responsibility']:>10.2f}"
        )
    print(
        "h = GMR responsibilities, C = conditional covariances; V mpgpr is the variability of sum h^2 C "
        "(the MP-GPR prior), V gmr total adds to sum h C the spread of the component means"
    )


def run_viapoints(args) -> int:
    from threadpoolctl import threadpool_info, threadpool_limits

    from robocell.bench.paper import NESTED_PHASES, PAPER_MS_PER_VIA, viapoint_timing
    from robocell.lfd.skill import learn_skill

    skill, _ = learn_skill(load_demo_dir(args.data, limit=5), n_points=args.points, learn_orientation=False)
    with threadpool_limits(limits=1):
        blas = ", ".join(f"{i['internal_api']}={i['num_threads']}" for i in threadpool_info())
        print(f"BLAS threads: {blas}", file=sys.stderr)
        r = viapoint_timing(skill, n_points=args.points, n_via=args.via, repeats=args.repeats)
    print(f"{r['n_via']} via-points added one at a time, mean and covariance at {r['n_points']} points after each")
    for name, ms in r["ms_per_via"].items():
        paper = PAPER_MS_PER_VIA.get(name)
        print(
            f"  {name:<12} {ms:9.3f} ms per via-point, best of {r['runs'][name]}"
            + (f"   (paper: {paper:.0f} ms)" if paper else "")
        )
    print("  where an incremental addition goes, us (timers around each phase; other: buffers, time check, reads):")
    for name, phases in r["addition_phases_us"].items():
        nested = "".join(f" (of which {phase} {phases[phase]:.1f})" for phase in NESTED_PHASES if phase in phases)
        print(
            f"    {name:<10} "
            + ", ".join(
                f"{phase} {us:.1f}" + (nested if phase == "factor_row" else "")
                for phase, us in phases.items()
                if phase not in NESTED_PHASES
            )
        )
    scales = r["mpgpr_pc_local_scales"]
    moves = [j for j in range(1, len(scales)) if scales[j] != scales[j - 1]]
    print(
        f"  mpgpr_pc's local scale s after each via-point: {scales[0]:.3g} at the first, then "
        + (", ".join(f"{scales[j]:.3g} from the {j + 1}th" for j in moves) if moves else "unchanged")
        + f" ({len(moves)} moves of the mode)"
    )
    target = r["target"]
    print(
        f"  target: MP-GPR incremental <= {target['mpgpr_ms_per_via']:g} ms per via-point: "
        + ("met" if target["met"] else "NOT met")
    )
    print(
        f"  KMP / MP-GPR incremental: {r['ratio']['kmp_over_mpgpr']:.1f}x;  refit / incremental: "
        f"{r['ratio']['refit_over_mpgpr']:.1f}x;  MP-GPR-PC / MP-GPR incremental: "
        f"{r['ratio']['mpgpr_pc_over_mpgpr']:.2f}x"
    )
    e = r["via_error_mm"]
    print(
        f"  via-point error at {r['via_variance_m2']:g} m^2 noise, {1e3 * r['offset_m']:.0f} mm offset: MP-GPR max "
        f"{e['mpgpr_max']:.3f} mm (mean {e['mpgpr_mean']:.3f}), KMP max {e['kmp_max']:.3f} mm"
    )
    print(
        "  MP-GPR max via-point error by via-point variance: "
        + ", ".join(f"{v} m^2: {mm:.3f} mm" for v, mm in r["mpgpr_max_error_mm_by_via_variance"].items())
    )
    write_json(args.json, r)
    return 0


def run_alignment(args) -> int:
    from robocell.bench.paper import ALIGNMENTS, alignment_floors
    from robocell.lfd.align import DEFAULT_STEP_PATTERN

    result = alignment_floors(args.data, max_demos=args.max_demos, n_points=args.points)
    print(f"RMSE floor (eq. 9 of the per-point mean of the aligned demos) by alignment; used: {DEFAULT_STEP_PATTERN}")
    header = f"{'task':<10}{'M':>3} | " + " ".join(f"{name:>12}" for name in ALIGNMENTS)
    print(header)
    print("-" * len(header))
    for name, r in result["tasks"].items():
        print(f"{name:<10}{r['M']:>3} | " + " ".join(f"{r['floor'][a]:>12.3f}" for a in ALIGNMENTS))
    write_json(args.json, result)
    return 0
