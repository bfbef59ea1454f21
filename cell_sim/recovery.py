"""Recovering from a collision: safe via-points, asking a planner for a path, executing it.

Via-points come either (a) from a corrective demonstration over the obstacle, as in the paper, or (b) from
an obstacle model (the boxes the cameras estimated, or the scenario's true boxes as an oracle) and the
contact point with a clearance margin: over the obstacles when the arm reaches that high, else around
their footprint. The planner is any callable that turns via-points into a path; cell_sim.story.link_planner
makes one of a Link (the services in this process or over Zenoh). With the full pose the cell asks for the
skill's orientations and a joint trajectory for its robot model (the recovery service's Pinocchio IK along
the pose path, timed by lfd.timescaling) and executes that, checked on its own model of the arm
(executor.fit_joint_trajectory); with positions only it runs its own IK along the position path, slowed to
the joint limits where it is faster than they allow. Whatever goes wrong (no way past, unreachable
via-points, no answer, a path out of the workspace, into what the cameras do not see or through what they
see, a second contact), the arm holds still and the outcome says why.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from pydantic import ValidationError

from robocell.cell_sim.cell import GRASP_HANG, IK_POSITION_TOL, OBJECT_HALF, SLOT_YAW_TOLERANCE, Cell, smoothstep
from robocell.cell_sim.demonstrator import RecordedDemo, corrective_path
from robocell.cell_sim.executor import (
    Execution,
    Fault,
    fit_joint_trajectory,
    fit_to_joint_limits,
    in_skill_time,
    interpolate_path,
    track_path,
    workspace_margins,
)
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
TOOL_RADIUS = 0.05  # m, horizontal reach of the gripper and its load about the tool (swept-volume checks)
AROUND_STEP = 0.005  # m, resolution of the sideways shift that clears the footprints
AROUND_MAX = 0.45  # m, largest sideways shift tried


@dataclass
class PlannedPath:
    """A planner's answer: times (N,) s, mean (N, 3) m, covariance (N, 3, 3) m^2, and where it came from;
    with the full pose also orientations (N, 4) (x, y, z, w) and the joint trajectory: joint_times (N,) s
    from its start and joint_positions (N, 6) rad."""

    times: np.ndarray
    mean: np.ndarray
    covariance: np.ndarray
    method: str
    compute_time_s: float = 0.0
    info: dict = field(default_factory=dict)
    orientations: np.ndarray | None = None
    joint_times: np.ndarray | None = None
    joint_positions: np.ndarray | None = None


class Planner(Protocol):
    """Turns via-points into a path. With ``joints`` (6,) rad, the arm's joints now, the answer carries a joint
    trajectory for the cell's robot model starting there; ``orientation`` (4,) (x, y, z, w) is the tool's
    orientation at the first query time, a via-orientation the path must start with."""

    def __call__(
        self,
        method: str,
        query_times: np.ndarray,
        via_times: np.ndarray,
        via_positions: np.ndarray,
        *,
        joints: np.ndarray | None = None,
        orientation: np.ndarray | None = None,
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
    planner: Planner,
    method: str,
    query_times: np.ndarray,
    via_times: np.ndarray,
    via_positions: np.ndarray,
    *,
    pose: str = "position",
    cell: Cell | None = None,
) -> PlannedPath | Fault:
    """The planner's path, or the Fault its failure is: no answer in time (recovery_timeout) or an
    error reply (recovery_error). With ``pose`` "full" the request carries ``cell``'s joints and tool
    orientation now, and an answer without a joint trajectory is a recovery_error."""
    try:
        if pose != "full":
            return planner(method, query_times, via_times, via_positions)
        path = planner(
            method, query_times, via_times, via_positions, joints=cell.joints(), orientation=cell.tool_orientation()
        )
        if path.joint_positions is None:
            return Fault("recovery_error", "the recovery answer carries no joint trajectory for the cell's robot")
        return path
    except ServiceUnavailableError as exc:
        return Fault("recovery_timeout", str(exc))
    except RobocellError as exc:
        return Fault("recovery_error", f"{exc.code}: {exc}")
    except ValidationError as exc:  # the request itself did not validate: nothing was sent
        return Fault("recovery_error", f"the recovery request is invalid: {exc.errors()[0]['msg']}")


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
    planned_duration_s: float | None = None  # the recovered path's duration as planned, s
    stretched_duration_s: float | None = None  # ... after slowing it to the joint limits, s
    route: str | None = None  # how the via-points pass the obstacles: over | around_inside | around_outside
    yaw_error_rad: float | None = None  # the placed object's yaw from the slot's (Cell.slot_yaw_error)

    @property
    def oriented(self) -> bool:
        """Placed and turned to the slot within SLOT_YAW_TOLERANCE."""
        return self.placed and self.yaw_error_rad is not None and abs(self.yaw_error_rad) <= SLOT_YAW_TOLERANCE


def _as_list(obstacles) -> list[Obstacle]:
    if obstacles is None:
        return []
    return [obstacles] if isinstance(obstacles, Obstacle) else list(obstacles)


def safe_height(obstacles, contact_z: float | None = None, margin: float = CLEARANCE_MARGIN) -> float:
    """Tool height that keeps the held load ``margin`` m above the tallest of ``obstacles`` (one Obstacle or
    several; or above the highest contact point, if that was higher), m."""
    heights = [o.height for o in _as_list(obstacles)] + ([contact_z] if contact_z is not None else [])
    return max(heights, default=0.0) + LOAD_DROP + margin


def obstacle_window(times: np.ndarray, path: np.ndarray, obstacles, xy_margin: float = XY_MARGIN):
    """First and last time (s) at which the path's (N, 3) horizontal position lies over the footprint of any
    of ``obstacles`` (one Obstacle or several) grown by ``xy_margin``; None when it never does."""
    inside = np.zeros(len(path), bool)
    for obstacle in _as_list(obstacles):
        inside |= obstacle.contains_xy(path[:, :2], xy_margin)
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
    obstacles,
    window,
    *,
    contact_z: float | None = None,
    margin: float = CLEARANCE_MARGIN,
    source: str = "geometry",
) -> ViaPoints:
    """(b) Via-points over the obstacles: the skill's path lifted smoothly (over RAMP s) to the safe height
    of the obstacles the path crosses and kept there while it crosses the grown footprints."""
    crossed = [o for o in _as_list(obstacles) if obstacle_window(times, mean, o) is not None] or _as_list(obstacles)
    via_t = via_times_over(window)
    lifted = corrective_path(times, mean, window, safe_height(crossed, contact_z, margin), ramp=RAMP)
    return ViaPoints(via_t, np.array([interpolate_path(times, lifted, t) for t in via_t]), source)


def around_via_points(
    times: np.ndarray, mean: np.ndarray, obstacles, window, *, side: int, source: str = "geometry"
) -> ViaPoints | None:
    """Via-points beside the obstacles at the path's own height: across the window the path is shifted
    radially (about the robot base; ``side`` -1 towards it, +1 away) by the smallest shift, ramped in and
    out over RAMP s, that keeps the tool XY_MARGIN m outside every footprint. None when no shift up to
    AROUND_MAX m does."""
    obstacles = _as_list(obstacles)
    up = smoothstep((times - (window[0] - RAMP)) / RAMP)
    down = 1.0 - smoothstep((times - window[1]) / RAMP)
    weight = np.minimum(up, down)[:, None]
    radial = mean[:, :2] / np.maximum(np.linalg.norm(mean[:, :2], axis=1, keepdims=True), 1e-9)
    for shift in np.arange(AROUND_STEP, AROUND_MAX + 1e-9, AROUND_STEP):
        moved = mean.copy()
        moved[:, :2] += side * shift * weight * radial
        if not any(o.contains_xy(moved[:, :2], XY_MARGIN).any() for o in obstacles):
            via_t = via_times_over(window)
            return ViaPoints(via_t, np.array([interpolate_path(times, moved, t) for t in via_t]), source)
    return None


def plan_via_points(
    cell: Cell,
    times: np.ndarray,
    mean: np.ndarray,
    obstacles,
    window,
    *,
    contact_z: float | None = None,
    source: str = "geometry",
) -> tuple[ViaPoints | None, str | Fault]:
    """Via-points past ``obstacles``: over them when the arm reaches the safe height there, else around
    them (towards the base first: the arm's links then stay clear of a tall obstacle), else none.

    Returns (via-points, route "over" | "around_inside" | "around_outside") or (None, the Fault that says
    why each way failed)."""
    reasons = []
    over = geometric_via_points(times, mean, obstacles, window, contact_z=contact_z, source=source)
    fault = _via_fault(cell, over)
    if fault is None:
        return over, "over"
    reasons.append(f"over: {fault.message}")
    for side, route in ((-1, "around_inside"), (1, "around_outside")):
        around = around_via_points(times, mean, obstacles, window, side=side, source=source)
        if around is None:
            reasons.append(f"{route}: no shift up to {AROUND_MAX} m clears the footprints")
            continue
        fault = _via_fault(cell, around)
        if fault is None:
            return around, route
        reasons.append(f"{route}: {fault.message}")
    return None, Fault("no_way_past", "no way past the obstacles: " + "; ".join(reasons), float(window[0]))


def _via_fault(cell: Cell, via: ViaPoints) -> Fault | None:
    """Via-points outside the workspace or out of reach, as a Fault."""
    bad = workspace_margins(via.positions).min(axis=1) < 0.0
    if np.any(bad):
        i = int(np.argmax(bad))
        return Fault(
            "unreachable_via_point",
            f"via-point at t={via.times[i]:.2f} s, {np.round(via.positions[i], 3).tolist()} m, leaves the workspace",
            float(via.times[i]),
            via.positions[i].tolist(),
        )
    return unreachable_via_point(cell, via)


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
    via_factory: Callable[[tuple[float, float], float | None], ViaPoints | tuple[ViaPoints | None, str | Fault]],
    duration: float,
    *,
    obstacles=None,
    perception=None,
    pose: str = "full",
) -> Recovery:
    """Back off, get via-points, ask the planner, check and execute the path from the back-off point, drop
    the object and check that it lies in the container (and how far it is turned from the slot). The arm
    holds still on any fault. ``pose`` "full": the arm keeps its tool's yaw while it backs off, and asks
    for and executes the path's joint trajectory (see ask_planner).

    ``obstacles``: the obstacle model the window is computed from (the estimates of ``perception``, or the
    scenario's boxes as an oracle; None: the scenario's). With ``perception`` the via-points and the path
    must lie where a camera sees, and the path's swept volume must miss every point the cameras saw.
    """
    obstacles = cell.scenario.obstacles if obstacles is None else obstacles
    timings: dict[str, float] = {}
    contact_z = max((c["point"][2] for c in anomaly.contacts), default=None)
    window = obstacle_window(nominal_times, nominal_mean, obstacles)
    if window is None:  # stopped by tracking error away from the obstacle: clear the stop point
        window = (anomaly.stop_time, anomaly.stop_time)
    start = max(window[0], RAMP)  # leave room for the climb
    window = (start, max(window[1], start))
    t_back = retreat_time(window, anomaly.stop_time)
    back = interpolate_path(nominal_times, nominal_mean, t_back)
    started = time.perf_counter()
    cell.move_to(back, seconds=1.0, yaw=cell.tool_yaw() if pose == "full" else None)
    timings["retreat_s"] = time.perf_counter() - started
    outcome = Recovery(status="fault", retreat_time=t_back, retreat_position=cell.tool_position(), timings=timings)

    started = time.perf_counter()
    made = via_factory(window, contact_z)
    timings["via_points_s"] = time.perf_counter() - started
    over, route = made if isinstance(made, tuple) else (made, "over")
    if over is None:
        return _stopped(cell, outcome, route)
    outcome.route = route
    # The path must start where the arm now is: the back-off position is the first via-point; later ones
    # keep strictly increasing times (a window at the very start leaves none before it).
    keep = np.flatnonzero(over.times > t_back)
    keep = keep[np.concatenate([[True], np.diff(over.times[keep]) > 1e-6])] if len(keep) else keep
    via = ViaPoints(
        np.concatenate([[t_back], over.times[keep]]),
        np.vstack([outcome.retreat_position, over.positions[keep]]),
        over.source,
        over.corrective,
    )
    outcome.via = via
    fault = unreachable_via_point(cell, via) or _perception_fault(perception, via.times, via.positions, "via-point")
    if fault is not None:
        return _stopped(cell, outcome, fault)

    query = np.linspace(t_back, duration, QUERY_POINTS)
    started = time.perf_counter()
    path = ask_planner(planner, method, query, via.times, via.positions, pose=pose, cell=cell)
    if isinstance(path, Fault):
        return _stopped(cell, outcome, path)
    timings["plan_s"] = time.perf_counter() - started
    outcome.path = path
    fault = _perception_fault(perception, path.times, path.mean, "path point")
    if fault is not None:
        return _stopped(cell, outcome, fault)
    run_times, fault = fit_path(cell, path)
    outcome.planned_duration_s = float(path.times[-1] - path.times[0])
    outcome.stretched_duration_s = float(run_times[-1] - run_times[0])
    if fault is not None:
        return _stopped(cell, outcome, between_via_points(fault, via))

    started = time.perf_counter()
    execution = execute_path(cell, path, run_times)
    timings["execute_s"] = time.perf_counter() - started
    outcome.execution = execution
    if execution.status == "anomaly":
        outcome.status, outcome.reason = "anomaly", f"recovered path touched again: {execution.reason}"
        return outcome
    outcome.placed, outcome.yaw_error_rad = release_and_score(cell)
    outcome.status = "recovered" if outcome.placed else "not_placed"
    outcome.reason = "object in the container" if outcome.placed else "object missed the container"
    return outcome


def fit_path(cell: Cell, path: PlannedPath) -> tuple[np.ndarray, Fault | None]:
    """The run times (N,) s of ``path`` and the Fault that refuses it: its joint trajectory checked and timed
    by executor.fit_joint_trajectory when it has one, else its positions by executor.fit_to_joint_limits."""
    if path.joint_positions is None:
        return fit_to_joint_limits(cell, path.times, path.mean)
    return fit_joint_trajectory(cell, path.times, path.mean, path.joint_times, path.joint_positions)


def execute_path(cell: Cell, path: PlannedPath, run_times: np.ndarray, monitor=None) -> Execution:
    """Follow ``path`` on the clock ``run_times`` (from fit_path): its joint trajectory when it has one (the arm
    first moves to the trajectory's start), else the cell's IK of its positions. Times of the result are
    skill times."""
    if path.joint_positions is not None and np.max(np.abs(cell.joints() - path.joint_positions[0])) > 1e-3:
        cell.move_joints(path.joint_positions[0], seconds=0.5)
    execution = track_path(cell, run_times, path.mean, joint_targets=path.joint_positions, monitor=monitor)
    return in_skill_time(execution, run_times, path.times)


def release_and_score(cell: Cell) -> tuple[bool, float | None]:
    """Let the held object go and let it settle: (it lies in the container, its yaw from the slot's, rad)."""
    held = cell.held
    cell.release()
    cell.step(int(0.8 / cell.dt))
    if held is None:
        return False, None
    return cell.in_container(held), cell.slot_yaw_error(held)


def _perception_fault(perception, times: np.ndarray, positions: np.ndarray, what: str) -> Fault | None:
    """A point no camera sees, or a swept volume through what the cameras saw, as a Fault (None: fine)."""
    if perception is None:
        return None
    from robocell.cell_sim.perception import swept_conflict, unseen_point

    column = np.vstack([positions, positions - (0.0, 0.0, LOAD_DROP)])
    unseen = unseen_point(perception, column)
    if unseen is not None:
        i = unseen % len(positions)
        return Fault(
            "unseen_region",
            f"{what} at t={times[i]:.2f} s, {np.round(positions[i], 3).tolist()} m, lies where no camera sees",
            float(times[i]),
            np.asarray(positions[i], float).tolist(),
        )
    hit = swept_conflict(times, positions, perception.points, radius=TOOL_RADIUS, drop=LOAD_DROP)
    if hit is not None:
        return Fault(
            "path_meets_seen_obstacle",
            f"{what} at t={times[hit]:.2f} s, {np.round(positions[hit], 3).tolist()} m: the tool and its load "
            "would sweep through points the cameras see",
            float(times[hit]),
            np.asarray(positions[hit], float).tolist(),
        )
    return None


def between_via_points(fault: Fault, via: ViaPoints) -> Fault:
    """A path fault at a time between two via-points, told with them: how far the path point lies from the
    straight line between them (the planner moved the path away from its via-points there, the via-points
    themselves were inside the workspace). Other faults come back as they are."""
    if fault.code != "outside_workspace" or fault.time is None or fault.position is None or len(via.times) < 2:
        return fault
    k = int(np.searchsorted(via.times, fault.time))
    if not 0 < k < len(via.times):
        return fault
    (t0, t1), (p0, p1) = via.times[k - 1 : k + 1], via.positions[k - 1 : k + 1]
    line = p0 + (p1 - p0) * (fault.time - t0) / (t1 - t0)
    away = float(np.linalg.norm(np.asarray(fault.position) - line))
    return Fault(
        fault.code,
        f"{fault.message}; between the via-points at t={t0:.2f} s, {np.round(p0, 3).tolist()} m and "
        f"t={t1:.2f} s, {np.round(p1, 3).tolist()} m, {away * 1000:.0f} mm from the straight line between them",
        fault.time,
        fault.position,
    )


def _stopped(cell: Cell, outcome: Recovery, fault: Fault) -> Recovery:
    cell.hold()
    outcome.status, outcome.fault, outcome.reason = "fault", fault, f"{fault.code}: {fault.message}"
    return outcome
