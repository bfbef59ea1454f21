"""Following a time-parameterised tool path in the cell, watching for anomalies, refusing unsafe paths.

The executor turns a Cartesian path (skill time, positions) into joint targets by IK at the control rate
and stops the arm (holds the measured joints) the moment the arm or its load touches the obstacle or the
tool lags its target by more than the tracking threshold, or when a monitor (the pre-contact check of what
the cameras see) says so. Before moving it checks the whole path: inside the workspace and reachable by IK
within the joint limits; a path faster than the joints can follow is slowed down to their velocity and
acceleration limits (lfd.timescaling, toppra) where it needs to be, and keeps its timing elsewhere. A path
that fails stays unexecuted and the result says why.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from robocell.cell_sim.cell import ARM_ACCELERATION, ARM_VELOCITY, IK_POSITION_TOL, PEDESTAL_HEIGHT, Cell
from robocell.lfd.errors import RobocellError
from robocell.lfd.orientation import continuous

CONTROL_EVERY = 4  # physics steps per IK update (240 Hz physics, 60 Hz IK)
TRACKING_THRESHOLD = 0.03  # m; a larger lag of the tool behind its target is an anomaly
RECORD_EVERY = 4  # physics steps per recorded sample
# Workspace: a cylinder shell about the base, above the table, below the reach of the arm.
WORKSPACE_RADIUS = (0.12, 0.62)
WORKSPACE_Z = (0.03, PEDESTAL_HEIGHT + 0.55)
CHECK_SAMPLES = 60  # path points checked by IK before execution


@dataclass
class Fault:
    """Why a path was refused. code: outside_workspace | unreachable | joint_velocity_limit |
    unreachable_via_point | no_way_past | unseen_region | path_meets_seen_obstacle | perception_failed |
    recovery_timeout | recovery_error."""

    code: str
    message: str
    time: float | None = None
    position: list[float] | None = None

    def to_dict(self) -> dict:
        return {"code": self.code, "message": self.message, "time": self.time, "position": self.position}


@dataclass
class Execution:
    """What happened while following a path. status: completed | anomaly | fault."""

    status: str
    times: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (M,) skill time, s
    commanded: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (M, 3) targets, m
    actual: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (M, 3) measured tool, m
    orientations: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # (M, 4) measured tool, x y z w
    link_poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 7)))  # (M, L, 7) Cell.link_poses()
    link_names: tuple[str, ...] = ()  # the L links of link_poses (Cell.link_names)
    contacts: list[dict] = field(default_factory=list)  # first contacts: {"time", "what", "point"}
    contact_steps: int = 0  # physics steps with at least one obstacle contact
    max_tracking_error: float = 0.0  # m
    min_clearance: float = math.inf  # m, arm or load to obstacle
    stop_time: float | None = None  # skill time at which the arm stopped (anomaly)
    stop_position: np.ndarray | None = None
    reason: str = ""
    fault: Fault | None = None
    detected_by: str | None = None  # what stopped the arm: contact | tracking | precontact

    @property
    def collided(self) -> bool:
        return self.contact_steps > 0


def interpolate_path(times: np.ndarray, positions: np.ndarray, query: float) -> np.ndarray:
    """Linear interpolation of a path (N,), (N, C) (positions or joints) at one time; clamps outside the range."""
    return np.array([np.interp(query, times, positions[:, d]) for d in range(positions.shape[1])])


def path_fault(cell: Cell, times: np.ndarray, positions: np.ndarray) -> Fault | None:
    """Refuse a path that leaves the workspace, that IK cannot reach within the joint limits, or that
    needs faster joints than the arm has. Returns None when the path is fine."""
    fault, samples = _check_reach(cell, times, positions)
    return fault if fault is not None else _speed_fault(np.asarray(times, float), positions, *samples)


def fit_to_joint_limits(cell: Cell, times: np.ndarray, positions: np.ndarray) -> tuple[np.ndarray, Fault | None]:
    """The path's times (N,), s, slowed down where its joints would exceed their velocity or acceleration
    limits, and the Fault that refuses it (None: executable).

    The workspace and reach checks of path_fault come first. The IK joints of the checked samples are
    time-scaled by lfd.timescaling.time_scale (toppra, rest to rest); each segment between samples takes the
    longer of its planned and its time-scaled duration, so the path keeps its taught timing where the joints
    can follow it. Positions are unchanged: only the clock of the path stretches.
    """
    times = np.asarray(times, float)
    fault, samples = _check_reach(cell, times, positions)
    if fault is not None:
        return times, fault
    indices, joints = samples
    if _speed_fault(times, positions, indices, joints) is None:
        return times, None
    from robocell.lfd.timescaling import time_scale

    try:
        scaled = time_scale(joints, ARM_VELOCITY, ARM_ACCELERATION)
    except RobocellError as exc:
        return times, Fault("joint_velocity_limit", f"the path is too fast for the joints and cannot be slowed: {exc}")
    sample_times = times[indices]
    durations = np.maximum(np.diff(sample_times), np.diff(scaled.times))
    stretched = np.concatenate([[sample_times[0]], sample_times[0] + np.cumsum(durations)])
    new_times = np.interp(times, sample_times, stretched)
    return new_times, _speed_fault(new_times, positions, indices, joints, slack=1.05)


def _check_reach(cell: Cell, times, positions) -> tuple[Fault | None, tuple[np.ndarray, np.ndarray] | None]:
    """Workspace and IK checks of a path: (the Fault, None) or (None, (sample indices (S,), joints (S, 6)))."""
    times = np.asarray(times, float)
    positions = np.asarray(positions, float)
    fault = _workspace_fault(times, positions)
    if fault is not None:
        return fault, None
    indices = np.unique(np.linspace(0, len(times) - 1, min(CHECK_SAMPLES, len(times))).round().astype(int))
    joints = cell.joints()
    solved = []
    for i in indices:
        joints, residual = cell.solve_ik(positions[i], joints)
        if residual > IK_POSITION_TOL:
            return Fault(
                "unreachable",
                f"path point at t={times[i]:.2f} s, {np.round(positions[i], 3).tolist()} m, is out of "
                f"the arm's reach within its joint limits (IK residual {residual * 1000:.1f} mm)",
                float(times[i]),
                positions[i].tolist(),
            ), None
        solved.append(joints)
    return None, (indices, np.array(solved))


def _workspace_fault(times: np.ndarray, positions: np.ndarray) -> Fault | None:
    """A path of the wrong shape, with non-finite values or leaving the workspace, as a Fault."""
    if positions.ndim != 2 or positions.shape[1] != 3 or len(times) != len(positions) or len(times) < 2:
        return Fault(
            "unreachable",
            f"a path needs (N,) times and (N, 3) positions with N >= 2, got {times.shape} and {positions.shape}",
        )
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(positions))):
        return Fault("outside_workspace", "the path holds NaN or infinite values")
    margins = workspace_margins(positions)
    outside = margins.min(axis=1) < 0.0
    if np.any(outside):
        i = int(np.argmax(outside))
        crossed = int(margins[i].argmin())
        deepest = int(np.argmin(margins[:, crossed]))  # where the path is farthest past that bound
        bound = WORKSPACE_BOUNDS[crossed]
        return Fault(
            "outside_workspace",
            f"path point at t={times[i]:.2f} s, {np.round(positions[i], 3).tolist()} m, leaves the "
            f"workspace (radius {WORKSPACE_RADIUS[0]}..{WORKSPACE_RADIUS[1]} m, z {WORKSPACE_Z[0]}.."
            f"{WORKSPACE_Z[1]} m): {bound}, farthest past it by {-margins[deepest, crossed] * 1000:.0f} mm at "
            f"t={times[deepest]:.2f} s",
            float(times[i]),
            positions[i].tolist(),
        )
    return None


#: The workspace's bounds, in the column order of workspace_margins.
WORKSPACE_BOUNDS = (
    f"radius below {WORKSPACE_RADIUS[0]} m (the pedestal's column)",
    f"radius beyond {WORKSPACE_RADIUS[1]} m (out of reach)",
    f"below z {WORKSPACE_Z[0]} m (the held object in the table top at z 0)",
    f"above z {WORKSPACE_Z[1]} m",
)


def workspace_margins(positions: np.ndarray) -> np.ndarray:
    """How far each tool position (N, 3) m lies inside each bound of the workspace (N, 4) m, in the order of
    WORKSPACE_BOUNDS: negative past that bound."""
    positions = np.asarray(positions, float).reshape(-1, 3)
    radius = np.hypot(positions[:, 0], positions[:, 1])
    return np.column_stack(
        [
            radius - WORKSPACE_RADIUS[0],
            WORKSPACE_RADIUS[1] - radius,
            positions[:, 2] - WORKSPACE_Z[0],
            WORKSPACE_Z[1] - positions[:, 2],
        ]
    )


def fit_joint_trajectory(
    cell: Cell, times: np.ndarray, positions: np.ndarray, joint_times: np.ndarray, joints: np.ndarray
) -> tuple[np.ndarray, Fault | None]:
    """The run times (N,), s, of a received joint trajectory ``joints`` (N, 6) rad, timed ``joint_times``
    (N,) s, along the path ``positions`` (N, 3) m at skill ``times`` (N,) s; and the Fault that refuses it
    (None: executable).

    The checks of path_fault, on the cell's own model of the arm: the path inside the workspace, the
    joints within the cell's limits, the cell's forward kinematics of the joints on the path within
    IK_POSITION_TOL (so the service's robot model and base agree with the cell), and no joint faster
    than its limit. The trajectory comes timed by lfd.timescaling (the fastest within the robot model's
    limits); each segment takes the longer of that and its planned duration, so the path keeps its taught
    timing where the joints can follow it (as fit_to_joint_limits).
    """
    times = np.asarray(times, float)
    positions = np.asarray(positions, float)
    joints = np.asarray(joints, float)
    joint_times = np.asarray(joint_times, float)
    fault = _workspace_fault(times, positions)
    if fault is not None:
        return times, fault
    if joints.shape != (len(times), len(cell.lower)) or joint_times.shape != times.shape:
        return times, Fault(
            "unreachable",
            f"the joint trajectory has {joints.shape} joints at {joint_times.shape} times for a path of "
            f"{len(times)} points and an arm of {len(cell.lower)} joints",
        )
    outside = np.flatnonzero(np.any((joints < cell.lower - 1e-6) | (joints > cell.upper + 1e-6), axis=1))
    if outside.size:
        i = int(outside[0])
        return times, Fault(
            "unreachable",
            f"the joint trajectory leaves the joint limits at t={times[i]:.2f} s: {np.round(joints[i], 3).tolist()}",
            float(times[i]),
            positions[i].tolist(),
        )
    indices = np.unique(np.linspace(0, len(times) - 1, min(CHECK_SAMPLES, len(times))).round().astype(int))
    misses = np.linalg.norm(cell.tool_positions_at(joints[indices]) - positions[indices], axis=1)
    worst = int(np.argmax(misses))
    if misses[worst] > IK_POSITION_TOL:
        i = int(indices[worst])
        return times, Fault(
            "unreachable",
            f"the joint trajectory puts the tool {misses[worst] * 1000:.1f} mm from the path point at "
            f"t={times[i]:.2f} s, {np.round(positions[i], 3).tolist()} m",
            float(times[i]),
            positions[i].tolist(),
        )
    durations = np.maximum(np.diff(times), np.diff(joint_times))
    run_times = np.concatenate([[times[0]], times[0] + np.cumsum(durations)])
    return run_times, _speed_fault(run_times, positions, np.arange(len(times)), joints, slack=1.05)


def _speed_fault(times, positions, indices, joints, slack: float = 1.0) -> Fault | None:
    """The first sample pair whose joints move faster than their limits (times ``slack``), as a Fault."""
    dt = np.maximum(np.diff(times[indices]), 1e-9)
    speed = np.abs(np.diff(joints, axis=0)) / dt[:, None]
    too_fast = speed > slack * np.asarray(ARM_VELOCITY)
    if not np.any(too_fast):
        return None
    k, j = np.argwhere(too_fast)[0]
    i = indices[k + 1]
    return Fault(
        "joint_velocity_limit",
        f"joint_{j + 1} would need {speed[k, j]:.2f} rad/s near t={times[i]:.2f} s, above its limit "
        f"{ARM_VELOCITY[j]} rad/s",
        float(times[i]),
        np.asarray(positions[i], float).tolist(),
    )


def track_path(
    cell: Cell,
    times: np.ndarray,
    positions: np.ndarray,
    *,
    detect: bool = True,
    tracking_threshold: float = TRACKING_THRESHOLD,
    joint_targets: np.ndarray | None = None,
    yaws: np.ndarray | None = None,
    monitor: Callable[[float], str | None] | None = None,
) -> Execution:
    """Follow ``positions`` (N, 3) at ``times`` (N,) (skill time, s) with the tool; see module doc.

    With ``detect`` the arm stops at the first obstacle contact or tracking error above the threshold and
    the result has status "anomaly"; otherwise the path runs to its end and contacts are only counted.
    ``joint_targets`` (N, 6) rad, e.g. a recovery answer's JointTrajectory at its own ``times``: the arm
    is commanded those joints (interpolated) instead of the cell's own IK of ``positions``, which remain
    the tool targets the tracking error is measured against.
    ``yaws`` (N,) rad: the cell's IK also turns the tool to these (pointing down); None leaves its yaw free.
    ``monitor(t)``, called before every control update, returns a reason to stop before touching anything
    (detected_by "precontact") or None.
    """
    times = np.asarray(times, float)
    positions = np.asarray(positions, float)
    steps = int(math.ceil((times[-1] - times[0]) / cell.dt))
    joints = cell.joints()
    rec_t, rec_cmd, rec_act, rec_links, rec_q = [], [], [], [], []
    result = Execution(status="completed")
    for k in range(steps + 1):
        t = times[0] + k * cell.dt
        target = interpolate_path(times, positions, t)
        warning = monitor(t) if monitor is not None and k % CONTROL_EVERY == 0 else None
        if warning is not None:
            cell.hold()
            result.status, result.stop_time, result.stop_position = "anomaly", t, cell.tool_position()
            result.reason, result.detected_by = warning, "precontact"
            rec_t.append(t)
            rec_cmd.append(target)
            rec_act.append(result.stop_position)
            rec_q.append(cell.tool_orientation())
            rec_links.append(cell.link_poses())
            cell.step(int(0.25 / cell.dt))
            break
        if k % CONTROL_EVERY == 0:
            if joint_targets is None:
                yaw = None if yaws is None else float(np.interp(t, times, yaws))
                joints, _ = cell.solve_ik(target, joints, iterations=15, yaw=yaw)
            else:
                joints = interpolate_path(times, joint_targets, t)
            cell.command_joints(joints)
        cell.step()
        actual = cell.tool_position()
        error = float(np.linalg.norm(actual - target))
        result.max_tracking_error = max(result.max_tracking_error, error)
        contacts = cell.obstacle_contacts()
        if contacts:
            result.contact_steps += 1
            if len(result.contacts) < 5:
                what, point = contacts[0]
                result.contacts.append({"time": round(float(t), 4), "what": what, "point": point.round(4).tolist()})
        if k % RECORD_EVERY == 0:
            result.min_clearance = min(result.min_clearance, cell.obstacle_clearance())
        stop = detect and (bool(contacts) or error > tracking_threshold)
        if k % RECORD_EVERY == 0 or k == steps or stop:
            rec_t.append(t)
            rec_cmd.append(target)
            rec_act.append(actual)
            rec_q.append(cell.tool_orientation())
            rec_links.append(cell.link_poses())
        if stop:
            cell.hold()
            result.status = "anomaly"
            result.stop_time = t
            result.stop_position = actual
            result.reason = (
                f"contact of {contacts[0][0]} with the obstacle at {contacts[0][1].round(3).tolist()}"
                if contacts
                else f"tracking error {error * 1000:.0f} mm above {tracking_threshold * 1000:.0f} mm"
            )
            result.detected_by = "contact" if contacts else "tracking"
            cell.step(int(0.25 / cell.dt))  # let the stopped arm settle
            break
    result.times = np.array(rec_t)
    result.commanded = np.array(rec_cmd)
    result.actual = np.array(rec_act)
    result.orientations = continuous(np.array(rec_q))
    result.link_poses = np.array(rec_links)
    result.link_names = cell.link_names
    return result


def in_skill_time(execution: Execution, run_times: np.ndarray, skill_times: np.ndarray) -> Execution:
    """``execution`` (run on the clock ``run_times``) with its times mapped back to ``skill_times``."""
    if np.array_equal(run_times, skill_times):
        return execution
    execution.times = np.interp(execution.times, run_times, skill_times)
    if execution.stop_time is not None:
        execution.stop_time = float(np.interp(execution.stop_time, run_times, skill_times))
    for contact in execution.contacts:
        contact["time"] = round(float(np.interp(contact["time"], run_times, skill_times)), 4)
    return execution
