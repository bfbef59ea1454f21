"""`robocell bench adapt`: the leave-one-out protocol and its JSON shape, on data the code has not seen."""

import json

import numpy as np
import pytest

from robocell.bench.adapt import leave_one_out, via_fractions, via_points_from
from robocell.cli import main
from robocell.lfd.align import align_demos
from robocell.lfd.demos import demos_from_arrays
from robocell.lfd.skill import METHODS
from tests.bench.test_paper import write_task


def test_via_points_at_evenly_spaced_fractions():
    assert np.allclose(via_fractions(3), [0.25, 0.5, 0.75])
    times = np.linspace(0.0, 2.0, 21)
    demo = np.column_stack([times, times**2])
    t, y = via_points_from(times, demo, 3)
    assert np.allclose(t, [0.5, 1.0, 1.5]) and np.allclose(y[:, 0], t)


def test_left_out_demo_does_not_change_the_training_alignment():
    rng = np.random.default_rng(3)
    durations = [3.0, 4.0, 5.0, 6.0]
    times = [np.linspace(0, d, 80) for d in durations]
    positions = [
        np.column_stack([np.sin(t / t[-1] * np.pi), (t / t[-1]) ** 2]) + 0.01 * rng.standard_normal((80, 2))
        for t in times
    ]
    demos = demos_from_arrays(times, positions)
    fold = leave_one_out(demos, 1, n_points=30)
    alone = align_demos([demos[0], demos[2], demos[3]], n_points=30)
    assert np.allclose(fold.training.times, alone.times)
    assert np.allclose(fold.training.positions, alone.positions)
    assert fold.left_out.shape == (30, 2)
    # Joint alignment (kept for comparison) lets the left-out demo choose the grid: here it is the reference.
    joint = leave_one_out(demos, 1, n_points=30, joint=True)
    assert joint.training.times[-1] == pytest.approx(4.0)


def test_adapt_benchmark_json_shape(tmp_path, capsys):
    rng = np.random.default_rng(0)
    write_task(tmp_path / "data" / "wiping", 4, rng)
    out = tmp_path / "a.json"
    args = ["bench", "adapt", "--data", str(tmp_path / "data"), "--via", "1,3", "--points", "40", "--json", str(out)]
    assert main([*args, "--plots", str(tmp_path / "plots")]) == 0
    task = json.loads(out.read_text())["tasks"]["wiping"]
    assert task["M"] == 4 and set(task["n_via"]) == {"1", "3"}
    for row in task["n_via"].values():
        for metric in ("rmse_cm", "coverage_2sd", "via_miss_mm"):
            assert set(row[metric]) == set(METHODS)
            assert all(np.isfinite(v) and v >= 0 for v in row[metric].values())
        assert all(0 <= v <= 1 for v in row["coverage_2sd"].values())
        # Every method but GMR passes its via-points (1 mm via-point standard deviation).
        assert all(v < 5 for m, v in row["via_miss_mm"].items() if m != "gmr")
    assert set(task["band_width_cm"]) == set(METHODS)
    # Per fold: the fold RMSEs average to the reported figure; mpgpr_pc's shape and chosen scale per fold.
    for n, row in task["folds"]["rmse_cm"].items():
        assert all(np.mean(row[m]) == pytest.approx(task["n_via"][n]["rmse_cm"][m]) for m in METHODS)
        assert all(len(v) == 4 for v in row.values())
        spread = {m: np.std(row[m], ddof=1) / 2.0 for m in METHODS}  # sd / sqrt(4 folds)
        assert task["n_via"][n]["rmse_se_cm"] == pytest.approx(spread)
    assert len(task["folds"]["pc"]) == 4
    assert all(pc["ratio"] > 0 and set(pc["local_scale"]) == {"1", "3"} for pc in task["folds"]["pc"])
    assert (tmp_path / "plots" / "adapt_wiping.png").stat().st_size > 10_000
    assert (tmp_path / "plots" / "adapt_folds.png").stat().st_size > 5_000
    assert "wiping" in capsys.readouterr().out


def test_adapt_rejects_bad_via_counts(tmp_path, capsys):
    assert main(["bench", "adapt", "--data", str(tmp_path), "--via", "0,x"]) == 2
    assert "--via" in capsys.readouterr().err
    assert main(["bench", "adapt", "--data", str(tmp_path), "--pc-reach", "0"]) == 2
    assert "--pc-reach" in capsys.readouterr().err


def test_adapt_with_the_likelihood_fit_and_another_reach(tmp_path):
    write_task(tmp_path / "data" / "wiping", 3, np.random.default_rng(1))
    out = tmp_path / "a.json"
    args = ["bench", "adapt", "--data", str(tmp_path / "data"), "--via", "1", "--points", "30", "--json", str(out)]
    assert main([*args, "--pc-criterion", "likelihood", "--pc-reach", "inf"]) == 0
    row = json.loads(out.read_text())["tasks"]["wiping"]["n_via"]["1"]
    assert np.isfinite(row["rmse_cm"]["mpgpr_pc"]) and row["via_miss_mm"]["mpgpr_pc"] < 5


def test_reach_sweep_json_shape_without_the_cell(tmp_path, capsys):
    write_task(tmp_path / "data" / "wiping", 3, np.random.default_rng(4))
    out = tmp_path / "r.json"
    args = ["bench", "reach", "--data", str(tmp_path / "data"), "--fractions", "0.2,inf", "--seeds", "0"]
    assert main([*args, "--json", str(out), "--plot", str(tmp_path / "reach.png")]) == 0
    result = json.loads(out.read_text())
    assert result["fractions"] == [0.2, None] and result["cell"] is None
    wiping = result["adapt"]["default"]["wiping"]
    assert wiping["M"] == 3 and len(wiping["mpgpr_pc"]) == 2 == len(wiping["coverage_2sd"])
    assert all(0 <= v <= 1 for v in wiping["coverage_2sd"])
    assert all(np.isfinite(v) and v >= 0 for v in [*wiping["mpgpr_pc"], wiping["mpgpr"]])
    assert (tmp_path / "reach.png").stat().st_size > 5_000
    assert main([*args[:-4], "--fractions", "0,-1"]) == 2
    assert "--fractions" in capsys.readouterr().err
