"""The cell follows a joint trajectory made by lfd.kinematics (Pinocchio) and lfd.timescaling (toppra): the two
libraries' forward kinematics of the Gen3 lite agree, and PyBullet's tool tracks the path."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("pybullet")
pytest.importorskip("pinocchio")
pytest.importorskip("toppra")

from robocell.cell_sim.cell import HOME_JOINTS, PEDESTAL_HEIGHT, Cell
from robocell.cell_sim.executor import track_path
from robocell.cell_sim.scenario import Scenario
from robocell.lfd.kinematics import joint_trajectory, tool_pose
from robocell.services.robots import ROBOT_MODELS, robot_arm

BASE = np.array([0.0, 0.0, PEDESTAL_HEIGHT])  # the cell's robot base in world coordinates


def test_pinocchio_and_pybullet_agree_on_the_tool_pose_and_the_cell_follows_a_joint_trajectory():
    arm = robot_arm("kinova_gen3_lite")[0]
    assert ROBOT_MODELS["kinova_gen3_lite"].home == HOME_JOINTS
    rng = np.random.default_rng(0)
    with Cell(Scenario().without_obstacle()) as cell:
        for q in [np.array(HOME_JOINTS), *rng.uniform(arm.lower, arm.upper, (5, 6)) * 0.8]:
            position, quaternion = tool_pose(arm, q)
            bullet_position, bullet_rotation = cell.tool_pose_at(q)
            np.testing.assert_allclose(position + BASE, bullet_position, atol=1e-6)
            np.testing.assert_allclose(Rotation.from_quat(quaternion).as_matrix(), bullet_rotation, atol=1e-6)
        # A path of tool poses in the world (a sideways and downward move, turning the tool by 0.4 rad).
        cell.set_joints(HOME_JOINTS)
        start, start_q = tool_pose(arm, np.array(HOME_JOINTS))
        s = np.linspace(0.0, 1.0, 60)[:, None]
        world = start + BASE + s * np.array([0.05, 0.1, -0.05])
        turn = Rotation.from_quat(start_q) * Rotation.from_rotvec(s * np.array([0.0, 0.0, 0.4]))
        trajectory = joint_trajectory(arm, world - BASE, turn.as_quat(), seed=HOME_JOINTS)
        cell.command_joints(HOME_JOINTS)
        execution = track_path(cell, trajectory.times, world, joint_targets=trajectory.positions)
        assert execution.status == "completed"
        assert execution.max_tracking_error < 0.01  # the joint servo lags a little behind the timed targets
        np.testing.assert_allclose(cell.tool_position(), world[-1], atol=5e-3)


def test_a_received_joint_trajectory_is_checked_on_the_cells_own_arm():
    from robocell.cell_sim.executor import fit_joint_trajectory

    arm = robot_arm("kinova_gen3_lite")[0]
    start, start_q = tool_pose(arm, np.array(HOME_JOINTS))
    s = np.linspace(0.0, 1.0, 30)[:, None]
    world = start + BASE + s * np.array([0.0, 0.15, 0.05])
    times = np.linspace(0.0, 3.0, 30)
    trajectory = joint_trajectory(arm, world - BASE, np.repeat(start_q[None], 30, axis=0), seed=HOME_JOINTS)
    with Cell(Scenario().without_obstacle()) as cell:
        run_times, fault = fit_joint_trajectory(cell, times, world, trajectory.times, trajectory.positions)
        assert fault is None
        # Each segment keeps the longer of its planned and its time-scaled duration.
        assert np.all(np.diff(run_times) >= np.maximum(np.diff(times), np.diff(trajectory.times)) - 1e-12)
        # Solved for a base 5 cm off the cell's: the cell's forward kinematics misses the path.
        elsewhere = joint_trajectory(arm, world - BASE - (0.05, 0.0, 0.0), None, seed=HOME_JOINTS)
        _, fault = fit_joint_trajectory(cell, times, world, elsewhere.times, elsewhere.positions)
        assert fault.code == "unreachable" and "mm from the path point" in fault.message
        beyond = trajectory.positions.copy()
        beyond[10, 0] = cell.upper[0] + 0.1
        _, fault = fit_joint_trajectory(cell, times, world, trajectory.times, beyond)
        assert fault.code == "unreachable" and "joint limits" in fault.message and fault.time == times[10]
        _, fault = fit_joint_trajectory(cell, times, world, trajectory.times[:-1], trajectory.positions[:-1])
        assert fault.code == "unreachable"
