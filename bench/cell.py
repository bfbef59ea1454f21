"""The cell benchmark: generated obstacle scenarios, each recovered with every method.

Per method: success rate (the object placed and no contact after recovery), smallest clearance to the
obstacle, and how far the recovered path strays from the demonstrations away from the obstacle (where
it should keep their shape). Scenarios come from seeds the code was not tuned on (a fresh range).
With the cameras (via-points from perception, or pre-contact detection) also: the estimate's error
against the scenario, the time per frame, pre-contact stops, contacts at all in blocking scenarios, and
the recovered paths' durations once fitted to the joint limits. With several pose modes (cell_sim.POSE_MODES:
the full pose with the received joint trajectory, or positions only) every mode runs on the same scenarios,
and each is summarised on its own (``by_pose``); success counts the object placed in the container, and
``oriented_success_rate`` also asks it to lie at the slot's yaw within cell_sim.cell.SLOT_YAW_TOLERANCE.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from robocell.cell_sim.demonstrator import scripted_demonstrations
from robocell.cell_sim.recovery import RAMP, obstacle_window
from robocell.cell_sim.run import Sensing, run_scenario
from robocell.cell_sim.scenario import SCENARIO_KINDS, Scenario, generate_scenario
from robocell.cell_sim.story import SKILL, SKILL_DURATION, InProcessLink, demonstration_message, link_planner
from robocell.lfd.skill import METHODS as BENCH_METHODS
from robocell.schemas import TrainRequest

DEFAULT_SEED_START = 1000


@dataclass(frozen=True)
class TrainedCell:
    """The skill learned once from the scripted demos (held by an in-process link, which plans as the
    recovery service does), and those demos aligned on a fine grid."""

    link: InProcessLink
    demo_times: np.ndarray  # (N,) s
    demo_positions: np.ndarray  # (M, N, 3) m, aligned
    recorded: tuple = ()  # the RecordedDemos themselves


def trained_cell(link: InProcessLink, recorded) -> TrainedCell:
    """A TrainedCell of a trained link and the RecordedDemos its skill was learned from."""
    from robocell.lfd.align import align_demos
    from robocell.lfd.demos import checked_demo

    aligned = align_demos(
        [checked_demo(d.times, d.positions, d.name) for d in recorded], n_points=200, duration=SKILL_DURATION
    )
    return TrainedCell(link, aligned.times, aligned.positions, tuple(recorded))


def train_cell_skill(seed: int = 0) -> TrainedCell:
    """Record the scripted demonstrations in the default cell and learn the skill from them, as `robocell demo`
    does (the same TrainRequest)."""
    recorded = scripted_demonstrations(Scenario(), seed=seed)
    link = InProcessLink()
    for demo in recorded:
        link.put_demo(demonstration_message(demo))
    link.train(TrainRequest(skill=SKILL, duration=SKILL_DURATION, seed=seed))
    return trained_cell(link, recorded)


def deviation_away_from_obstacle(
    times: np.ndarray,
    path: np.ndarray,
    window: tuple[float, float] | None,
    demo_times: np.ndarray,
    demo_positions: np.ndarray,
) -> tuple[float, float]:
    """Mean distance (m) of ``path`` (N, 3) at ``times`` (N,) from the demos' mean, and the largest excess
    (m) beyond the demos' per-time band, both over the times more than RAMP s away from ``window``."""
    from robocell.lfd.metrics import band_deviation

    away = np.ones(len(times), bool) if window is None else ((times < window[0] - RAMP) | (times > window[1] + RAMP))
    if not np.any(away):
        return float("nan"), float("nan")
    demos = np.stack(
        [np.column_stack([np.interp(times[away], demo_times, demo[:, d]) for d in range(3)]) for demo in demo_positions]
    )
    mean_distance = float(np.mean(np.linalg.norm(path[away] - demos.mean(axis=0), axis=1)))
    return mean_distance, band_deviation(demos, path[away])


