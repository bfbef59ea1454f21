"""`robocell demo`: the whole cell story headless, on the embedded Zenoh router with the services as
processes: demonstrations -> store (MCAP) -> train -> obstacle-free run -> obstacle -> collision ->
AnomalyEvent -> recovery over Zenoh -> execution -> placed. Writes the JSON report, an MCAP log of the
run and a Figure-7-like PNG."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

DEFAULT_OUT_DIR = Path("out") / "demo"


def add_scenario_arguments(parser) -> None:
    """Scenario file and obstacle overrides, shared by the commands that build a cell."""
    parser.add_argument("--scenario", default=None, metavar="FILE",
                        help="scenario JSON (default cell_sim/scenarios/default.json)")
    parser.add_argument("--obstacle-xy", default=None, metavar="X,Y", help="obstacle centre on the table, m")
    parser.add_argument("--obstacle-size", default=None, metavar="L,W,H", help="obstacle size, m")
    parser.add_argument("--obstacle-yaw", type=float, default=None, metavar="RAD", help="obstacle yaw, rad")
    parser.add_argument("--no-obstacle", action="store_true", help="run without the obstacle")


def scenario_from_args(args):
    from cell_sim.scenario import DEFAULT_SCENARIO_FILE, load_scenario, with_overrides

    scenario = load_scenario(args.scenario or DEFAULT_SCENARIO_FILE)
    return with_overrides(scenario, obstacle_position=_numbers("--obstacle-xy", args.obstacle_xy, 2),
                          obstacle_size=_numbers("--obstacle-size", args.obstacle_size, 3),
                          obstacle_yaw=args.obstacle_yaw, no_obstacle=args.no_obstacle)


def register(sub) -> None:
    from cell_sim import VIA_SOURCES
    from schemas.messages import METHOD_NAMES

    parser = sub.add_parser("demo", help="run the whole bin-picking recovery story in PyBullet over Zenoh")
    add_scenario_arguments(parser)
    parser.add_argument("--json", default=None, metavar="OUT", help="write the report as JSON")
    parser.add_argument("--out", default=str(DEFAULT_OUT_DIR), metavar="DIR",
                        help=f"directory for the MCAP log, the figure and the stack's data (default {DEFAULT_OUT_DIR})")
    parser.add_argument("--gui", action="store_true", help="open the PyBullet GUI (needs a display)")
    parser.add_argument("--method", choices=METHOD_NAMES, default="mpgpr")
    parser.add_argument("--via", choices=VIA_SOURCES, default="corrective",
                        help="via-points from a corrective demonstration (as in the paper) or from the obstacle's "
                             "geometry")
    parser.add_argument("--in-process", action="store_true", help="call lfd directly instead of the services")
    parser.add_argument("--seed", type=int, default=0, help="seed of the demonstrator's variability")
    parser.set_defaults(func=run)


def run(args) -> int:
    from cell_sim.runlog import RunLog
    from cell_sim.story import InProcessLink, fresh_dir, run_story, story_figure

    started = time.perf_counter()
    scenario = scenario_from_args(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = RunLog(out / "run.mcap")
    progress = _printer(started)
    try:
        if args.in_process:
            story = run_story(scenario, InProcessLink(), method=args.method, via_source=args.via, seed=args.seed,
                              gui=args.gui, log=log, progress=progress)
            stack_note = None
        else:
            story, stack_note = _run_over_zenoh(scenario, args, fresh_dir(out / "stack"), log, progress)
    finally:
        log.close()
    figure = story_figure(story, out / "figure7.png") if story.nominal is not None and story.nominal.path else None
    report = story.summary()
    report["outputs"] = {"mcap": str(out / "run.mcap"), "mcap_messages": log.count,
                         "figure": str(figure) if figure else None, "stack": stack_note}
    report["wall_time_s"] = round(time.perf_counter() - started, 3)
    print_report(report)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
        print(f"report: {args.json}")
    recovered = report["recovered"]
    ok = report["nominal"]["collided"] and recovered["placed"] and not recovered["collided"]
    return 0 if ok or scenario.obstacle is None else 1


def _run_over_zenoh(scenario, args, stack_dir, log, progress):
    import zenoh

    from cell_sim.story import ZenohLink, run_story
    from schemas import AnomalyEvent
    from services.client import RobocellClient
    from services.launcher import start_stack
    from services.zenoh_session import Keys

    progress("starting the embedded Zenoh router and the services (skill store, learner, recovery) ...")
    with start_stack(stack_dir, processes=True) as stack:
        session = zenoh.open(stack.client_config())
        # A second session stands for whoever watches the cell: it shows the AnomalyEvent crossed the router.
        monitor = zenoh.open(stack.client_config())
        received = []
        try:
            subscriber = monitor.declare_subscriber(Keys(stack.cell).anomaly("*"),
                                                    lambda sample: received.append(sample.payload.to_bytes()))
            client = RobocellClient(session, stack.cell)
            story = run_story(scenario, ZenohLink(client), method=args.method, via_source=args.via, seed=args.seed,
                              gui=args.gui, log=log, progress=progress)
            deadline = time.monotonic() + 2.0
            while story.anomaly is not None and not received and time.monotonic() < deadline:
                time.sleep(0.01)
            subscriber.undeclare()
            stored = sorted(p.name for p in (stack_dir / "store").rglob("*.mcap"))
        finally:
            monitor.close()
            session.close()
        events = [AnomalyEvent.from_payload(raw) for raw in received]
        note = {"endpoint": stack.endpoint, "data_dir": str(stack_dir), "stored_demo_mcaps": len(stored),
                "anomaly_events_received": len(events),
                "anomaly_received_matches": bool(events) and events[0] == story.anomaly}
    return story, note


def print_report(report: dict) -> None:
    nominal, recovered, steps = report["nominal"], report["recovered"], report["steps_s"]
    print()
    print(f"method {report['method']}, via-points from {report['via_source']}, link {report['link']}")
    demos = report["demonstrations"]
    print(f"demonstrations: {len(demos)}, durations "
          f"{', '.join(format(d['duration_s'], '.2f') for d in demos)} s, all placed: {all(d['placed'] for d in demos)}")
    free = report["obstacle_free"]
    if free:
        print(f"without obstacle: placed {free['placed']}, contact {free['collided']}, "
              f"max tracking error {1000 * (free['max_tracking_error_m'] or 0):.1f} mm")
    if report["scenario"]["obstacle"] is None:
        print("no obstacle in this scenario: nothing to recover from")
    else:
        print(f"with obstacle, learned path: collided {nominal['collided']} "
              f"(stopped at t = {nominal['stop_time_s']} s: {nominal['detection']}); "
              f"AnomalyEvent published {nominal['anomaly_published']}")
    if recovered["status"] is not None:
        clearance = recovered["min_clearance_m"]
        print(f"recovery: {recovered['status']} ({recovered['reason']}); contact {recovered['collided']} "
              f"({recovered['contact_steps']} steps), placed {recovered['placed']}, min clearance "
              f"{'n/a' if clearance is None else f'{1000 * clearance:.1f} mm'}")
    print("time per step: " + ", ".join(f"{k} {v:.2f} s" for k, v in steps.items()))
    outputs = report["outputs"]
    if outputs.get("stack"):
        stack = outputs["stack"]
        print(f"over Zenoh ({stack['endpoint']}): store holds {stack['stored_demo_mcaps']} demonstration MCAP files; "
              f"AnomalyEvents received by a monitor session: {stack['anomaly_events_received']} "
              f"(identical to the one sent: {stack['anomaly_received_matches']})")
    print(f"MCAP log: {outputs['mcap']} ({outputs['mcap_messages']} messages); figure: {outputs['figure']}")
    print(f"wall time: {report['wall_time_s']:.1f} s")


def _printer(started: float):
    def progress(text: str) -> None:
        print(f"[{time.perf_counter() - started:6.1f} s] {text}", file=sys.stderr, flush=True)
    return progress


def _numbers(flag: str, text: str | None, count: int):
    from lfd.errors import InputError

    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != count:
        raise InputError(f"{flag} takes {count} comma-separated numbers, got {text!r}", field=flag, value=text)
    return values
