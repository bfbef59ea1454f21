"""Inverse kinematics along a pose path and its joint trajectory, on a URDF with Pinocchio.

``load_arm`` reads a URDF once (the kinematic tree only, no meshes); ``joint_path`` solves the joint
positions of every pose of a path, each from the previous solution (damped least squares on the tool
frame's pose error, joints clamped to their limits after every step); ``joint_trajectory`` times the
joint path with lfd.timescaling. Pinocchio (``pin`` on PyPI) is in the ``kinematics`` extra.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robocell.lfd.checks import checked_array
from robocell.lfd.errors import InputError, UnreachableError
from robocell.lfd.orientation import checked_quaternions
from robocell.lfd.timescaling import TimedTrajectory, missing_extra, time_scale

#: A pose counts as reached within these: 0.5 mm and 0.1 degree.
POSITION_TOLERANCE_M = 5e-4
ANGLE_TOLERANCE_RAD = np.radians(0.1)
#: The iteration stops this close (m, rad): far tighter than the reach tolerances, so consecutive solutions do
#: not zig-zag within them (a jagged joint path would force the time scaling to crawl).
CONVERGED = 1e-7
#: Damping of the least-squares step (squared, in the units of the weighted error).
DAMPING = 1e-6
#: Newton steps for the first pose (from the seed) and for each following one (warm-started).
FIRST_ITERATIONS = 200
NEXT_ITERATIONS = 50


@dataclass(frozen=True)
class Arm:
    """A serial arm's kinematic model, loaded once.

    Attributes
    ----------
    name : the robot model's name.
    joint_names : (J,) names of the actuated joints, in the order of every joint vector.
    lower, upper : (J,) joint position limits (rad).
    velocity_limits, acceleration_limits : (J,) rad/s and rad/s^2 for time scaling.
    home : (J,) the default first guess of the inverse kinematics.
    """

    name: str
    model: object  # pinocchio.Model
    data: object  # pinocchio.Data (not thread-safe: one Arm per thread)
    tool_frame: int
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity_limits: np.ndarray
    acceleration_limits: np.ndarray
    home: np.ndarray

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)


def _pinocchio():
    try:
        import pinocchio
    except ImportError as exc:
        raise missing_extra("pin (Pinocchio)", exc) from None
    return pinocchio


def load_arm(name: str, urdf: str | Path, tool_frame: str, *, velocity_limits, acceleration_limits, home=None) -> Arm:
    """Read the kinematic tree of ``urdf`` (revolute joints only are kept actuated) for the frame ``tool_frame``."""
    pin = _pinocchio()
    model = pin.buildModelFromUrdf(str(urdf))
    if not model.existFrame(tool_frame):
        raise InputError(f"{urdf} has no frame {tool_frame!r}", field="tool_frame", value=tool_frame)
    names = tuple(model.names[1:])
    n = len(names)
    home = np.zeros(n) if home is None else checked_array("home", home, (n,))
    return Arm(
        name=name,
        model=model,
        data=model.createData(),
        tool_frame=model.getFrameId(tool_frame),
        joint_names=names,
        lower=np.array(model.lowerPositionLimit, dtype=float),
        upper=np.array(model.upperPositionLimit, dtype=float),
        velocity_limits=checked_array("velocity_limits", velocity_limits, (n,)),
        acceleration_limits=checked_array("acceleration_limits", acceleration_limits, (n,)),
        home=np.clip(home, model.lowerPositionLimit, model.upperPositionLimit),
    )


def tool_pose(arm: Arm, joints) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics: the tool frame's position (3,) m and orientation (4,) (x, y, z, w) in the base frame."""
    pin = _pinocchio()
    q = checked_array("joints", joints, (arm.n_joints,))
    pin.framesForwardKinematics(arm.model, arm.data, q)
    placement = arm.data.oMf[arm.tool_frame]
    return np.array(placement.translation), pin.Quaternion(placement.rotation).coeffs().copy()


