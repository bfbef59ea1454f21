"""Inverse kinematics along pose paths on the Kinova Gen3 lite URDF (Pinocchio), and their joint trajectories."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("pinocchio")
pytest.importorskip("toppra")

from robocell.lfd.errors import UnreachableError
from robocell.lfd.kinematics import joint_path, joint_trajectory, tool_pose
from robocell.lfd.orientation import geodesic_distance
from robocell.services.robots import robot_arm


@pytest.fixture(scope="module")
def arm():
    return robot_arm("kinova_gen3_lite")[0]


def reachable_path(arm, n=60):
    """Tool poses of a smooth joint-space curve from home: reachable by construction."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    joints = arm.home + s * np.array([0.3, -0.2, 0.25, 0.2, -0.3, 0.4])
    poses = [tool_pose(arm, q) for q in joints]
    return np.array([p for p, _ in poses]), np.array([q for _, q in poses]), joints


def test_inverse_kinematics_reaches_every_pose_within_the_joint_limits(arm):
    positions, orientations, _ = reachable_path(arm)
    joints = joint_path(arm, positions, orientations)
    assert np.all(joints >= arm.lower) and np.all(joints <= arm.upper)
    reached = [tool_pose(arm, q) for q in joints]
    assert max(np.linalg.norm(p - t) for (p, _), t in zip(reached, positions)) < 1e-5
    assert max(float(geodesic_distance(q, t)) for (_, q), t in zip(reached, orientations)) < 1e-5
    # Each solution continues the previous one: no branch jumps along the path.
    assert np.abs(np.diff(joints, axis=0)).max() < 0.1


def test_a_position_only_path_leaves_the_orientation_free(arm):
    positions, _, _ = reachable_path(arm, n=20)
    joints = joint_path(arm, positions)
    assert max(np.linalg.norm(tool_pose(arm, q)[0] - t) for q, t in zip(joints, positions)) < 1e-5


def test_joint_trajectory_respects_the_velocity_limits(arm):
    positions, orientations, _ = reachable_path(arm)
    trajectory = joint_trajectory(arm, positions, orientations)
    assert trajectory.positions.shape == (60, arm.n_joints) and trajectory.duration > 0
    assert np.all(np.abs(trajectory.velocities) <= arm.velocity_limits * (1 + 1e-6))


def test_an_unreachable_pose_names_its_index(arm):
    positions, orientations, _ = reachable_path(arm, n=10)
    positions[6] = [1.5, 0.0, 0.3]  # beyond the arm's reach
    with pytest.raises(UnreachableError) as caught:
        joint_path(arm, positions, orientations)
    assert caught.value.field == "path[6]" and caught.value.value[:3] == [1.5, 0.0, 0.3]
    # An orientation the wrist cannot take at that position within the joint limits is unreachable too.
    flipped = (Rotation.from_quat(orientations[:1]) * Rotation.from_rotvec([[np.pi, 0, 0]])).as_quat()
    with pytest.raises(UnreachableError):
        joint_path(arm, positions[:1] + [0.0, 0.0, -0.3], flipped)


def test_an_unknown_robot_model_is_refused_by_name():
    with pytest.raises(ValueError) as caught:
        robot_arm("ur5")
    assert caught.value.field == "robot" and caught.value.value == "ur5"
