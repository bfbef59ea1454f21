"""The benchmark commands on data they have not seen, and their JSON shape."""

import json

import numpy as np
import pytest

from robocell.bench.paper import ADDITION_PHASES, ALIGNMENTS, variability_conventions
from robocell.cli import main
from robocell.commands.exits import EXIT_BAD_INPUT
from robocell.lfd.align import align_demos
from robocell.lfd.demos import load_demo_dir
from robocell.lfd.gmm import checked_gmm
from robocell.lfd.metrics import rmse, variability
from robocell.lfd.skill import METHODS, learn_skill, plan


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
            np.column_stack([t, y, np.tile([0.0, 0.0, 0.0, 1.0], (t.size, 1))]),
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
            assert set(task[metric]) == set(METHODS)
            assert all(np.isfinite(v) and v >= 0 for v in task[metric].values())
        conventions = task["variability_conventions"]
        assert conventions["promp_two_sd"] == pytest.approx(2 * task["variability"]["promp"])
        assert conventions["gmr_total"] == pytest.approx(task["variability"]["gmr"])
    assert (tmp_path / "plots" / "wiping.png").stat().st_size > 10_000
    assert "wiping" in capsys.readouterr().out


def test_variability_conventions_of_one_component_agree_in_closed_form():
    # One component: h = 1 everywhere, so sum h^2 C = sum h C = C and the means have no spread: V = sqrt(trace C).
    c = np.array([[0.04, 0.01], [0.01, 0.09]])  # conditional covariance of y given t, m^2
    joint = np.block([[np.array([[2.0]]), np.zeros((1, 2))], [np.zeros((2, 1)), c]])
    gmm = checked_gmm([1.0], [[1.0, 0.2, -0.1]], [joint])
    v = variability_conventions(gmm, np.linspace(0.0, 2.0, 7), promp_variability=0.25)
    expected = np.sqrt(np.trace(c))
    for name in ("gmr_total", "gmr_within", "squared_responsibilities"):
        assert v[name] == pytest.approx(expected, rel=1e-12), name
    assert v["mean_largest_responsibility"] == pytest.approx(1.0)
    assert v["promp_two_sd"] == pytest.approx(0.5)


def test_variability_conventions_order_and_the_mpgpr_prior(tmp_path):
    # Overlapping components: h_k^2 <= h_k and the spread of the means is PSD, so squared <= within <= total;
    # the MP-GPR prior covariance at lag 0 is sum_k h_k^2 C_k, computed here by the planner instead.
    write_task(tmp_path / "task", 4, np.random.default_rng(2))
    demos = load_demo_dir(tmp_path / "task")
    skill, _ = learn_skill(demos, n_components=4, n_points=50, optimise_hyperparameters=False)
    grid = skill.grid()
    v = variability_conventions(skill.prior.gmm, grid, promp_variability=0.0)
    assert v["squared_responsibilities"] <= v["gmr_within"] + 1e-15 <= v["gmr_total"] + 2e-15
    assert v["squared_responsibilities"] < v["gmr_total"]
    assert 0.25 <= v["mean_largest_responsibility"] <= 1.0
    assert v["squared_responsibilities"] == pytest.approx(variability(plan(skill, "mpgpr", grid).covariance), rel=1e-9)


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
    assert set(result["ms_per_via"]) == {"mpgpr", "mpgpr_pc", "mpgpr_refit", "kmp"}
    assert all(v > 0 for v in result["ms_per_via"].values())
    assert result["target"] == {"mpgpr_ms_per_via": 0.1, "met": result["ms_per_via"]["mpgpr"] <= 0.1}
    # Every phase method of an addition was timed, and the phases and the rest add up to the total.
    phases = result["addition_phases_us"]
    assert set(phases) == {"mpgpr", "mpgpr_pc"}
    for name, split in phases.items():
        # The mixture's evidence is timed inside its factor row; MP-GPR has none.
        assert set(split) == {*ADDITION_PHASES, "other", "total"} | ({"evidence"} if name == "mpgpr_pc" else set())
        assert all(split[phase] > 0 for phase in ADDITION_PHASES)
        assert sum(split[phase] for phase in ADDITION_PHASES) + split["other"] == pytest.approx(split["total"])
    assert 0 < phases["mpgpr_pc"]["evidence"] < phases["mpgpr_pc"]["factor_row"]


def test_table1_on_missing_directory_fails_cleanly(tmp_path, capsys):
    assert main(["bench", "table1", "--data", str(tmp_path / "nothing")]) == EXIT_BAD_INPUT
    assert "does not exist" in capsys.readouterr().err


def test_alignment_floors_are_the_least_rmse_on_their_alignment(tmp_path, capsys):
    # The per-point mean minimises eq. 9: any other trajectory on the same aligned demos scores at least the floor.
    rng = np.random.default_rng(4)
    write_task(tmp_path / "data" / "wiping", 4, rng)
    out = tmp_path / "a.json"
    assert main(["bench", "alignment", "--data", str(tmp_path / "data"), "--points", "40", "--json", str(out)]) == 0
    floors = json.loads(out.read_text())["tasks"]["wiping"]["floor"]
    assert set(floors) == set(ALIGNMENTS) and "wiping" in capsys.readouterr().out
    aligned = align_demos(load_demo_dir(tmp_path / "data" / "wiping"), n_points=40, step_pattern="symmetricP2")
    mean = aligned.positions.mean(axis=0)
    assert floors["symmetricP2"] == pytest.approx(rmse(aligned.positions, mean), rel=1e-12)
    for _ in range(20):
        other = mean + 0.01 * rng.standard_normal(mean.shape)
        assert rmse(aligned.positions, other) > floors["symmetricP2"]
    assert all(0 < value < 1 for value in floors.values())
