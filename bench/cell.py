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

import hashlib
import json
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robocell.cell_sim.demonstrator import RecordedDemo, recording_digest, scripted_demonstrations
from robocell.cell_sim.executor import workspace_margins
from robocell.cell_sim.recovery import RAMP, obstacle_window
from robocell.cell_sim.run import Sensing, run_scenario
from robocell.cell_sim.scenario import SCENARIO_KINDS, Scenario, generate_scenario
from robocell.cell_sim.story import SKILL, SKILL_DURATION, InProcessLink, demonstration_message, link_planner
from robocell.lfd.skill import METHODS as BENCH_METHODS
from robocell.schemas import TrainRequest

DEFAULT_SEED_START = 1000
DEMO_COUNT = 5  # scripted demonstrations the cell's skill is learned from


@dataclass(frozen=True)
class TrainedCell:
    """The skill learned once from the scripted demos (held by an in-process link, which plans as the
    recovery service does), and those demos aligned on a fine grid."""

    link: InProcessLink
    demo_times: np.ndarray  # (N,) s
    demo_positions: np.ndarray  # (M, N, 3) m, aligned
    recorded: tuple = ()  # the RecordedDemos themselves
    recording: dict | None = None  # where they came from: seed, count, digest, source (record_cell_demos)


def trained_cell(link: InProcessLink, recorded, recording: dict | None = None) -> TrainedCell:
    """A TrainedCell of a trained link and the RecordedDemos its skill was learned from."""
    from robocell.lfd.align import align_demos
    from robocell.lfd.demos import checked_demo

    aligned = align_demos(
        [checked_demo(d.times, d.positions, d.name) for d in recorded], n_points=200, duration=SKILL_DURATION
    )
    if recording is None:
        recording = {"digest": recording_digest(recorded), "count": len(recorded), "source": "given"}
    return TrainedCell(link, aligned.times, aligned.positions, tuple(recorded), recording)


def train_cell_skill(seed: int = 0, demos_cache: str | Path | None = None) -> TrainedCell:
    """Record the scripted demonstrations in the default cell (or read them from ``demos_cache``, see
    record_cell_demos) and learn the skill from them, as `robocell demo` does (the same TrainRequest)."""
    recorded, recording = record_cell_demos(seed, demos_cache)
    link = InProcessLink()
    for demo in recorded:
        link.put_demo(demonstration_message(demo))
    link.train(TrainRequest(skill=SKILL, duration=SKILL_DURATION, seed=seed))
    return trained_cell(link, recorded, recording)


def recording_path(cache: str | Path, seed: int, scenario: Scenario, count: int = DEMO_COUNT) -> Path:
    """The file in the directory ``cache`` that holds the recording of ``count`` demos with ``seed`` in
    ``scenario``: one file per seed, count and scenario (its fields hashed into the name)."""
    return Path(cache) / f"demos-seed{seed}-n{count}-{scenario_digest(scenario)}.npz"


def save_recording(path: str | Path, recorded, meta: dict) -> None:
    """Write RecordedDemos and ``meta`` (JSON-able; the recording's digest is added) to an .npz file."""
    arrays = {}
    for i, demo in enumerate(recorded):
        arrays[f"times{i}"], arrays[f"positions{i}"] = demo.times, demo.positions
        arrays[f"orientations{i}"] = np.zeros((0, 4)) if demo.orientations is None else demo.orientations
    demos = [{"name": d.name, "object_index": d.object_index, "placed": bool(d.placed)} for d in recorded]
    header = {**meta, "demos": demos, "digest": recording_digest(recorded)}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".partial.npz")
    np.savez(partial, header=np.array(json.dumps(header)), **arrays)
    partial.replace(path)  # a reader never sees half a file


def load_recording(path: str | Path) -> tuple[list[RecordedDemo], dict]:
    """The RecordedDemos and header of a file save_recording wrote; InputError (field ``demos_cache``) when
    it cannot be read or its values do not hash to the digest it was written with."""
    from robocell.lfd.errors import InputError

    try:
        with np.load(path, allow_pickle=False) as data:
            header = json.loads(str(data["header"]))
            recorded = [
                RecordedDemo(
                    name=d["name"],
                    times=data[f"times{i}"],
                    positions=data[f"positions{i}"],
                    object_index=int(d["object_index"]),
                    placed=bool(d["placed"]),
                    orientations=data[f"orientations{i}"] if data[f"orientations{i}"].size else None,
                )
                for i, d in enumerate(header["demos"])
            ]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(
            f"cannot read the recorded demos in {path}: {exc}", field="demos_cache", value=str(path)
        ) from None
    found = recording_digest(recorded)
    if found != header.get("digest"):
        raise InputError(
            f"the recorded demos in {path} do not match their digest ({found[:12]} against "
            f"{str(header.get('digest'))[:12]}): the file was changed; delete it to record them again",
            field="demos_cache",
            value=str(path),
        )
    return recorded, header