def _solve(pin, arm: Arm, target_position, target_rotation, q, iterations: int):
    """Damped least squares from ``q`` to the target; returns (q, position error m, angle error rad)."""
    model, data, frame = arm.model, arm.data, arm.tool_frame
    target = None if target_rotation is None else pin.SE3(target_rotation, target_position)
    position_error = angle_error = np.inf
    for _ in range(iterations + 1):
        pin.computeJointJacobians(model, data, q)  # forward kinematics and every joint's Jacobian, once
        pin.updateFramePlacement(model, data, frame)
        current = data.oMf[frame]
        position_error = float(np.linalg.norm(target_position - current.translation))
        if target is None:
            error = target_position - current.translation
            angle_error = 0.0
        else:
            # The pose error in the tool frame: log of current^-1 * target (translation m, rotation rad).
            offset = current.actInv(target)
            error = pin.log6(offset).vector
            angle_error = float(np.linalg.norm(error[3:]))
        if position_error < CONVERGED and angle_error < CONVERGED:
            break
        if target is None:
            jacobian = pin.getFrameJacobian(model, data, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
        else:
            jacobian = pin.Jlog6(offset) @ pin.getFrameJacobian(model, data, frame, pin.ReferenceFrame.LOCAL)
        step = jacobian.T @ np.linalg.solve(jacobian @ jacobian.T + DAMPING * np.eye(jacobian.shape[0]), error)
        q = np.clip(q + step, arm.lower, arm.upper)
    return q, position_error, angle_error


def joint_path(arm: Arm, positions, orientations=None, seed=None) -> np.ndarray:
    """Joint positions (N, J) reaching each pose of a path in the arm's base frame, within the joint limits.

    Parameters
    ----------
    positions : (N, 3) tool positions, m.
    orientations : (N, 4) tool orientations (x, y, z, w), or None to leave the orientation free.
    seed : (J,) joint positions to start from (default ``arm.home``): the first pose is solved from here,
        every other one from the previous solution, so the path stays on one IK branch.

    Raises
    ------
    UnreachableError naming ``path[i]`` and the pose when a pose is not reached within the tolerances.
    """
    pin = _pinocchio()
    positions = checked_array("positions", positions, (None, 3))
    rotations = None
    if orientations is not None:
        quaternions = checked_quaternions("orientations", orientations, n=positions.shape[0])
        rotations = [pin.Quaternion(q[3], q[0], q[1], q[2]).toRotationMatrix() for q in quaternions]
    q = arm.home.copy() if seed is None else np.clip(checked_array("seed", seed, (arm.n_joints,)), arm.lower, arm.upper)
    out = np.empty((positions.shape[0], arm.n_joints))
    for i, position in enumerate(positions):
        rotation = None if rotations is None else rotations[i]
        iterations = FIRST_ITERATIONS if i == 0 else NEXT_ITERATIONS
        if i >= 2:  # start from the previous solution moved on by the last step: one or two iterations suffice
            q = np.clip(2.0 * out[i - 1] - out[i - 2], arm.lower, arm.upper)
        q, position_error, angle_error = _solve(pin, arm, position, rotation, q, iterations)
        if position_error >= POSITION_TOLERANCE_M or angle_error >= ANGLE_TOLERANCE_RAD:
            pose = position.tolist() + ([] if orientations is None else quaternions[i].tolist())
            raise UnreachableError(
                f"{arm.name} cannot reach pose {i} of the path (position {np.round(position, 4).tolist()} m in "
                f"its base frame): {1e3 * position_error:.1f} mm and {np.degrees(angle_error):.2f} deg away within "
                "the joint limits",
                field=f"path[{i}]",
                value=pose,
            )
        out[i] = q
    return out


def joint_trajectory(arm: Arm, positions, orientations=None, seed=None) -> TimedTrajectory:
    """:func:`joint_path` timed by lfd.timescaling.time_scale within the arm's velocity and acceleration limits."""
    return time_scale(joint_path(arm, positions, orientations, seed), arm.velocity_limits, arm.acceleration_limits)
