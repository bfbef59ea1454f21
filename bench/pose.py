"""Full poses: position and orientation errors of every method with 0 and 3 via-poses, and the planning time.

For every task folder (first ``max_demos`` demos, as Table 1) one skill is learned from the demos with their
orientations, aligned on a ``n_points`` grid. Figures per method:

- ``position_rmse`` (0 via-poses): paper eq. 9 against the aligned demos, as Table 1 (lfd.metrics.rmse).
- ``orientation_rmse_rad`` (0 via-poses): sqrt of the mean over demos and grid times of the squared geodesic
  angle between the demo's orientation and the plan's.
- With 3 via-poses: for every demo m, via-poses (position and orientation, covariances 1e-6 m^2 and 1e-6
  rad^2) read off demo m at 25, 50 and 75 % of the aligned time; the plan's distance to demo m, averaged
  over m (``position_rmse_3via``: eq. 9 with M = 1, ``orientation_rmse_rad_3via``), and the largest miss
  at the via times (``via_position_miss_mm``, ``via_orientation_miss_deg``). The via-poses come from
  training demos: this measures how well a method follows a demonstrated variation, not generalisation
  (``robocell bench adapt`` leaves demos out, for positions).

Timing (:func:`pose_timing`): one plan of a 6-D path (3-D position, orientation) through 3 via-poses at
``n_points`` times, per method, next to the same plan with positions only, interleaved, best of repeats.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from robocell.lfd.align import align_demos
from robocell.lfd.demos import load_demo_dir, task_dirs
from robocell.lfd.metrics import rmse
from robocell.lfd.orientation import geodesic_distance
from robocell.lfd.skill import METHODS, Skill, learn_skill, plan

VIA_FRACTIONS = (0.25, 0.5, 0.75)
VIA_VARIANCE = 1e-6


def orientation_rmse(demos: np.ndarray, planned: np.ndarray) -> float:
    """sqrt(mean of squared geodesic angles) (rad) between demo orientations (M, N, 4) and a plan's (N, 4)."""
    return float(np.sqrt(np.mean(geodesic_distance(demos, planned[None]) ** 2)))


def via_poses_of(times: np.ndarray, positions: np.ndarray, orientations: np.ndarray):
    """Via-poses read off one aligned demo at VIA_FRACTIONS of the time: times (3,), positions (3, D),
    orientations (3, 4) (the grid sample nearest each time)."""
    index = np.rint(np.asarray(VIA_FRACTIONS) * (times.size - 1)).astype(int)
    return times[index], positions[index], orientations[index]


def plan_through(skill: Skill, method: str, query, via_t, via_y, via_q):
    """The method's plan at ``query`` through via-poses with the bench's covariances."""
    n, d = via_y.shape
    return plan(
        skill,
        method,
        query,
        via_t,
        via_y,
        np.broadcast_to(VIA_VARIANCE * np.eye(d), (n, d, d)),
        orientation_times=via_t,
        via_orientations=via_q,
        orientation_covariances=np.broadcast_to(VIA_VARIANCE * np.eye(3), (n, 3, 3)),
    )


def evaluate_pose_task(demos, n_points: int = 100, n_components: int = 4) -> dict:
    """Learn one skill with orientations and score every method with 0 and 3 via-poses (see the module doc)."""
    started = time.perf_counter()
    aligned = align_demos(demos, n_points=n_points)
    if aligned.orientations is None:
        raise ValueError("bench pose needs demonstrations with orientations (CSV columns qx, qy, qz, qw)")
    skill, _ = learn_skill(demos, aligned=aligned, n_components=n_components)
    fit_s = time.perf_counter() - started
    grid, positions, orientations = aligned.times, aligned.positions, aligned.orientations
    out = {"M": int(positions.shape[0]), "fit_s": fit_s, "skill": skill, "aligned": aligned}
    for key in ("position_rmse", "orientation_rmse_rad", "position_rmse_3via", "orientation_rmse_rad_3via"):
        out[key] = {}
    out["via_position_miss_mm"], out["via_orientation_miss_deg"] = {}, {}
    for method in METHODS:
        prior = plan(skill, method, grid)
        out["position_rmse"][method] = rmse(positions, prior.mean)
        out["orientation_rmse_rad"][method] = orientation_rmse(orientations, prior.orientations)
        position_errors, orientation_errors, position_misses, orientation_misses = [], [], [], []
        for m in range(positions.shape[0]):
            via_t, via_y, via_q = via_poses_of(grid, positions[m], orientations[m])
            through = plan_through(skill, method, grid, via_t, via_y, via_q)
            position_errors.append(rmse(positions[m : m + 1], through.mean))
            orientation_errors.append(orientation_rmse(orientations[m : m + 1], through.orientations))
            at = plan_through(skill, method, via_t, via_t, via_y, via_q)
            position_misses.append(1e3 * np.linalg.norm(at.mean - via_y, axis=1).max())
            orientation_misses.append(np.degrees(geodesic_distance(at.orientations, via_q)).max())
        out["position_rmse_3via"][method] = float(np.mean(position_errors))
        out["orientation_rmse_rad_3via"][method] = float(np.mean(orientation_errors))
        out["via_position_miss_mm"][method] = float(np.max(position_misses))
        out["via_orientation_miss_deg"][method] = float(np.max(orientation_misses))
    return out