def run_one(
    trained: TrainedCell,
    scenario: Scenario,
    method: str,
    via_source: str,
    seed: int,
    *,
    detect: str = "contact",
    kind: str = "blocking",
    background=None,
    pose: str = "full",
) -> dict:
    planner = link_planner(trained.link, model_version=trained.link.model.version)
    sensing = None if background is None else Sensing(scenario, np.random.default_rng(seed + 7), background)
    started = time.perf_counter()
    result = run_scenario(
        scenario,
        planner,
        method,
        SKILL_DURATION,
        via_source=via_source,
        detect=detect,
        seed=seed,
        sensing=sensing,
        pose=pose,
    )
    nominal_execution = result.nominal.execution
    row = {
        "seed": seed,
        "method": method,
        "pose": pose,
        "kind": kind,
        "blocking": kind != "non_blocking",
        "scenario": scenario.to_dict(),
        "wall_s": time.perf_counter() - started,
        "nominal_collided": result.nominal.collided,
        "detected_by": None if nominal_execution is None else nominal_execution.detected_by,
        "precontact_stop": bool(nominal_execution is not None and nominal_execution.detected_by == "precontact"),
    }
    row.update(perception_row(result))
    recovery = result.recovery
    if recovery is None:  # the obstacle did not stop the learned path (or a fault kept the arm still)
        nominal = result.nominal
        execution, path, fault, placed = nominal.execution, nominal.path, nominal.fault, nominal.placed
        status = "no_anomaly" if execution is not None else "fault"
        reason = None if fault is None else fault.message
        placed_at = nominal
    else:
        execution, path, fault, placed = recovery.execution, recovery.path, recovery.fault, recovery.placed
        status, reason = recovery.status, recovery.reason
        placed_at = recovery
    clearance = None if execution is None else execution.min_clearance
    collided = bool(execution is not None and execution.collided)
    row.update(
        status=status,
        reason=reason,
        placed=placed,
        collided=collided,
        fault=None if fault is None else fault.code,
        min_clearance_m=clearance if clearance is not None and np.isfinite(clearance) else None,
        success=bool(placed and not collided),
        yaw_error_deg=None if placed_at.yaw_error_rad is None else float(np.degrees(placed_at.yaw_error_rad)),
        oriented_success=bool(placed_at.oriented and not collided),
        any_contact=bool(collided or result.nominal.collided),
        plan_ms=None if recovery is None or recovery.path is None else recovery.path.info["compute_time_ms"],
        route=None if recovery is None else recovery.route,
        planned_duration_s=None if recovery is None else recovery.planned_duration_s,
        stretched_duration_s=None if recovery is None else recovery.stretched_duration_s,
    )
    if path is not None and scenario.obstacle is not None:
        window = obstacle_window(result.nominal.path.times, result.nominal.path.mean, scenario.obstacle)
        row["deviation_away_m"], row["band_excess_away_m"] = deviation_away_from_obstacle(
            path.times, path.mean, window, trained.demo_times, trained.demo_positions
        )
    else:
        row["deviation_away_m"] = row["band_excess_away_m"] = None
    return row


def perception_row(result) -> dict:
    """The estimate's errors against the scenario (scoring only) and the time per frame of a run."""
    from robocell.cell_sim.perception import estimate_errors

    seen = result.nominal.perception
    if seen is None:
        return {"estimate_errors": None, "frame_ms": []}
    return {
        "estimate_errors": estimate_errors(seen.estimates, list(result.scenario.obstacles)),
        "frame_ms": [round(ms, 2) for ms in result.sensing.frame_ms],
    }


def _median_p95(values) -> dict | None:
    values = [v for v in values if v is not None]
    if not values:
        return None
    return {"median": float(np.median(values)), "p95": float(np.percentile(values, 95)), "n": len(values)}


def _median_abs(values) -> float | None:
    values = [abs(v) for v in values if v is not None]
    return float(np.median(values)) if values else None


