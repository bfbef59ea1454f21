"""`robocell bench pose`: its figures against hand-computed ones, and its JSON shape, on generated demos."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from robocell.bench.pose import orientation_rmse, via_poses_of
from robocell.cli import main
from robocell.lfd.skill import METHODS


def write_pose_task(folder, n_demos=3, n=60):
    folder.mkdir(parents=True)
    for m in range(n_demos):
        t = np.linspace(0.0, 2.0 + 0.2 * m, n)
        s = t / t[-1]
        xyz = np.column_stack([0.3 * s, 0.05 * m * np.sin(np.pi * s), 0.1 + 0.02 * s])
        turn = np.array([0.2 - 0.08 * m, 0.1 * (m % 2), 0.6 + 0.1 * m])
        q = Rotation.from_rotvec(np.column_stack([np.sin(np.pi * s), s, s]) * turn).as_quat()
        rows = np.column_stack([t, xyz, q])
        lines = ["t,x,y,z,qx,qy,qz,qw", *(",".join(map(repr, row.tolist())) for row in rows)]
        (folder / f"d{m:02d}.csv").write_text("\n".join(lines) + "\n")


def test_orientation_rmse_is_the_root_mean_squared_geodesic_angle():
    planned = Rotation.from_rotvec(np.zeros((4, 3))).as_quat()
    demos = np.stack(
        [Rotation.from_rotvec([[0.1, 0, 0]] * 4).as_quat(), Rotation.from_rotvec([[0, 0, 0.3]] * 4).as_quat()]
    )
    assert orientation_rmse(demos, planned) == pytest.approx(np.sqrt((0.1**2 + 0.3**2) / 2))
    times = np.linspace(0, 1, 101)
    t, y, q = via_poses_of(times, np.column_stack([times]), np.tile([0, 0, 0, 1.0], (101, 1)))
    assert t.tolist() == [0.25, 0.5, 0.75] and y[:, 0].tolist() == t.tolist() and q.shape == (3, 4)


def test_bench_pose_writes_every_figure_per_task_and_method(tmp_path, capsys):
    write_pose_task(tmp_path / "data" / "turn")
    out = tmp_path / "pose.json"
    assert main(["bench", "pose", "--data", str(tmp_path / "data"), "--points", "30", "--json", str(out)]) == 0
    assert "via miss deg" in capsys.readouterr().out
    figures = json.loads(out.read_text())
    task = figures["tasks"]["turn"]
    assert task["M"] == 3
    for key in ("orientation_rmse_rad", "via_orientation_miss_deg", "position_rmse", "orientation_rmse_rad_3via"):
        assert set(task[key]) == set(METHODS)
    # Via-poses at 1e-6 rad^2 are passed by the conditioning methods; GMR ignores them.
    assert max(task["via_orientation_miss_deg"][m] for m in ("mpgpr", "kmp")) < 0.5
    assert task["via_orientation_miss_deg"]["gmr"] > 1.0
    assert task["orientation_rmse_rad_3via"]["mpgpr"] < task["orientation_rmse_rad"]["mpgpr"]
    assert set(figures["timing"]["pose_ms"]) == set(METHODS)
    assert figures["joint_timing"]["trajectory_ms"] > 0
