"""`robocell bench pose`: position and orientation errors of every method with 0 and 3 via-poses, planning time."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from robocell.commands.output import write_json
from robocell.data import RAIL_P01_DIR


def register_bench(sub) -> None:
    p = sub.add_parser("pose", help="orientation RMSE (geodesic) and via-pose misses per task and method, plan time")
    p.add_argument(
        "--data",
        type=Path,
        default=RAIL_P01_DIR,
        help="folder of task folders of CSV demos with t,x,y,z,qx,qy,qz,qw; default: vendored RAIL participant 1",
    )
    p.add_argument("--max-demos", type=int, default=5, help="the first min(N, available) demos of each task")
    p.add_argument("--points", type=int, default=100, help="aligned grid length and planned points")
    p.add_argument("--json", type=Path, help="write the figures as JSON here")
    p.set_defaults(func=run)


def run(args) -> int:
    from threadpoolctl import threadpool_limits

    from robocell.bench.pose import pose_benchmark

    with threadpool_limits(limits=1):
        result = pose_benchmark(
            args.data,
            max_demos=args.max_demos,
            n_points=args.points,
            progress=lambda text: print(text, file=sys.stderr, flush=True),
        )
    print(format_table(result))
    write_json(args.json, to_json(result))
    return 0


FIGURES = (
    ("position_rmse", "position RMSE, 0 via", ".3f"),
    ("orientation_rmse_rad", "orient. RMSE rad, 0 via", ".4f"),
    ("position_rmse_3via", "position RMSE, 3 via", ".3f"),
    ("orientation_rmse_rad_3via", "orient. RMSE rad, 3 via", ".4f"),
    ("via_position_miss_mm", "via miss mm", ".3f"),
    ("via_orientation_miss_deg", "via miss deg", ".3f"),
)


def to_json(result: dict) -> dict:
    tasks = {
        name: {"M": r["M"], "fit_s": r["fit_s"], **{key: r[key] for key, _, _ in FIGURES}}
        for name, r in result["tasks"].items()
    }
    return {
        "tasks": tasks,
        "timing": result["timing"],
        "joint_timing": result["joint_timing"],
        "load_average": list(os.getloadavg()),
    }


def format_table(result: dict) -> str:
    lines = []
    for name, r in result["tasks"].items():
        methods = list(r["position_rmse"])
        lines.append(f"{name} (M = {r['M']}, fit {r['fit_s']:.1f} s)")
        lines.append(f"  {'':<26}" + "".join(f"{m:>10}" for m in methods))
        for key, label, spec in FIGURES:
            lines.append(f"  {label:<26}" + "".join(f"{r[key][m]:>10{spec}}" for m in methods))
    timing = result["timing"]
    lines.append(f"plan through 3 via-poses at {timing['n_points']} points, best of repeats, one BLAS thread (ms)")
    methods = list(timing["pose_ms"])
    lines.append(f"  {'':<26}" + "".join(f"{m:>10}" for m in methods))
    lines.append(f"  {'position and orientation':<26}" + "".join(f"{timing['pose_ms'][m]:>10.2f}" for m in methods))
    lines.append(f"  {'positions only':<26}" + "".join(f"{timing['position_ms'][m]:>10.2f}" for m in methods))
    joints = result["joint_timing"]
    lines.append(
        f"joint trajectory of a {joints['n_points']}-pose path for {joints['robot']}: inverse kinematics "
        f"{joints['ik_ms']:.1f} ms, with time scaling {joints['trajectory_ms']:.1f} ms "
        f"(a {joints['duration_s']:.2f} s trajectory)"
    )
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    lines.append(f"load average {load} (a shared machine: compare the two rows, not absolute times)")
    return "\n".join(lines)
