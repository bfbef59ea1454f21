"""`robocell demo`: the whole cell story headless over Zenoh: demonstrations -> store (MCAP) -> train ->
obstacle-free run -> obstacle -> collision -> AnomalyEvent -> recovery over Zenoh -> execution -> placed.
Writes the JSON report, an MCAP log of the run and a Figure-7-like PNG.

By default it starts its own embedded router and the services as processes. With ``--zenoh-config``
or ``--connect`` it joins an external router instead (the docker-compose layout, or `robocell up`):
it waits for the services' liveliness tokens and runs the story through them with the rights of the
``cell`` identity only (acknowledged demonstration writes on ``robocell/<cell>/ingest/demos/...``, the
store's demonstration list, training and plan queries, putting and watching its anomalies; it never
reads a model: the learned mean path is a plan without via-points).
"""

from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path

from robocell.commands.output import write_json

DEFAULT_OUT_DIR = Path("out") / "demo"
#: How long an external router and its services may take to be reachable and alive, s (as long as
#: services.launcher gives the embedded ones: containers start in any order).
DEFAULT_WAIT_S = 60.0
#: How long the monitor session waits for the AnomalyEvent to come back through the router, s.
ANOMALY_ECHO_TIMEOUT_S = 2.0


def add_scenario_arguments(parser) -> None:
    """Scenario file and obstacle overrides, shared by the commands that build a cell."""
    parser.add_argument(
        "--scenario", default=None, metavar="FILE", help="scenario JSON (default cell_sim/scenarios/default.json)"
    )
    parser.add_argument(
        "--obstacle-xy",
        default=None,
        metavar="X,Y",
        help="obstacle centre on the table, m (a negative first number needs '=': --obstacle-xy=-0.1,0.3)",
    )
    parser.add_argument("--obstacle-size", default=None, metavar="L,W,H", help="obstacle size, m")
    parser.add_argument("--obstacle-yaw", type=float, default=None, metavar="RAD", help="obstacle yaw, rad")
    parser.add_argument("--no-obstacle", action="store_true", help="run without the obstacle")


#: The obstacle overrides, by flag: the namespace attribute each one sets.
OBSTACLE_FLAGS = {"--obstacle-xy": "obstacle_xy", "--obstacle-size": "obstacle_size", "--obstacle-yaw": "obstacle_yaw"}


def scenario_from_args(args):
    from robocell.cell_sim.scenario import DEFAULT_SCENARIO_FILE, load_scenario, with_overrides

    given = [flag for flag, value in OBSTACLE_FLAGS.items() if getattr(args, value) is not None]
    if args.no_obstacle and given:
        from robocell.lfd.errors import InputError

        raise InputError(
            f"--no-obstacle runs without the obstacle that {', '.join(given)} would change: give one or the other",
            field="--no-obstacle",
            value=given,
        )
    scenario = load_scenario(args.scenario or DEFAULT_SCENARIO_FILE)
    return with_overrides(
        scenario,
        obstacle_position=_numbers("--obstacle-xy", args.obstacle_xy, 2),
        obstacle_size=_numbers("--obstacle-size", args.obstacle_size, 3),
        obstacle_yaw=args.obstacle_yaw,
        no_obstacle=args.no_obstacle,
    )


