"""`robocell bench cell --seeds N`: generated obstacle scenarios recovered with every method in the
PyBullet cell; prints success rate, smallest clearance and deviation from the demos away from the obstacle,
and with the cameras (--via perception, --detect precontact) the estimate's error, the time per frame and
the pre-contact stops."""

from __future__ import annotations

import json
import sys

from robocell.commands.options import comma_names
from robocell.commands.output import write_json


def register_bench(bench_sub) -> None:
    from robocell.cell_sim import DETECT_MODES, POSE_MODES, VIA_SOURCES
    from robocell.cell_sim.scenario import SCENARIO_KINDS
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
    parser.add_argument(
        "--detect", choices=DETECT_MODES, default="contact", help="how the cell notices the obstacle (default contact)"
    )
    parser.add_argument(
        "--kinds",
        default=None,
        help=f"comma-separated scenario kinds, cycled with the seed (of {', '.join(SCENARIO_KINDS)}; default: "
        "all of them with the cameras, blocking only without)",
    )
    parser.add_argument(
        "--pose",
        default="full",
        help=f"comma-separated pose modes, each run on the same scenarios (of {', '.join(POSE_MODES)}; default "
        "full: the skill's orientations and the received joint trajectory; position: positions only, the cell's IK)",
    )
    parser.add_argument(
        "--via-from",
        choices=("demos", "own"),
        default="demos",
        help="the path the via-points and the back-off point follow: demos (the demos' mean, the same for every "
        "method; default) or own (each method's own learned path, as robocell demo)",
    )
    parser.add_argument("--demo-seed", type=int, default=0, help="seed of the recorded demonstrations (default 0)")
    parser.add_argument(
        "--demos-cache",
        default=None,
        metavar="DIR",
        help="read the recorded demonstrations from DIR when there (one file per seed and scenario, its digest "
        "checked), else record them and write them there",
    )
    parser.add_argument("--json", default=None, metavar="OUT", help="write the figures and every run as JSON")
    parser.add_argument("--rows", default=None, metavar="OUT", help="append each run's row to this JSON-lines file")
    parser.add_argument("--plot", default=None, metavar="PNG", help="write the summary plot")
    parser.set_defaults(func=run)


def run(args) -> int:
    from robocell.lfd.errors import InputError
    from robocell.lfd.skill import METHODS as BENCH_METHODS  # the harness's; it needs pybullet (checked after)

    methods = comma_names(args.methods, "--methods", BENCH_METHODS, once=False)
    if args.seeds < 1:
        raise InputError(f"--seeds must be at least 1, got {args.seeds}", field="--seeds", value=args.seeds)
    kinds = _kinds(args)
    poses = _poses(args)
    from robocell.bench.cell import DEFAULT_SEED_START, run_bench  # after the checks: it needs pybullet

    start = DEFAULT_SEED_START if args.seed_start is None else args.seed_start
    rows_file = open(args.rows, "a") if args.rows else None  # noqa: SIM115 (closed below)
    try:
        result = run_bench(
            args.seeds,
            seed_start=start,
            methods=methods,
            via_source=args.via,
            detect=args.detect,
            kinds=kinds,
            poses=poses,
            via_from=args.via_from,
            demo_seed=args.demo_seed,
            demos_cache=args.demos_cache,
            progress=lambda text: print(text, file=sys.stderr, flush=True),
            on_row=(lambda row: print(json.dumps(row, default=float), file=rows_file, flush=True))
            if rows_file
            else (lambda row: None),
        )
    finally:
        if rows_file:
            rows_file.close()
    print(format_table(result))
    write_json(args.json, result, label="figures:")
    if args.plot:
        from robocell.bench.cell import summary_plot

        print(f"plot: {summary_plot(result, args.plot)}")
    return 0


def _kinds(args) -> tuple[str, ...]:
    from robocell.cell_sim.scenario import SCENARIO_KINDS

    if args.kinds is None:
        sensed = args.via == "perception" or args.detect == "precontact"
        return SCENARIO_KINDS if sensed else ("blocking",)
    return comma_names(args.kinds, "--kinds", SCENARIO_KINDS, once=False)


def _poses(args) -> tuple[str, ...]:
    from robocell.cell_sim import POSE_MODES

    return comma_names(args.pose, "--pose", POSE_MODES)


def format_table(result: dict) -> str:
    poses = result.get("poses", ["full"])
    tables = [_format_pose(result, pose, result.get("by_pose", {}).get(pose, result["methods"])) for pose in poses]
    return "\n".join(
        [_format_inputs(result)] + tables + [f"training {result['train_s']:.1f} s, total {result['wall_s']:.1f} s"]
    )


