"""`robocell bench faults`: the fault scenarios of robocell.bench.faults, as a table of measured figures.

Each scenario runs on a fresh embedded cell (services as processes) in a temporary directory: kill -9
the skill store during a stream of acknowledged demonstrations, kill and restart the recovery
service, close and reopen the router, kill the learner mid-training.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

from robocell.commands.output import write_json

#: Target printed beside the figure (never asserted): the recovery service serves again within 2 s.
RECOVERY_SERVE_AGAIN_TARGET_S = 2.0
#: The names of bench.faults.SCENARIOS, in its order (a test keeps them equal). Importing bench.faults
#: to build the parser would load lfd and scipy for every `robocell` command and service process (~0.3 s).
SCENARIO_NAMES = (
    "store_kill_during_stream",
    "recovery_restart",
    "recovery_replica_kill",
    "router_restart",
    "learner_kill_mid_training",
)


def register_bench(sub) -> None:
    parser = sub.add_parser(
        "faults", help="kill services and the router under load: acknowledged, found, lost, time to serve again"
    )
    parser.add_argument(
        "--demos", type=int, default=1000, help="demonstrations streamed while the store is killed (default 1000)"
    )
    parser.add_argument(
        "--only",
        choices=SCENARIO_NAMES,
        action="append",
        default=None,
        metavar="SCENARIO",
        help=f"run only this scenario (repeatable): {', '.join(SCENARIO_NAMES)}",
    )
    parser.add_argument("--json", type=Path, metavar="OUT", help="write the figures as JSON here")
    parser.set_defaults(func=run)


def run(args) -> int:
    from robocell.bench.faults import SCENARIOS
    from robocell.lfd.errors import InputError, RobocellError

    if args.demos < 1:
        raise InputError(f"--demos must be at least 1, got {args.demos}", field="--demos", value=args.demos)

    def progress(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    names = args.only or list(SCENARIO_NAMES)
    results: dict[str, dict] = {}
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="robocell-faults-") as tmp:
        for name in names:
            options = {"n_demos": args.demos} if name == "store_kill_during_stream" else {}
            try:
                results[name] = SCENARIOS[name](Path(tmp) / name, progress=progress, **options)
            except RobocellError as exc:  # report the scenario as failed and run the others
                progress(f"{name}: FAILED: {exc}")
                results[name] = {"scenario": name, "error": str(exc)}
    report = {
        "n_demos": args.demos,
        "cpu_count": os.cpu_count(),
        "wall_s": time.monotonic() - started,
        "scenarios": results,
    }
    print(format_table(report))
    write_json(args.json, report, label="figures:")
    return 1 if any("error" in figures for figures in results.values()) else 0


def _in_words(figures: dict) -> str:
    """The scenario-specific figures, in words."""
    name = figures["scenario"]
    no_yes = {False: "no", True: "yes"}
    if name == "store_kill_during_stream":
        return (
            f"{figures['senders']} senders, killed after {figures['killed_after']} acks; "
            f"{figures['failed_requests']} unanswered requests; {figures['duplicate_acks']} duplicate acks; "
            f"writes cut short {figures['temp_files_at_kill']}; quarantined {figures['quarantined']}; "
            f"temp files left {figures['temp_files_left']}; unexpected demos {figures['unexpected']}"
        )
    if name == "recovery_restart":
        return (
            f"serves v{figures['version_served_after_restart']} (latest v{figures['latest_version']}); "
            f"answered while killed: {no_yes[figures['served_while_down']]}; "
            f"target <= {RECOVERY_SERVE_AGAIN_TARGET_S:g} s"
        )
    if name == "recovery_replica_kill":
        p99 = figures["p99_during_fault_ms"]
        return (
            f"{figures['requests']} requests from {figures['clients']} clients, 1 of {figures['replicas']} replicas "
            f"killed after {figures['killed_after']} answers; unanswered {figures['unanswered']}; "
            f"failovers {figures['failovers']}; p50 "
            f"{figures['p50_ms']:.1f} ms, p99 {figures['p99_ms']:.1f} ms, p99 within 1 s of the kill "
            f"{'-' if p99 is None else f'{p99:.1f}'} ms ({figures['requests_during_fault']} requests)"
        )
    if name == "router_restart":
        return (
            f"router down {figures['down_seconds']:g} s; answered while down: "
            f"{no_yes[figures['served_while_down']]}; store, recovery (v{figures['version_served_after_restart']}) "
            f"and learner answer again"
        )
    if name == "learner_kill_mid_training":
        return (
            f"killed mid-training: {no_yes[figures['killed_mid_training']]} ("
            f"{figures['training_seconds_before_kill']:.1f} s after its demos were listed); "
            f"partial model visible in store "
            f"{figures['models_served_by_store']}, recovery {figures['paths_served_by_recovery']}, files "
            f"{figures['model_files']}; retrained as v{figures['version_after_retrain']}"
        )
    return ""


def format_table(report: dict) -> str:
    lines = [
        f"fault scenarios, services as processes on {report['cpu_count']} cores "
        f"({report['n_demos']} demos streamed into the killed store)",
        f"{'scenario':<26} {'acknowledged':>12} {'found':>6} {'lost':>5} {'intact':>6} {'serve again s':>13}  check",
    ]
    for name, figures in report["scenarios"].items():
        if "error" in figures:
            lines.append(f"{name:<26} FAILED: {figures['error']}")
            continue
        seconds = figures["seconds_to_serve_again"]
        serve = "-" if seconds is None else f"{seconds:.2f}"
        lines.append(
            f"{name:<26} {figures['acknowledged']:>12} {figures['found_after_restart']:>6} "
            f"{figures['lost']:>5} {figures['intact']:>6} {serve:>13}  {_in_words(figures)}"
        )
    lines.append(
        "acknowledged: demos and model versions the cell acknowledged around the fault; found / intact: "
        "served afterwards / with the same content; serve again: from the restart (process spawned or "
        "router reopened) to the first answer"
    )
    lines.append(f"total {report['wall_s']:.1f} s")
    return "\n".join(lines)
