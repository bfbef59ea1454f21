"""One pick-and-place run in a scenario: nominal execution of the learned skill, and recovery when the
obstacle stops it (by contact, or before contact when the cameras see the path's swept volume meet
something). Transport-agnostic: the planner decides whether lfd runs in-process or over Zenoh."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robocell.cell_sim import DETECT_MODES, POSE_MODES, VIA_SOURCES
from robocell.cell_sim.cell import GRASP_HANG, SLOT_YAW_TOLERANCE, Cell, aligned_yaw
from robocell.cell_sim.executor import Execution, Fault
from robocell.cell_sim.recovery import (
    LOAD_DROP,
    QUERY_POINTS,
    PlannedPath,
    Planner,
    Recovery,
    ask_planner,
    corrective_via_points,
    execute_path,
    fit_path,
    plan_via_points,
    recover,
    release_and_score,
)
from robocell.cell_sim.scenario import Scenario
from robocell.lfd.errors import InputError

PRECONTACT_RADIUS = 0.06  # m about the tool: what the cameras see closer than this stops the arm ...
PRECONTACT_DROP = LOAD_DROP + 0.02  # ... from this far below the tool upwards ...
PRECONTACT_LEAD = 0.3  # ... this much path time before it would get there, s
LOOK_EVERY_S = 1.0  # s of path time between looks while the path runs (pre-contact mode)


@dataclass
class Nominal:
    """The learned path executed as taught: the planned path and its execution (the execution's status:
    completed | anomaly), or the fault that kept the arm at the grasp (no path, or a path refused)."""

    path: PlannedPath | None
    execution: Execution | None
    placed: bool = False
    fault: Fault | None = None
    perception: object | None = None  # the look taken after the grasp (cell_sim.perception.Perception)
    stretched_duration_s: float | None = None  # the path's duration once fitted to the joint limits, s
    yaw_error_rad: float | None = None  # the placed object's yaw from the slot's (Cell.slot_yaw_error)

    @property
    def collided(self) -> bool:
        return self.execution is not None and self.execution.collided

    @property
    def oriented(self) -> bool:
        """Placed and turned to the slot within SLOT_YAW_TOLERANCE."""
        return self.placed and self.yaw_error_rad is not None and abs(self.yaw_error_rad) <= SLOT_YAW_TOLERANCE


class Sensing:
    """The cell's cameras: the background of the empty workspace learned once, looks taken on demand, every
    look kept (for the report's timings)."""

    def __init__(self, scenario: Scenario, rng: np.random.Generator, background=None):
        from robocell.cell_sim.perception import learn_background

        self.rng = rng
        if background is None:
            with Cell(scenario.without_obstacle()) as empty:  # the workspace before anything unexpected came
                background = learn_background(empty, scenario.cameras, scenario.sensor, rng)
        self.background = background
        self.looks: list = []

    def look(self, cell: Cell):
        from robocell.cell_sim.perception import look

        perception = look(cell, self.background, self.rng)
        self.looks.append(perception)
        return perception

    @property
    def frame_ms(self) -> list[float]:
        return [p.frame_ms for p in self.looks]


@dataclass
class RunResult:
    scenario: Scenario
    method: str
    via_source: str
    nominal: Nominal
    recovery: Recovery | None
    detect: str = "contact"
    sensing: Sensing | None = None
    pose: str = "full"


def pick(cell: Cell, index: int, *, square: bool = False) -> np.ndarray:
    """Move above object ``index``, down to it and grasp it; the grasp position (3,) of the tool. ``square``:
    the tool turns square to the object's sides as it lies (its yaw modulo a quarter turn nearest the
    slot's), else its yaw is left free."""
    grasp = cell.object_position(index) + (0.0, 0.0, GRASP_HANG)

    def yaw():
        return aligned_yaw(cell.object_yaw(index), cell.scenario.slot_yaw) if square else None

    cell.move_to(grasp + (0.0, 0.0, 0.06), seconds=0.6, yaw=yaw())
    cell.move_to(grasp, seconds=0.5, yaw=yaw())
    if cell.grasp_nearest() is None:
        raise InputError(
            f"could not grasp object {index} at {np.round(grasp, 3).tolist()}", field="pick_index", value=index
        )
    return cell.tool_position()


def nominal_run(
    cell: Cell,
    planner: Planner,
    method: str,
    duration: float,
    *,
    detect: str = "contact",
    sensing: Sensing | None = None,
    pose: str = "full",
) -> Nominal:
    """Pick the scenario's object, carry it to the start of the learned mean path (the method's prior, no
    via-points) and execute that path, slowed to the joint limits where it needs to be.

    ``pose`` "full": the tool takes the object square to its sides, the path is asked with the tool's
    orientation at the grasp as its first via-orientation and with a joint trajectory, which the arm
    executes; "position": the learned position path by the cell's IK, tool yaw free (see POSE_MODES).

    With ``sensing`` the cameras look once the object is held. With ``detect`` "precontact" (needs
    ``sensing``) the arm does not start, or stops, PRECONTACT_LEAD s of path time before the tool and its
    load would come within PRECONTACT_RADIUS of a point the cameras see or enter what no camera sees; it
    looks again every LOOK_EVERY_S s while it moves. Execution times are skill times.
    """
    if detect not in DETECT_MODES:
        raise InputError(
            f"detect must be one of {', '.join(DETECT_MODES)}; got {detect!r}", field="detect", value=detect
        )
    if detect == "precontact" and sensing is None:
        raise InputError("pre-contact detection needs the cameras (sensing)", field="detect", value=detect)
    check_pose(pose)
    start = pick(cell, cell.scenario.pick_index, square=pose == "full")
    perception = None
    if sensing is not None:
        try:
            perception = sensing.look(cell)
        except InputError as exc:
            cell.hold()
            return Nominal(None, None, fault=Fault("perception_failed", str(exc)))
    query = np.linspace(0.0, duration, QUERY_POINTS)
    path = ask_planner(planner, method, query, np.zeros(0), np.zeros((0, 3)), pose=pose, cell=cell)
    if isinstance(path, Fault):
        cell.hold()
        return Nominal(None, None, fault=path, perception=perception)
    run_times, fault = fit_path(cell, path)
    if fault is not None:
        cell.hold()
        return Nominal(path, None, fault=fault, perception=perception)
    if path.joint_positions is None and np.linalg.norm(path.mean[0] - start) > 0.002:  # the object lies off the
        cell.move_to(path.mean[0], seconds=0.5)  # taught start (a joint trajectory starts where the arm is)
    monitor = None
    if detect == "precontact":
        monitor = precontact_monitor(cell, sensing, run_times, path.mean, perception)
    execution = execute_path(cell, path, run_times, monitor)
    placed, yaw_error = False, None
    if execution.status == "completed":
        placed, yaw_error = release_and_score(cell)
    return Nominal(
        path,
        execution,
        placed,
        perception=perception,
        stretched_duration_s=float(run_times[-1]),
        yaw_error_rad=yaw_error,
    )


def check_pose(pose: str) -> None:
    if pose not in POSE_MODES:
        raise InputError(f"pose must be one of {', '.join(POSE_MODES)}; got {pose!r}", field="pose", value=pose)


def precontact_stop(perception, times: np.ndarray, positions: np.ndarray, after: float):
    """(time to stop, reason) for the part of the path after ``after`` s, or None when it is clear: the
    first sample whose swept column meets a seen point, or that no camera sees, minus PRECONTACT_LEAD."""
    from robocell.cell_sim.perception import swept_conflict, unseen_point

    rest = np.flatnonzero(times >= after)
    if len(rest) == 0:
        return None
    t, p = times[rest], positions[rest]
    hit = swept_conflict(t, p, perception.points, radius=PRECONTACT_RADIUS, drop=PRECONTACT_DROP)
    unseen = unseen_point(perception, np.vstack([p, p - (0.0, 0.0, LOAD_DROP)]))
    unseen = None if unseen is None else unseen % len(p)
    found = [(i, what) for i, what in ((hit, "meet what the cameras see"), (unseen, "enter what no camera sees"))]
    found = [(i, what) for i, what in found if i is not None]
    if not found:
        return None
    i, what = min(found)
    return (
        max(float(t[i]) - PRECONTACT_LEAD, after),
        f"pre-contact: at t={t[i]:.2f} s the tool and its load at {np.round(p[i], 3).tolist()} m would {what}",
    )


def precontact_monitor(cell: Cell, sensing: Sensing, times: np.ndarray, positions: np.ndarray, first):
    """A track_path monitor: stop before the path meets what the cameras see (looks again every LOOK_EVERY_S
    s of path time; a look that fails stops the arm too)."""
    state = {"stop": precontact_stop(first, times, positions, times[0]), "next": times[0] + LOOK_EVERY_S}

    def monitor(t: float) -> str | None:
        if t >= state["next"]:
            state["next"] += LOOK_EVERY_S
            try:
                seen = precontact_stop(sensing.look(cell), times, positions, t)
            except InputError as exc:
                return f"pre-contact: the cameras failed ({exc})"
            if seen is not None and (state["stop"] is None or seen[0] < state["stop"][0]):
                state["stop"] = seen
        if state["stop"] is not None and t >= state["stop"][0]:
            return state["stop"][1]
        return None

    return monitor


def via_factory(source: str, cell: Cell, nominal: Nominal, rng: np.random.Generator, reference=None):
    """The via-point source for ``recover``: 'corrective' (a), 'perception' (b, the estimated obstacles of
    the look after the grasp) or 'geometry' (b, the scenario's true obstacles: an oracle). The via-points
    follow ``reference`` ((N,) times s, (N, 3) positions m) where given, else the nominal path."""
    times, mean = (nominal.path.times, nominal.path.mean) if reference is None else reference
    if source in ("geometry", "perception"):
        obstacles = planning_obstacles(source, cell, nominal)
        return lambda window, contact_z: plan_via_points(
            cell, times, mean, obstacles, window, contact_z=contact_z, source=source
        )
    if source == "corrective":
        obstacle = cell.scenario.obstacle  # the person giving the demonstration sees the real obstacle
        return lambda window, contact_z: corrective_via_points(
            cell.scenario, cell.scenario.pick_index, times, mean, obstacle, window, contact_z=contact_z, rng=rng
        )
    raise InputError(
        f"via-point source must be one of {', '.join(VIA_SOURCES)}; got {source!r}", field="via_source", value=source
    )


def planning_obstacles(source: str, cell: Cell, nominal: Nominal) -> list:
    """The obstacle model a recovery plans with: the estimates for 'perception', the truth otherwise."""
    if source == "perception":
        if nominal.perception is None:
            raise InputError("via-points from perception need the cameras (sensing)", field="via_source", value=source)
        return list(nominal.perception.estimates)
    return list(cell.scenario.obstacles)


def recover_run(
    cell: Cell,
    planner: Planner,
    method: str,
    nominal: Nominal,
    source: str,
    rng,
    duration: float,
    pose: str = "full",
    reference=None,
):
    """recover() after ``nominal`` stopped, with the obstacle model and perception checks of ``source``.
    ``reference`` ((N,) times s, (N, 3) positions m): the path the obstacle window, the back-off point and
    the via-points are taken from instead of the nominal path (the same for every method of a benchmark)."""
    times, mean = (nominal.path.times, nominal.path.mean) if reference is None else reference
    return recover(
        cell,
        planner,
        method,
        times,
        mean,
        nominal.execution,
        via_factory(source, cell, nominal, rng, (times, mean)),
        duration,
        obstacles=planning_obstacles(source, cell, nominal) if source != "corrective" else None,
        perception=nominal.perception,
        pose=pose,
    )


def run_scenario(
    scenario: Scenario,
    planner: Planner,
    method: str,
    duration: float,
    *,
    via_source: str = "geometry",
    detect: str = "contact",
    seed: int = 0,
    gui: bool = False,
    sensing: Sensing | None = None,
    pose: str = "full",
    reference=None,
) -> RunResult:
    """The learned skill in ``scenario``: nominal run; if the obstacle stops it, recovery. The cameras are
    used (``sensing``, learned here unless given) for via-points from perception and pre-contact detection.
    ``reference``: the path the recovery's via-points follow instead of the nominal one (see recover_run)."""
    if sensing is None and (via_source == "perception" or detect == "precontact"):
        sensing = Sensing(scenario, np.random.default_rng(seed + 7))
    with Cell(scenario, gui=gui) as cell:
        nominal = nominal_run(cell, planner, method, duration, detect=detect, sensing=sensing, pose=pose)
        recovery = None
        if nominal.execution is not None and nominal.execution.status == "anomaly":
            rng = np.random.default_rng(seed)
            recovery = recover_run(cell, planner, method, nominal, via_source, rng, duration, pose, reference)
    return RunResult(scenario, method, via_source, nominal, recovery, detect, sensing, pose)
