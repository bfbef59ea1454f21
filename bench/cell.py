"""The cell benchmark: generated obstacle scenarios, each recovered with every method.

Per method: success rate (the object placed and no contact after recovery), smallest clearance to the
obstacle, and how far the recovered path strays from the demonstrations away from the obstacle (where
it should keep their shape). Scenarios come from seeds the code was not tuned on (a fresh range).
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

from robocell.cell_sim.demonstrator import scripted_demonstrations
from robocell.cell_sim.recovery import RAMP, obstacle_window
from robocell.cell_sim.run import run_scenario
from robocell.cell_sim.scenario import Scenario, generate_scenario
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


def trained_cell(link: InProcessLink, recorded) -> TrainedCell:
    """A TrainedCell of a trained link and the RecordedDemos its skill was learned from."""
    from robocell.lfd.align import align_demos
    from robocell.lfd.demos import checked_demo

    aligned = align_demos(
        [checked_demo(d.times, d.positions, d.name) for d in recorded], n_points=200, duration=SKILL_DURATION
    )
    return TrainedCell(link, aligned.times, aligned.positions)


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


def run_one(trained: TrainedCell, scenario: Scenario, method: str, via_source: str, seed: int) -> dict:
    planner = link_planner(trained.link, model_version=trained.link.model.version)
    started = time.perf_counter()
    result = run_scenario(scenario, planner, method, SKILL_DURATION, via_source=via_source, seed=seed)
    row = {
        "seed": seed,
        "method": method,
        "scenario": scenario.to_dict(),
        "wall_s": time.perf_counter() - started,
        "nominal_collided": result.nominal.collided,
    }
    recovery = result.recovery
    if recovery is None:  # the obstacle did not stop the learned path (or a fault kept the arm still)
        nominal = result.nominal
        execution, path, fault, placed = nominal.execution, nominal.path, nominal.fault, nominal.placed
        status = "no_anomaly" if execution is not None else "fault"
        reason = None if fault is None else fault.message
    else:
        execution, path, fault, placed = recovery.execution, recovery.path, recovery.fault, recovery.placed
        status, reason = recovery.status, recovery.reason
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
        plan_ms=None if recovery is None or recovery.path is None else recovery.path.info["compute_time_ms"],
    )
    if path is not None and scenario.obstacle is not None:
        window = obstacle_window(result.nominal.path.times, result.nominal.path.mean, scenario.obstacle)
        row["deviation_away_m"], row["band_excess_away_m"] = deviation_away_from_obstacle(
            path.times, path.mean, window, trained.demo_times, trained.demo_positions
        )
    else:
        row["deviation_away_m"] = row["band_excess_away_m"] = None
    return row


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
    return out


def run_bench(
    seeds: int,
    *,
    seed_start: int = DEFAULT_SEED_START,
    methods=BENCH_METHODS,
    via_source: str = "geometry",
    trained: TrainedCell | None = None,
    progress=lambda text: None,
) -> dict:
    """Every method on the scenarios of seeds seed_start .. seed_start + seeds - 1 (trains first unless
    ``trained`` is given)."""
    started = time.perf_counter()
    trained = train_cell_skill() if trained is None else trained
    train_s = time.perf_counter() - started
    rows = []
    for seed in range(seed_start, seed_start + seeds):
        scenario = generate_scenario(seed)
        for method in methods:
            rows.append(run_one(trained, scenario, method, via_source, seed))
            r = rows[-1]
            progress(f"seed {seed} {method}: {r['status']}, success {r['success']}")
    return {
        "seeds": list(range(seed_start, seed_start + seeds)),
        "via_source": via_source,
        "methods": summarise(rows, methods),
        "runs": rows,
        "train_s": train_s,
        "wall_s": time.perf_counter() - started,
    }