def pose_timing(skill: Skill, demo_positions, demo_orientations, n_points: int = 100, repeats: int = 30) -> dict:
    """Milliseconds per plan through 3 via-poses at ``n_points`` times, with orientation ("pose_ms") and
    positions only ("position_ms"), per method, interleaved, best of ``repeats``."""
    query = np.linspace(0.0, skill.duration, n_points)
    grid = np.linspace(0.0, skill.duration, demo_positions.shape[0])
    via_t, via_y, via_q = via_poses_of(grid, demo_positions, demo_orientations)
    cov = np.broadcast_to(VIA_VARIANCE * np.eye(via_y.shape[1]), (3, via_y.shape[1], via_y.shape[1]))
    out = {"n_points": n_points, "pose_ms": {}, "position_ms": {}}
    for method in METHODS:
        plan_through(skill, method, query, via_t, via_y, via_q)  # builds cached parts (KMP database)
        best_pose = best_position = np.inf
        for _ in range(repeats):
            started = time.perf_counter()
            plan_through(skill, method, query, via_t, via_y, via_q)
            middle = time.perf_counter()
            plan(skill, method, query, via_t, via_y, cov)
            best_pose = min(best_pose, middle - started)
            best_position = min(best_position, time.perf_counter() - middle)
        out["pose_ms"][method] = 1e3 * best_pose
        out["position_ms"][method] = 1e3 * best_position
    return out


def joint_timing(robot: str = "kinova_gen3_lite", n_points: int = 100, repeats: int = 10) -> dict:
    """Milliseconds for the joint trajectory of a ``n_points``-pose path (tool poses of a joint-space curve from
    the robot's home, so every pose is reachable): inverse kinematics alone and with time scaling, best of
    ``repeats``."""
    from robocell.lfd.kinematics import joint_path, joint_trajectory, tool_pose
    from robocell.services.robots import robot_arm

    arm = robot_arm(robot)[0]
    s = np.linspace(0.0, 1.0, n_points)[:, None]
    poses = [tool_pose(arm, q) for q in arm.home + s * np.array([0.3, -0.2, 0.25, 0.2, -0.3, 0.4])]
    positions, orientations = np.array([p for p, _ in poses]), np.array([q for _, q in poses])
    best_ik = best_total = np.inf
    for _ in range(repeats):
        started = time.perf_counter()
        joint_path(arm, positions, orientations)
        middle = time.perf_counter()
        trajectory = joint_trajectory(arm, positions, orientations)
        best_ik = min(best_ik, middle - started)
        best_total = min(best_total, time.perf_counter() - middle)
    return {"robot": robot, "n_points": n_points, "ik_ms": 1e3 * best_ik, "trajectory_ms": 1e3 * best_total,
            "duration_s": trajectory.duration}  # fmt: skip


def pose_benchmark(data_dir: str | Path, max_demos: int = 5, n_points: int = 100, progress=None) -> dict:
    """:func:`evaluate_pose_task` on every task folder, then :func:`pose_timing` on the first task's skill."""
    tasks = task_dirs(data_dir)
    results = {}
    for i, folder in enumerate(tasks):
        if progress:
            progress(f"[{i + 1}/{len(tasks)}] {folder.name}: learning positions and orientations")
        results[folder.name] = evaluate_pose_task(load_demo_dir(folder, limit=max_demos), n_points=n_points)
    first = next(iter(results.values()))
    aligned = first["aligned"]
    timing = pose_timing(first["skill"], aligned.positions[0], aligned.orientations[0], n_points=n_points)
    return {"tasks": results, "timing": timing, "joint_timing": joint_timing(n_points=n_points)}