def summarise(rows: list[dict], methods=BENCH_METHODS) -> dict[str, dict]:
    """Per-method figures over the rows."""
    out = {}
    for method in methods:
        mine = [r for r in rows if r["method"] == method]
        if not mine:
            continue
        clearances = [r["min_clearance_m"] for r in mine if r["min_clearance_m"] is not None and not r["collided"]]
        deviations = [
            r["deviation_away_m"]
            for r in mine
            if r["deviation_away_m"] is not None and np.isfinite(r["deviation_away_m"])
        ]
        excess = [
            r["band_excess_away_m"]
            for r in mine
            if r["band_excess_away_m"] is not None and np.isfinite(r["band_excess_away_m"])
        ]
        plans = [r["plan_ms"] for r in mine if r["plan_ms"] is not None]
        out[method] = {
            "runs": len(mine),
            "success_rate": sum(r["success"] for r in mine) / len(mine),
            "oriented_success_rate": sum(r.get("oriented_success", False) for r in mine) / len(mine),
            "median_abs_yaw_error_deg": _median_abs([r.get("yaw_error_deg") for r in mine]),
            "nominal_collided_rate": sum(r["nominal_collided"] for r in mine) / len(mine),
            "placed_rate": sum(r["placed"] for r in mine) / len(mine),
            "contact_rate": sum(r["collided"] for r in mine) / len(mine),
            "min_clearance_m": min(clearances) if clearances else None,
            "median_clearance_m": float(np.median(clearances)) if clearances else None,
            "mean_deviation_away_m": float(np.mean(deviations)) if deviations else None,
            "max_band_excess_away_m": float(np.max(excess)) if excess else None,
            "median_plan_ms": float(np.median(plans)) if plans else None,
            "statuses": dict(Counter(r["status"] for r in mine)),
            "faults": dict(Counter(r["fault"] for r in mine if r["fault"])),
        }
        out[method].update(sensed_summary(mine))
    return out


def sensed_summary(rows: list[dict]) -> dict:
    """The figures that need the cameras, and those per scenario kind."""
    matched = [m for r in rows if r.get("estimate_errors") for m in r["estimate_errors"]["matched"]]
    sensed = [r for r in rows if r.get("estimate_errors") is not None]
    blocking = [r for r in rows if r.get("blocking", True)]
    open_route = [r for r in rows if not r.get("blocking", True)]
    frames = [ms for r in rows for ms in r.get("frame_ms", [])]
    stretched = [r for r in rows if r.get("stretched_duration_s") is not None]
    return {
        "estimate_error_mm": None
        if not sensed
        else {
            key: _median_p95([m[key] for m in matched if m is not None])
            for key in ("centre_mm", "length_mm", "width_mm", "height_mm", "yaw_deg")
        },
        "missed_obstacles": sum(r["estimate_errors"]["missed"] for r in sensed) if sensed else None,
        "spurious_estimates": sum(r["estimate_errors"]["spurious"] for r in sensed) if sensed else None,
        "perception_ms": None if not frames else {"median": float(np.median(frames)), "frames": len(frames)},
        "precontact_stop_rate": sum(r.get("precontact_stop", False) for r in rows) / len(rows),
        # Stops where the obstacle does not block the route: false alarms.
        "precontact_stop_rate_non_blocking": None
        if not open_route
        else sum(r.get("precontact_stop", False) for r in open_route) / len(open_route),
        "no_contact_rate_blocking": None
        if not blocking
        else sum(not r.get("any_contact", r["collided"]) for r in blocking) / len(blocking),
        "stretched_runs": sum(r["stretched_duration_s"] > r["planned_duration_s"] + 1e-6 for r in stretched),
        "median_stretched_duration_s": float(np.median([r["stretched_duration_s"] for r in stretched]))
        if stretched
        else None,
        "routes": dict(Counter(r["route"] for r in rows if r.get("route"))),
        "success_by_kind": {
            kind: sum(r["success"] for r in rows if r.get("kind") == kind) / n
            for kind in SCENARIO_KINDS
            if (n := sum(r.get("kind") == kind for r in rows))
        },
    }