def register(sub) -> None:
    from robocell.cell_sim import DETECT_MODES, VIA_SOURCES
    from robocell.schemas.messages import METHOD_NAMES
    from robocell.services.zenoh_session import add_zenoh_arguments

    parser = sub.add_parser("demo", help="run the whole bin-picking recovery story in PyBullet over Zenoh")
    add_scenario_arguments(parser)
    parser.add_argument("--json", default=None, metavar="OUT", help="write the report as JSON")
    parser.add_argument(
        "--out",
        default=str(DEFAULT_OUT_DIR),
        metavar="DIR",
        help=f"directory for the MCAP log, the figure and the embedded stack's data (default {DEFAULT_OUT_DIR})",
    )
    parser.add_argument("--gui", action="store_true", help="open the PyBullet GUI (needs a display)")
    parser.add_argument(
        "--live",
        nargs="?",
        type=int,
        const=8765,
        default=None,
        metavar="PORT",
        help="serve the run log's channels over the Foxglove WebSocket protocol while it runs (default port 8765; "
        "extra foxglove)",
    )
    parser.add_argument(
        "--method",
        choices=METHOD_NAMES,
        default="mpgpr",
        help="planner of the learned and recovery paths (default mpgpr)",
    )
    parser.add_argument(
        "--via",
        choices=VIA_SOURCES,
        default="corrective",
        help="via-points from a corrective demonstration (as in the paper), from the obstacles the cameras "
        "estimate (perception), or from the scenario's true obstacles (geometry: an oracle, for comparison)",
    )
    parser.add_argument(
        "--detect",
        choices=DETECT_MODES,
        default="contact",
        help="notice the obstacle by touching it (contact, as in the paper) or by seeing the path's swept "
        "volume meet it before and while the path runs (precontact)",
    )
    parser.add_argument("--in-process", action="store_true", help="call lfd directly instead of the services")
    parser.add_argument("--seed", type=int, default=0, help="seed of the demonstrator's variability")
    zenoh_options = parser.add_argument_group(
        "Zenoh",
        "by default the demo starts an embedded router and the services; with --zenoh-config or "
        "--connect it joins that router and its services instead",
    )
    add_zenoh_arguments(zenoh_options)
    zenoh_options.add_argument(
        "--wait",
        type=float,
        default=DEFAULT_WAIT_S,
        metavar="S",
        help=f"how long to wait for the router and the services' liveliness tokens (default {DEFAULT_WAIT_S:g} s)",
    )
    parser.set_defaults(func=run)


def joins_router(args) -> bool:
    """True when the options name an external router (the demo then starts no stack of its own)."""
    return bool(args.zenoh_config or args.connect or args.listen)