def _format_inputs(result: dict) -> str:
    """What every method was given: the demos (digest) and how far apart their via-points were."""
    recording = result.get("recording") or {}
    spread = result.get("via_spread") or {}
    gap = "-" if spread.get("max_m") is None else f"{1000 * spread['max_m']:.2f} mm"
    along = "the demos' mean path" if result.get("via_from") == "demos" else "each method's own path"
    return (
        f"demos: {recording.get('count')} (seed {recording.get('seed', '-')}, {recording.get('source')}), digest "
        f"{str(recording.get('digest'))[:16]}; via-points along {along}: largest spread between methods {gap}, "
        f"scenarios with via-points at other times {spread.get('scenarios_with_other_times', '-')}"
    )


def _format_pose(result: dict, pose: str, summary: dict) -> str:
    seeds = result["seeds"]
    lines = [
        f"cell benchmark, pose {pose}: {len(seeds)} generated scenarios (seeds {seeds[0]}..{seeds[-1]}), via-points "
        f"from {result['via_source']}; success = placed in the container and no contact after recovery; "
        "oriented = also at the slot's yaw within SLOT_YAW_TOLERANCE (10 deg)",
        f"{'method':<7} {'success':>8} {'oriented':>8} {'|yaw| deg':>9} {'nominal hit':>11} {'placed':>7} "
        f"{'contact':>8} {'min clr mm':>10} {'med clr mm':>10} {'dev away mm':>11} {'band exc mm':>11} "
        f"{'plan ms':>8}  faults",
    ]

    def mm(value):
        return "-" if value is None else f"{1000 * value:.1f}"

    for method, m in summary.items():
        faults = ", ".join(f"{k} {v}" for k, v in m["faults"].items()) or "-"
        plan = "-" if m["median_plan_ms"] is None else f"{m['median_plan_ms']:.1f}"
        yaw = "-" if m.get("median_abs_yaw_error_deg") is None else f"{m['median_abs_yaw_error_deg']:.1f}"
        lines.append(
            f"{method:<7} {m['success_rate']:>8.0%} {m.get('oriented_success_rate', 0.0):>8.0%} {yaw:>9} "
            f"{m['nominal_collided_rate']:>11.0%} "
            f"{m['placed_rate']:>7.0%} {m['contact_rate']:>8.0%} {mm(m['min_clearance_m']):>10} "
            f"{mm(m['median_clearance_m']):>10} {mm(m['mean_deviation_away_m']):>11} "
            f"{mm(m['max_band_excess_away_m']):>11} {plan:>8}  {faults}"
        )
    sensed = [(method, m) for method, m in summary.items() if m.get("estimate_error_mm")]
    if sensed or result.get("detect") == "precontact":
        lines.append(
            f"with the cameras (detection {result.get('detect')}, kinds {', '.join(result.get('kinds', []))}): "
            "estimate error median/p95 mm; no contact at all in blocking scenarios"
        )
        lines.append(
            f"{'method':<7} {'centre':>11} {'length':>11} {'width':>11} {'height':>11} {'frame ms':>9} "
            f"{'pre-stop':>8} {'false stop':>10} {'no contact':>10} {'stretched':>9} {'med dur s':>9}  routes"
        )
        for method, m in summary.items():
            errors = m.get("estimate_error_mm") or {}

            def both(key, errors=errors):
                e = errors.get(key)
                return "-" if e is None else f"{e['median']:.1f}/{e['p95']:.1f}"

            frame = "-" if m.get("perception_ms") is None else f"{m['perception_ms']['median']:.0f}"
            no_contact = m.get("no_contact_rate_blocking")
            false_stop = m.get("precontact_stop_rate_non_blocking")
            duration = m.get("median_stretched_duration_s")
            routes = ", ".join(f"{k} {v}" for k, v in m.get("routes", {}).items()) or "-"
            lines.append(
                f"{method:<7} {both('centre_mm'):>11} {both('length_mm'):>11} {both('width_mm'):>11} "
                f"{both('height_mm'):>11} {frame:>9} {m['precontact_stop_rate']:>8.0%} "
                f"{'-' if false_stop is None else format(false_stop, '.0%'):>10} "
                f"{'-' if no_contact is None else format(no_contact, '.0%'):>10} {m['stretched_runs']:>9} "
                f"{'-' if duration is None else format(duration, '.2f'):>9}  {routes}"
            )
    return "\n".join(lines)
