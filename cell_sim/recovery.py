"""Recovering from a collision: safe via-points, asking a planner for a path, executing it.

Via-points come either (a) from a corrective demonstration over the obstacle, as in the paper, or (b) from
the obstacle's geometry and the contact point with a clearance margin. The planner is any callable that
turns via-points into a path; cell_sim.story.link_planner makes one of a Link (the services in this process
or over Zenoh). Whatever goes wrong
(unreachable via-points, no answer, a path out of the workspace or joint limits, a second contact), the
arm holds still and the outcome says why.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from robocell.cell_sim.cell import GRASP_HANG, IK_POSITION_TOL, OBJECT_HALF, Cell
from robocell.cell_sim.demonstrator import RecordedDemo, corrective_path
from robocell.cell_sim.executor import Execution, Fault, interpolate_path, path_fault, track_path
from robocell.cell_sim.scenario import Obstacle
from robocell.lfd.errors import RobocellError
from robocell.schemas import AnomalyEvent, Demonstration, RecoveryPath, RecoveryRequest, TrainReply, TrainRequest
from robocell.schemas.errors import ServiceUnavailableError  # no planner answered in time

CLEARANCE_MARGIN = 0.05  # m between the obstacle top and the lowest point of the load
XY_MARGIN = 0.09  # m around the obstacle footprint: the gripper's half width plus room
LOAD_DROP = GRASP_HANG + OBJECT_HALF  # lowest point of the held object below the tool, m
RAMP = 1.5  # s of skill time to climb to the safe height before the obstacle window
RETREAT_LEAD = RAMP + 0.6  # s of skill time before the obstacle window the arm backs off to
OVER_OBSTACLE_POINTS = 5  # via-points across the obstacle
RAMP_POINTS = 2  # via-points on the climb, so the climb is spread over RAMP (joint speed)
QUERY_POINTS = 100


@dataclass
class PlannedPath:
    """A planner's answer: times (N,) s, mean (N, 3) m, covariance (N, 3, 3) m^2, and where it came from."""

    times: np.ndarray
    mean: np.ndarray
    covariance: np.ndarray
    method: str
    compute_time_s: float = 0.0
    info: dict = field(default_factory=dict)


class Planner(Protocol):
    def __call__(
        self, method: str, query_times: np.ndarray, via_times: np.ndarray, via_positions: np.ndarray
    ) -> PlannedPath: ...


class Link(Protocol):
    """How the cell reaches the services: the same messages in this process (cell_sim.story.InProcessLink) or
    over Zenoh (cell_sim.story.ZenohLink). Errors are RobocellErrors; no answer within ``timeout`` s is a
    ServiceUnavailableError."""

    name: str

    def put_demo(self, demo: Demonstration) -> None: ...

    def train(self, request: TrainRequest) -> TrainReply: ...

    def recover(self, request: RecoveryRequest, timeout: float) -> RecoveryPath: ...

    def publish_anomaly(self, event: AnomalyEvent) -> None: ...


def ask_planner(
    planner: Planner, method: str, query_times: np.ndarray, via_times: np.ndarray, via_positions: np.ndarray
) -> PlannedPath | Fault:
    """The planner's path, or the Fault its failure is: no answer in time (recovery_timeout) or an
    error reply (recovery_error)."""
    try:
        return planner(method, query_times, via_times, via_positions)
    except ServiceUnavailableError as exc:
        return Fault("recovery_timeout", str(exc))
    except RobocellError as exc:
        return Fault("recovery_error", f"{exc.code}: {exc}")


@dataclass
class ViaPoints:
    """Via-points for recovery: times (n,) s, positions (n, 3) m, where they came from."""

    times: np.ndarray
    positions: np.ndarray
    source: str
    corrective: RecordedDemo | None = None


@dataclass
class Recovery:
    """What the recovery did. status: recovered | fault | anomaly (touched again) | not_placed."""

    status: str
    reason: str = ""
    fault: Fault | None = None
    retreat_time: float | None = None
    retreat_position: np.ndarray | None = None
    via: ViaPoints | None = None
    path: PlannedPath | None = None
    execution: Execution | None = None
    placed: bool = False
    timings: dict = field(default_factory=dict)


def safe_height(obstacle: Obstacle, contact_z: float | None = None, margin: float = CLEARANCE_MARGIN) -> float:
    """Tool height that keeps the held load ``margin`` m above the obstacle top (or above the highest
    contact point, if that was higher), m."""
    top = obstacle.height if contact_z is None else max(obstacle.height, contact_z)
    return top + LOAD_DROP + margin


def obstacle_window(
    times: np.ndarray, path: np.ndarray, obstacle: Obstacle, xy_margin: float = XY_MARGIN
) -> tuple[float, float] | None:
    """First and last time (s) at which the path's (N, 3) horizontal position lies over the obstacle
    footprint grown by ``xy_margin``; None when it never does."""
    inside = obstacle.contains_xy(path[:, :2], xy_margin)
    if not np.any(inside):
        return None
    idx = np.flatnonzero(inside)
    return float(times[idx[0]]), float(times[idx[-1]])


def retreat_time(window: tuple[float, float], stop_time: float) -> float:
    """Skill time to back off to after a stop: a lead before the obstacle, never after the stop."""
    return max(0.0, min(window[0] - RETREAT_LEAD, stop_time - 0.5))


def via_times_over(window: tuple[float, float]) -> np.ndarray:
    """Via-point times (s): RAMP_POINTS on the climb before the window, OVER_OBSTACLE_POINTS across it."""
    climb = window[0] - RAMP * np.arange(RAMP_POINTS, 0, -1) / (RAMP_POINTS + 1)
    return np.concatenate([climb, np.linspace(window[0], window[1], OVER_OBSTACLE_POINTS)])