def record_cell_demos(seed: int = 0, cache: str | Path | None = None) -> tuple[list[RecordedDemo], dict]:
    """The scripted demonstrations of the default cell with ``seed`` (scripted_demonstrations) and where they
    came from: {"seed", "count", "digest", "source"}. With ``cache`` (a directory) the recording of that seed,
    count and scenario is read from it when there (its digest checked: load_recording), else recorded and
    written there, so runs compare on the very same demos even after the cell's code changed."""
    scenario = Scenario()
    path = None if cache is None else recording_path(cache, seed, scenario)
    if path is not None and path.exists():
        recorded, header = load_recording(path)
        return recorded, {"seed": seed, "count": len(recorded), "digest": header["digest"], "source": str(path)}
    recorded = scripted_demonstrations(scenario, count=DEMO_COUNT, seed=seed)
    if path is not None:
        save_recording(path, recorded, {"seed": seed, "count": DEMO_COUNT, "scenario": scenario.to_dict()})
    source = "recorded" if path is None else f"recorded, written to {path}"
    return recorded, {"seed": seed, "count": len(recorded), "digest": recording_digest(recorded), "source": source}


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
    via_from: str = "demos",
) -> dict:
    """One method in one scenario; ``via_from`` "demos": the via-points (and the back-off point) follow the
    demos' mean path, the same for every method; "own": the method's own nominal path, as the cell does."""
    planner = link_planner(trained.link, model_version=trained.link.model.version)
    reference = reference_path(trained, via_from)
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
        reference=reference,
    )
    nominal_execution = result.nominal.execution
    row = {
        "seed": seed,
        "method": method,
        "pose": pose,
        "via_from": via_from,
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
        # how close the recovered path came to leaving the workspace (negative: it left it), m
        workspace_margin_m=None
        if recovery is None or recovery.path is None
        else float(workspace_margins(recovery.path.mean).min()),
        via_times=None if recovery is None or recovery.via is None else recovery.via.times.tolist(),
        via_positions=None if recovery is None or recovery.via is None else recovery.via.positions.tolist(),
    )
    if path is not None and scenario.obstacle is not None:
        along = (result.nominal.path.times, result.nominal.path.mean) if reference is None else reference
        window = obstacle_window(*along, scenario.obstacle)
        row["deviation_away_m"], row["band_excess_away_m"] = deviation_away_from_obstacle(
            path.times, path.mean, window, trained.demo_times, trained.demo_positions
        )
    else:
        row["deviation_away_m"] = row["band_excess_away_m"] = None
    return row


VIA_FROM = ("demos", "own")


def reference_path(trained: TrainedCell, via_from: str):
    """The path a recovery's via-points follow: the demos' mean ((N,) s, (N, 3) m) for "demos", None (the
    method's own nominal path) for "own"."""
    check_via_from(via_from)
    return (trained.demo_times, trained.demo_positions.mean(axis=0)) if via_from == "demos" else None


def check_via_from(via_from: str) -> None:
    from robocell.lfd.errors import InputError

    if via_from not in VIA_FROM:
        raise InputError(
            f"via_from must be one of {', '.join(VIA_FROM)}; got {via_from!r}", field="via_from", value=via_from
        )


def via_spread(rows: list[dict]) -> dict:
    """How far apart the via-points of one scenario's runs (one seed and pose, every method) are: the
    largest distance (m) between two runs' via-points at the same times, and the scenarios whose runs got
    via-points at different times (0 when every method was given the same)."""
    groups: dict = {}
    for r in rows:
        if r.get("via_positions") is not None:
            groups.setdefault((r["seed"], r["pose"]), []).append(r)
    spread, other_times = None, 0
    for runs in groups.values():
        first = runs[0]
        same = [r for r in runs if _same_times(r["via_times"], first["via_times"])]
        if len(same) < len(runs):
            other_times += 1
        for r in same[1:]:
            gap = float(np.linalg.norm(np.subtract(r["via_positions"], first["via_positions"]), axis=1).max())
            spread = gap if spread is None else max(spread, gap)
    return {"max_m": spread, "scenarios_with_other_times": other_times}


def _same_times(a: list, b: list) -> bool:
    return len(a) == len(b) and np.allclose(a, b, atol=1e-9, rtol=0.0)


def scenario_digest(scenario: Scenario) -> str:
    """SHA-256 (hex, first 16) of a scenario's fields: equal digests, the same layout."""
    return hashlib.sha256(json.dumps(scenario.to_dict(), sort_keys=True).encode()).hexdigest()[:16]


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
        margins = [r["workspace_margin_m"] for r in mine if r.get("workspace_margin_m") is not None]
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
            "min_workspace_margin_m": min(margins) if margins else None,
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
    via_from: str = "demos",
    demo_seed: int = 0,
    demos_cache: str | Path | None = None,
    progress=lambda text: None,
    on_row=lambda row: None,
) -> dict:
    """Every method in every pose mode of ``poses`` on the scenarios of seeds seed_start .. seed_start +
    seeds - 1 (trains first unless ``trained`` is given: the demos of ``demo_seed``, from ``demos_cache``
    when there, see record_cell_demos); the kind of each scenario cycles with the seed through ``kinds``.
    Every method learns from the same demos and, with ``via_from`` "demos", is given the same via-points
    (see run_one). BLAS runs on one thread, so the fit and plans do not depend on the machine's cores. With
    the cameras the background is learned once per scenario and shared by its runs. ``on_row`` gets each
    run's row as it finishes. ``methods`` summarises the first pose mode, ``by_pose`` each."""
    from threadpoolctl import threadpool_limits

    check_via_from(via_from)
    started = time.perf_counter()
    with threadpool_limits(limits=1):
        trained = train_cell_skill(demo_seed, demos_cache) if trained is None else trained
        train_s = time.perf_counter() - started
        progress(f"demos: {trained.recording['source']}, digest {trained.recording['digest'][:16]}")
        rows, layouts = [], {}
        sensed = via_source == "perception" or detect == "precontact"
        for seed in range(seed_start, seed_start + seeds):
            kind = kinds[seed % len(kinds)]
            scenario = generate_scenario(seed, kind)
            layouts[seed] = scenario_digest(scenario)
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
                        via_from=via_from,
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
        "via_from": via_from,
        "recording": trained.recording,
        "scenario_digests": layouts,
        "via_spread": via_spread(rows),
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
