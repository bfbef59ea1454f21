"""The benchmark commands on data they have not seen, and their JSON shape."""

import json

import numpy as np

from robocell.cli import main


def write_task(folder, n_demos, rng, d=3):
    folder.mkdir(parents=True)
    for m in range(n_demos):
        duration = rng.uniform(3, 6)
        t = np.sort(np.concatenate([[0.0], rng.uniform(0, duration, 300)]))
        phase = t / t[-1]
        y = np.column_stack([np.sin(np.pi * phase), phase**2, 0.3 * np.cos(2 * phase)])[:, :d]
        y = y + 0.02 * m + 0.005 * rng.standard_normal(y.shape)
        header = "t," + ",".join("xyz"[:d]) + ",qx,qy,qz,qw"
        np.savetxt(
            folder / f"p07_d{m + 1:02d}.csv",
            np.column_stack([t, y, np.zeros((t.size, 4))]),
            delimiter=",",
            header=header,
            comments="",
        )


def test_table1_runs_on_another_data_set(tmp_path, capsys):
    rng = np.random.default_rng(0)
    write_task(tmp_path / "data" / "wiping", 7, rng)
    write_task(tmp_path / "data" / "stacking", 2, rng)
    out = tmp_path / "t1.json"
    assert (
        main(
            [
                "bench",
                "table1",
                "--data",
                str(tmp_path / "data"),
                "--json",
                str(out),
                "--plots",
                str(tmp_path / "plots"),
            ]
        )
        == 0
    )
    result = json.loads(out.read_text())
    assert set(result["tasks"]) == {"wiping", "stacking"}
    assert result["tasks"]["wiping"]["M"] == 5 and result["tasks"]["stacking"]["M"] == 2
    for task in result["tasks"].values():
        for metric in ("rmse", "variability"):
            assert set(task[metric]) == {"mpgpr", "promp", "kmp", "gmr"}
            assert all(np.isfinite(v) and v >= 0 for v in task[metric].values())
    assert (tmp_path / "plots" / "wiping.png").stat().st_size > 10_000
    assert "wiping" in capsys.readouterr().out


def test_viapoints_benchmark_json_shape(tmp_path):
    rng = np.random.default_rng(1)
    write_task(tmp_path / "task", 5, rng)
    out = tmp_path / "v.json"
    assert (
        main(
            ["bench", "viapoints", "--data", str(tmp_path / "task"), "--via", "6", "--repeats", "1", "--json", str(out)]
        )
        == 0
    )
    result = json.loads(out.read_text())
    assert result["n_points"] == 100 and result["n_via"] == 6
    assert set(result["ms_per_via"]) == {"mpgpr", "mpgpr_refit", "kmp"}
    assert all(v > 0 for v in result["ms_per_via"].values())


def test_table1_on_missing_directory_fails_cleanly(tmp_path, capsys):
    assert main(["bench", "table1", "--data", str(tmp_path / "nothing")]) == 2
    assert "does not exist" in capsys.readouterr().err