def geometric_via_points(
    times: np.ndarray,
    mean: np.ndarray,
    obstacle: Obstacle,
    window,
    *,
    contact_z: float | None = None,
    margin: float = CLEARANCE_MARGIN,
) -> ViaPoints:
    """(b) Via-points over the obstacle: the skill's path lifted smoothly (over RAMP s) to the safe height
    and kept there while it crosses the grown footprint."""
    via_t = via_times_over(window)
    lifted = corrective_path(times, mean, window, safe_height(obstacle, contact_z, margin), ramp=RAMP)
    return ViaPoints(via_t, np.array([interpolate_path(times, lifted, t) for t in via_t]), "geometry")


def corrective_via_points(
    scenario,
    pick_index: int,
    times: np.ndarray,
    mean: np.ndarray,
    obstacle: Obstacle,
    window,
    *,
    contact_z: float | None = None,
    rng: np.random.Generator,
    margin: float = CLEARANCE_MARGIN,
) -> ViaPoints:
    """(a) A corrective demonstration: the demonstrator guides the arm over the obstacle (in a cell with the
    obstacle, holding the object), the tool is recorded, and the via-points are its positions across the
    obstacle window. A person lifts a little higher than strictly needed."""
    from robocell.cell_sim.demonstrator import demonstrate

    height = safe_height(obstacle, contact_z, margin) + rng.uniform(0.0, 0.02)
    path = corrective_path(times, mean, window, height, ramp=RAMP)
    with Cell(scenario) as teaching_cell:
        teaching_cell.reset_object(pick_index, (path[0, 0], path[0, 1]))  # the person picks where the skill starts
        recorded = demonstrate(teaching_cell, times, path, pick_index, name="corrective")
    via_t = via_times_over(window)
    positions = np.array([interpolate_path(recorded.times, recorded.positions, t) for t in via_t])
    return ViaPoints(via_t, positions, "corrective", corrective=recorded)


def unreachable_via_point(cell: Cell, via: ViaPoints) -> Fault | None:
    """A via-point IK cannot reach within the joint limits, as a fault; None when all are reachable."""
    joints = cell.joints()
    for t, p in zip(via.times, via.positions):
        joints, residual = cell.solve_ik(p, joints)
        if residual > IK_POSITION_TOL:
            return Fault(
                "unreachable_via_point",
                f"via-point at t={t:.2f} s, {np.round(p, 3).tolist()} m, is out of the arm's reach within "
                f"its joint limits (IK residual {residual * 1000:.1f} mm)",
                float(t),
                p.tolist(),
            )
    return None


def recover(
    cell: Cell,
    planner: Planner,
    method: str,
    nominal_times: np.ndarray,
    nominal_mean: np.ndarray,
    anomaly: Execution,
    via_factory: Callable[[tuple[float, float], float | None], ViaPoints],
    duration: float,
) -> Recovery:
    """Back off, get via-points, ask the planner, check and execute the path from the back-off point, drop
    the object and check that it lies in the container. The arm holds still on any fault."""
    obstacle = cell.scenario.obstacle
    timings: dict[str, float] = {}
    contact_z = max((c["point"][2] for c in anomaly.contacts), default=None)
    window = obstacle_window(nominal_times, nominal_mean, obstacle) if obstacle is not None else None
    if window is None:  # stopped by tracking error away from the obstacle: clear the stop point
        window = (anomaly.stop_time, anomaly.stop_time)
    window = (max(window[0], RAMP), window[1])  # leave room for the climb
    t_back = retreat_time(window, anomaly.stop_time)
    back = interpolate_path(nominal_times, nominal_mean, t_back)
    started = time.perf_counter()
    cell.move_to(back, seconds=1.0)
    timings["retreat_s"] = time.perf_counter() - started
    outcome = Recovery(status="fault", retreat_time=t_back, retreat_position=cell.tool_position(), timings=timings)

    started = time.perf_counter()
    over = via_factory(window, contact_z)
    timings["via_points_s"] = time.perf_counter() - started
    # The path must start where the arm now is: the back-off position is the first via-point.
    via = ViaPoints(
        np.concatenate([[t_back], over.times]),
        np.vstack([outcome.retreat_position, over.positions]),
        over.source,
        over.corrective,
    )
    outcome.via = via
    fault = unreachable_via_point(cell, via)
    if fault is not None:
        return _stopped(cell, outcome, fault)

    query = np.linspace(t_back, duration, QUERY_POINTS)
    started = time.perf_counter()
    path = ask_planner(planner, method, query, via.times, via.positions)
    if isinstance(path, Fault):
        return _stopped(cell, outcome, path)
    timings["plan_s"] = time.perf_counter() - started
    outcome.path = path
    fault = path_fault(cell, path.times, path.mean)
    if fault is not None:
        return _stopped(cell, outcome, fault)

    started = time.perf_counter()
    execution = track_path(cell, path.times, path.mean)
    timings["execute_s"] = time.perf_counter() - started
    outcome.execution = execution
    if execution.status == "anomaly":
        outcome.status, outcome.reason = "anomaly", f"recovered path touched again: {execution.reason}"
        return outcome
    held = cell.held
    cell.release()
    cell.step(int(0.8 / cell.dt))
    outcome.placed = held is not None and cell.in_container(held)
    outcome.status = "recovered" if outcome.placed else "not_placed"
    outcome.reason = "object in the container" if outcome.placed else "object missed the container"
    return outcome


def _stopped(cell: Cell, outcome: Recovery, fault: Fault) -> Recovery:
    cell.hold()
    outcome.status, outcome.fault, outcome.reason = "fault", fault, f"{fault.code}: {fault.message}"
    return outcome