def run_bench(
    seeds: int,
    *,
    seed_start: int = DEFAULT_SEED_START,
    methods=BENCH_METHODS,
    via_source: str = "geometry",
    detect: str = "contact",
    kinds=("blocking",),
    poses=("full",),
    trained: TrainedCell | None = None,
    progress=lambda text: None,
    on_row=lambda row: None,
) -> dict:
    """Every method in every pose mode of ``poses`` on the scenarios of seeds seed_start .. seed_start +
    seeds - 1 (trains first unless ``trained`` is given); the kind of each scenario cycles with the seed
    through ``kinds``. With the cameras the background is learned once per scenario and shared by its runs.
    ``on_row`` gets each run's row as it finishes. ``methods`` summarises the first pose mode, ``by_pose``
    each."""
    started = time.perf_counter()
    trained = train_cell_skill() if trained is None else trained
    train_s = time.perf_counter() - started
    rows = []
    sensed = via_source == "perception" or detect == "precontact"
    for seed in range(seed_start, seed_start + seeds):
        kind = kinds[seed % len(kinds)]
        scenario = generate_scenario(seed, kind)
        background = Sensing(scenario, np.random.default_rng(seed)).background if sensed else None
        for pose in poses:
            for method in methods:
                r = run_one(
                    trained,
                    scenario,
                    method,
                    via_source,
                    seed,
                    detect=detect,
                    kind=kind,
                    background=background,
                    pose=pose,
                )
                rows.append(r)
                on_row(r)
                progress(
                    f"seed {seed} ({kind}) {method} {pose}: {r['status']}, success {r['success']}, oriented "
                    f"{r['oriented_success']}, route {r['route']}"
                )
    by_pose = {pose: summarise([r for r in rows if r["pose"] == pose], methods) for pose in poses}
    return {
        "seeds": list(range(seed_start, seed_start + seeds)),
        "via_source": via_source,
        "detect": detect,
        "kinds": list(kinds),
        "poses": list(poses),
        "methods": by_pose[poses[0]],
        "by_pose": by_pose,
        "runs": rows,
        "train_s": train_s,
        "wall_s": time.perf_counter() - started,
    }


def summary_plot(result: dict, path) -> str:
    """One PNG: success and no-contact rates per method and scenario kind, and the estimate's errors."""
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = list(result["methods"])
    kinds = [k for k in SCENARIO_KINDS if any(r.get("kind") == k for r in result["runs"])]
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4))
    width = 0.8 / max(len(kinds), 1)
    for i, kind in enumerate(kinds):
        rates = [result["methods"][m]["success_by_kind"].get(kind, 0.0) for m in methods]
        left.bar(np.arange(len(methods)) + i * width, rates, width, label=kind)
    left.set_xticks(np.arange(len(methods)) + 0.4 - width / 2, methods)
    left.set_ylim(0, 1.05)
    left.set_ylabel("success rate")
    left.set_title(f"success per kind ({len(result['seeds'])} scenarios, via {result['via_source']})")
    left.legend(fontsize=8)
    errors = [m for r in result["runs"] if r.get("estimate_errors") for m in r["estimate_errors"]["matched"] if m]
    if errors:
        keys = ("centre_mm", "length_mm", "width_mm", "height_mm")
        right.boxplot([[e[k] for e in errors] for k in keys], tick_labels=[k[:-3] for k in keys])
        right.axhline(15, color="tab:red", ls=":", lw=1, label="15 mm target (extents, height)")
        right.set_ylabel("|estimate - truth| [mm]")
        right.set_title(f"obstacle estimates ({len(errors)} matched boxes)")
        right.legend(fontsize=8)
    else:
        right.set_axis_off()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
