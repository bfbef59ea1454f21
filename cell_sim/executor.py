"""Following a time-parameterised tool path in the cell, watching for anomalies, refusing unsafe paths.

The executor turns a Cartesian path (skill time, positions) into joint targets by IK at the control rate
and stops the arm (holds the measured joints) the moment the arm or its load touches the obstacle or the
tool lags its target by more than the tracking threshold. Before moving it checks the whole path: inside
the workspace, reachable by IK within the joint limits, and within the joint velocity limits; a path that
fails stays unexecuted and the result says why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from robocell.cell_sim.cell import ARM_VELOCITY, IK_POSITION_TOL, PEDESTAL_HEIGHT, Cell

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
    unreachable_via_point | recovery_timeout | recovery_error."""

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

    @property
    def collided(self) -> bool:
        return self.contact_steps > 0


def interpolate_path(times: np.ndarray, positions: np.ndarray, query: float) -> np.ndarray:
    """Linear interpolation of a path (N,), (N, C) (positions or joints) at one time; clamps outside the range."""
    return np.array([np.interp(query, times, positions[:, d]) for d in range(positions.shape[1])])


def path_fault(cell: Cell, times: np.ndarray, positions: np.ndarray) -> Fault | None:
    """Refuse a path that leaves the workspace, that IK cannot reach within the joint limits, or that
    needs faster joints than the arm has. Returns None when the path is fine."""
    times = np.asarray(times, float)
    positions = np.asarray(positions, float)
    if positions.ndim != 2 or positions.shape[1] != 3 or len(times) != len(positions) or len(times) < 2:
        return Fault(
            "unreachable",
            f"a path needs (N,) times and (N, 3) positions with N >= 2, got {times.shape} and {positions.shape}",
        )
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(positions))):
        return Fault("outside_workspace", "the path holds NaN or infinite values")
    radius = np.hypot(positions[:, 0], positions[:, 1])
    outside = (
        (radius < WORKSPACE_RADIUS[0])
        | (radius > WORKSPACE_RADIUS[1])
        | (positions[:, 2] < WORKSPACE_Z[0])
        | (positions[:, 2] > WORKSPACE_Z[1])
    )
    if np.any(outside):
        i = int(np.argmax(outside))
        return Fault(
            "outside_workspace",
            f"path point at t={times[i]:.2f} s, {np.round(positions[i], 3).tolist()} m, leaves the "
            f"workspace (radius {WORKSPACE_RADIUS[0]}..{WORKSPACE_RADIUS[1]} m, z {WORKSPACE_Z[0]}.."
            f"{WORKSPACE_Z[1]} m)",
            float(times[i]),
            positions[i].tolist(),
        )
    indices = np.unique(np.linspace(0, len(times) - 1, min(CHECK_SAMPLES, len(times))).round().astype(int))
    joints = cell.joints()
    previous = None
    for i in indices:
        joints, residual = cell.solve_ik(positions[i], joints)
        if residual > IK_POSITION_TOL:
            return Fault(
                "unreachable",
                f"path point at t={times[i]:.2f} s, {np.round(positions[i], 3).tolist()} m, is out of "
                f"the arm's reach within its joint limits (IK residual {residual * 1000:.1f} mm)",
                float(times[i]),
                positions[i].tolist(),
            )
        if previous is not None:
            t_prev, q_prev = previous
            speed = np.abs(joints - q_prev) / max(times[i] - t_prev, 1e-9)
            too_fast = speed > np.asarray(ARM_VELOCITY)
            if np.any(too_fast):
                j = int(np.argmax(too_fast))
                return Fault(
                    "joint_velocity_limit",
                    f"joint_{j + 1} would need {speed[j]:.2f} rad/s near t={times[i]:.2f} s, above "
                    f"its limit {ARM_VELOCITY[j]} rad/s",
                    float(times[i]),
                    positions[i].tolist(),
                )
        previous = (times[i], joints)
    return None


def track_path(
    cell: Cell,
    times: np.ndarray,
    positions: np.ndarray,
    *,
    detect: bool = True,
    tracking_threshold: float = TRACKING_THRESHOLD,
    joint_targets: np.ndarray | None = None,
) -> Execution:
    """Follow ``positions`` (N, 3) at ``times`` (N,) (skill time, s) with the tool; see module doc.

    With ``detect`` the arm stops at the first obstacle contact or tracking error above the threshold and
    the result has status "anomaly"; otherwise the path runs to its end and contacts are only counted.
    ``joint_targets`` (N, 6) rad, e.g. a recovery answer's JointTrajectory at its own ``times``: the arm
    is commanded those joints (interpolated) instead of the cell's own IK of ``positions``, which remain
    the tool targets the tracking error is measured against.
    """
    times = np.asarray(times, float)
    positions = np.asarray(positions, float)
    steps = int(math.ceil((times[-1] - times[0]) / cell.dt))
    joints = cell.joints()
    rec_t, rec_cmd, rec_act, rec_links = [], [], [], []
    result = Execution(status="completed")
    for k in range(steps + 1):
        t = times[0] + k * cell.dt
        target = interpolate_path(times, positions, t)
        if k % CONTROL_EVERY == 0:
            if joint_targets is None:
                joints, _ = cell.solve_ik(target, joints, iterations=15)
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
            cell.step(int(0.25 / cell.dt))  # let the stopped arm settle
            break
    result.times = np.array(rec_t)
    result.commanded = np.array(rec_cmd)
    result.actual = np.array(rec_act)
    result.link_poses = np.array(rec_links)
    result.link_names = cell.link_names
    return result