def run(args) -> int:
    from robocell.cell_sim.runlog import RunLog
    from robocell.cell_sim.story import InProcessLink, run_story, story_figure
    from robocell.lfd.errors import InputError

    started = time.perf_counter()
    if args.in_process and joins_router(args):
        raise InputError(
            "--in-process calls lfd directly and takes no Zenoh options; drop --zenoh-config, --connect and --listen",
            field="--in-process",
            value=True,
        )
    if args.wait <= 0:
        raise InputError(
            f"--wait must be a positive number of seconds, got {args.wait}", field="--wait", value=args.wait
        )
    scenario = scenario_from_args(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    live = None
    if args.live is not None:
        from robocell.services.foxglove_view import LiveView

        live = LiveView(port=args.live)
        print(f"robocell: Foxglove live view at {live.url} (open connection in Foxglove)", file=sys.stderr, flush=True)
    log = RunLog(out / "run.mcap", live=live)
    progress = _printer(started)
    try:
        if args.in_process:
            story = run_story(scenario, InProcessLink(), **_story_options(args, log, progress))
            stack_note = None
        elif joins_router(args):
            story, stack_note = _run_on_external_router(scenario, args, log, progress)
        else:
            story, stack_note = _run_on_embedded_stack(scenario, args, _fresh_dir(out / "stack"), log, progress)
    finally:
        log.close()
        if live is not None:
            live.close()
    figure = story_figure(story, out / "figure7.png") if story.nominal is not None and story.nominal.path else None
    from robocell.cell_sim.scene_figure import scene_figure

    scene = scene_figure(out / "run.mcap", out / "scene.png")
    report = story.summary()
    report["outputs"] = {
        "mcap": str(out / "run.mcap"),
        "mcap_messages": log.count,
        "figure": str(figure) if figure else None,
        "scene": str(scene),
        "stack": stack_note,
    }
    report["wall_time_s"] = round(time.perf_counter() - started, 3)
    print_report(report)
    write_json(args.json, report, label="report:")
    return 0 if story_succeeded(report) else 1


def story_succeeded(report: dict) -> bool:
    """The object ended in the container without a contact after the anomaly: placed by the learned path
    (the obstacle did not block it) or by the recovery; without obstacles, by the obstacle-free run."""
    nominal, recovered = report["nominal"], report["recovered"]
    if not report["scenario"]["obstacles"]:
        return bool(report["obstacle_free"] and report["obstacle_free"]["placed"])
    if recovered["status"] is None:
        return nominal["placed"] and not nominal["collided"]
    return recovered["placed"] and not recovered["collided"]


def _story_options(args, log, progress) -> dict:
    """run_story's options from the command line, the same in process and over Zenoh."""
    return dict(
        method=args.method,
        via_source=args.via,
        detect=args.detect,
        seed=args.seed,
        gui=args.gui,
        log=log,
        progress=progress,
    )


def _run_on_embedded_stack(scenario, args, stack_dir, log, progress):
    from robocell.services.launcher import start_stack

    progress("starting the embedded Zenoh router and the services (skill store, learner, recovery) ...")
    with start_stack(stack_dir, cell=args.cell, processes=True) as stack:
        story, note = _run_through_services(
            scenario, args, stack.client_config, stack.cell, log, progress, router="embedded", where=stack.endpoint
        )
    stored = sorted(p.name for p in (stack_dir / "store").rglob("*.mcap"))
    return story, {**note, "data_dir": str(stack_dir), "stored_demo_mcaps": len(stored)}


def _run_on_external_router(scenario, args, log, progress):
    from robocell.services.zenoh_session import config_from_args

    where = _router_description(args)
    progress(f"joining the Zenoh router at {where} as cell {args.cell} ...")
    return _run_through_services(
        scenario, args, lambda: config_from_args(args), args.cell, log, progress, router="external", where=where
    )


def _run_through_services(scenario, args, make_config, cell, log, progress, *, router: str, where: str):
    """The story through the services of ``cell``, over a session opened with ``make_config()``.

    A second session from the same config stands for whoever watches the cell: it shows the
    AnomalyEvent crossed the router (a subscriber on the sending session would get it locally).
    """
    from robocell.cell_sim.story import SKILL, ZenohLink, demo_id, run_story
    from robocell.schemas import AnomalyEvent
    from robocell.services.client import RobocellClient
    from robocell.services.zenoh_session import Keys

    log.metadata("zenoh", {"router": router, "endpoint": where, "cell": cell, "zenoh_config": args.zenoh_config or ""})
    session = _open(make_config(), args.wait, where)
    monitor = None
    received = []
    try:
        client = RobocellClient(session, cell)
        _wait_for_services(client, cell, args.wait, where)
        monitor = _open(make_config(), args.wait, where)
        subscriber = monitor.declare_subscriber(
            Keys(cell).anomaly("*"), lambda sample: received.append(sample.payload.to_bytes())
        )
        story = run_story(scenario, ZenohLink(client), **_story_options(args, log, progress))
        deadline = time.monotonic() + ANOMALY_ECHO_TIMEOUT_S
        while story.anomaly is not None and not received and time.monotonic() < deadline:
            time.sleep(0.01)
        subscriber.undeclare()
        listed = {summary.demo_id for summary in client.list_demos(SKILL)}
    finally:
        if monitor is not None:
            monitor.close()
        session.close()
    events = [AnomalyEvent.from_payload(raw) for raw in received]
    return story, {
        "router": router,
        "endpoint": where,
        "cell": cell,
        "demos_listed_by_store": sum(demo_id(d) in listed for d in story.demos),
        "anomaly_events_received": len(events),
        "anomaly_received_matches": bool(events) and events[0] == story.anomaly,
    }


def _open(config, timeout: float, where: str):
    from robocell.schemas.errors import ServiceUnavailableError
    from robocell.services.zenoh_session import open_session

    try:
        return open_session(config, timeout=timeout)
    except ServiceUnavailableError as exc:
        raise ServiceUnavailableError(
            f"could not reach the Zenoh router at {where} within {timeout:g} s ({exc.value})",
            field="connect",
            value=where,
        ) from None


def _wait_for_services(client, cell: str, timeout: float, where: str) -> None:
    """Wait for every service's liveliness token; a clear error names the missing ones and where."""
    from robocell.schemas.errors import ServiceUnavailableError
    from robocell.services.zenoh_session import SERVICE_NAMES

    try:
        client.wait_for_services(SERVICE_NAMES, timeout=timeout)
    except ServiceUnavailableError as exc:
        missing = exc.value if isinstance(exc.value, list) else list(SERVICE_NAMES)
        tokens = ", ".join(client.keys.alive(name) for name in missing)
        raise ServiceUnavailableError(
            f"no liveliness token {tokens} after {timeout:g} s on {where}: start the "
            f"services (robocell up, or docker compose up store learner recovery) for cell {cell!r}, or check "
            "--cell and the Zenoh config",
            field="service",
            value=missing,
        ) from None


def _router_description(args) -> str:
    """The endpoints the options connect to, for messages and the report."""
    import json

    from robocell.services.zenoh_session import config_from_args

    endpoints = json.loads(config_from_args(args).get_json("connect/endpoints"))
    text = ", ".join(endpoints) if endpoints else "(no connect endpoint)"
    return f"{text} ({args.zenoh_config})" if args.zenoh_config else text


def print_report(report: dict) -> None:
    nominal, recovered, steps = report["nominal"], report["recovered"], report["steps_s"]
    print()
    print(
        f"method {report['method']}, via-points from {report['via_source']} ({report['via_source_note']}), "
        f"detection {report['detect']}, link {report['link']}"
    )
    demos = report["demonstrations"]
    unplaced = [d["name"] for d in demos if not d["placed"]]
    print(
        f"demonstrations: {len(demos)}, durations {', '.join(format(d['duration_s'], '.2f') for d in demos)} s, "
        f"all placed: {not unplaced}" + (f" (not placed: {', '.join(unplaced)})" if unplaced else "")
    )
    free = report["obstacle_free"]
    if free:
        print(
            f"without obstacle: placed {free['placed']}, contact {free['collided']}, "
            f"max tracking error {1000 * (free['max_tracking_error_m'] or 0):.1f} mm"
            + (f"; {_fault_text(free['fault'])}" if free.get("fault") else "")
        )
    perception = report.get("perception")
    if perception:
        ms = perception["frame_ms"]
        print(
            f"cameras {', '.join(perception['cameras'])}: {len(perception['estimates'])} obstacle(s) estimated "
            f"({len(report['scenario']['obstacles'])} in the scenario), "
            f"{perception['looks']} looks, median {sorted(ms)[len(ms) // 2] if ms else 0:.0f} ms per frame"
        )
        for estimate, error in zip(perception["estimates"], (perception["estimate_errors"] or {}).get("matched", [])):
            print(f"  estimate {estimate}; error against the scenario (scoring only): {error}")
    if not report["scenario"]["obstacles"]:
        print("no obstacle in this scenario: nothing to recover from")
    elif nominal["status"] == "completed":
        print(
            f"with obstacle, learned path: not in the way; collided {nominal['collided']}, placed {nominal['placed']}"
        )
    elif nominal["stop_time_s"] is None:  # refused or failed before it ran: say why
        print(f"with obstacle, learned path: {nominal['status'] or 'not run'}; {_fault_text(nominal['fault'])}")
    else:
        print(
            f"with obstacle, learned path: collided {nominal['collided']} "
            f"(stopped at t = {nominal['stop_time_s']} s by {nominal['detected_by']}: {nominal['detection']}); "
            f"AnomalyEvent published {nominal['anomaly_published']}"
        )
    if recovered["status"] is not None:
        clearance = recovered["min_clearance_m"]
        print(
            f"recovery: {recovered['status']} ({recovered['reason']}); route {recovered['route']}, duration "
            f"{recovered['planned_duration_s']} s planned, {recovered['stretched_duration_s']} s fitted to the joints"
        )
        print(
            f"recovery: contact {recovered['collided']} "
            f"({recovered['contact_steps']} steps), placed {recovered['placed']}, min clearance "
            f"{'n/a' if clearance is None else f'{1000 * clearance:.1f} mm'}"
        )
    print("time per step: " + ", ".join(f"{k} {v:.2f} s" for k, v in steps.items()))
    outputs = report["outputs"]
    if outputs.get("stack"):
        stack = outputs["stack"]
        print(
            f"over Zenoh ({stack['router']} router {stack['endpoint']}, cell {stack['cell']}): the store lists "
            f"{stack['demos_listed_by_store']} of this run's demonstrations; AnomalyEvents received by a monitor "
            f"session: {stack['anomaly_events_received']} (identical to the one sent: "
            f"{stack['anomaly_received_matches']})"
        )
    print(f"MCAP log: {outputs['mcap']} ({outputs['mcap_messages']} messages); figure: {outputs['figure']}")
    print(f"wall time: {report['wall_time_s']:.1f} s")


def _fault_text(fault: dict | None) -> str:
    """A refused or failed run's reason, as the report's ``fault`` gives it."""
    return "no reason recorded" if fault is None else f"{fault['code']}: {fault['message']}"


def _fresh_dir(path: Path) -> Path:
    """``path`` as a new empty directory (the embedded stack starts from no data)."""
    if path.exists():
        shutil.rmtree(path)
    path.mkdir(parents=True)
    return path


def _printer(started: float):
    def progress(text: str) -> None:
        print(f"[{time.perf_counter() - started:6.1f} s] {text}", file=sys.stderr, flush=True)

    return progress


def _numbers(flag: str, text: str | None, count: int):
    from robocell.lfd.errors import InputError

    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != count:
        raise InputError(f"{flag} takes {count} comma-separated numbers, got {text!r}", field=flag, value=text)
    return values
