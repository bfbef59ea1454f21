"""`robocell bench scaling` on small sizes: its JSON shape, its table and figure, and the exponent fit."""

import json

import numpy as np
import pytest

from robocell.bench.scaling import fitted_exponents, synthetic_demos, targets_met
from robocell.cli import main


def test_scaling_writes_the_issue_json_shape_and_a_plot(tmp_path, capsys):
    out, plot = tmp_path / "scaling.json", tmp_path / "scaling.png"
    argv = ["bench", "scaling", "--json", str(out), "--plot", str(plot), "--demos", "2", "3", "--points", "20", "30"]
    assert main([*argv, "--dims", "2", "--via", "1", "3", "--repeats", "2"]) == 0
    figures = json.loads(out.read_text())
    assert set(figures) == {"fit", "plan", "exponents", "targets"}
    assert figures["targets"] == []  # neither target's size was run
    assert {(r["M"], r["N"], r["D"]) for r in figures["fit"]} == {(2, 20, 2), (2, 30, 2), (3, 20, 2), (3, 30, 2)}
    for row in figures["fit"]:
        assert set(row) == {"M", "N", "D", "fit_s", "hyperparameters_s"}
        assert all(isinstance(row[k], int) for k in "MND")
        assert 0 < row["hyperparameters_s"] < row["fit_s"]
    assert {(r["N"], r["n_via"]) for r in figures["plan"]} == {(20, 10), (30, 10), (100, 10), (100, 1), (100, 3)}
    assert all(set(r) == {"N", "n_via", "plan_ms"} and r["plan_ms"] > 0 for r in figures["plan"])
    assert set(figures["exponents"]) == {"N", "M", "D"} and figures["exponents"]["D"] == 0.0
    assert plot.stat().st_size > 0
    printed = capsys.readouterr().out
    assert "fitted exponents" in printed and "targets: not checked" in printed


def test_targets_are_judged_on_the_rows_of_their_sizes():
    figures = {
        "fit": [{"M": 50, "N": 1000, "D": 6, "fit_s": 31.0}, {"M": 5, "N": 1000, "D": 6, "fit_s": 1.0}],
        "plan": [{"N": 1000, "n_via": 10, "plan_ms": 2.5}, {"N": 1000, "n_via": 100, "plan_ms": 99.0}],
    }
    fit, plan = targets_met(figures)
    assert (fit["value"], fit["limit"], fit["met"]) == (31.0, 30.0, False)
    assert (plan["value"], plan["limit"], plan["met"]) == (2.5, 20.0, True)
    assert "M = 50, N = 1000, D = 6" in fit["target"] and "1000 query points" in plan["target"]


def test_fitted_exponents_recover_a_known_power_law():
    rows = [
        {"N": n, "M": m, "D": d, "fit_s": 1e-3 * n**2.5 * m**0.5 * d**3}
        for n in (100, 300, 1000)
        for m in (5, 50)
        for d in (3, 6)
    ]
    assert fitted_exponents(rows) == pytest.approx({"N": 2.5, "M": 0.5, "D": 3.0})


def test_synthetic_demos_are_seeded_and_shaped():
    a = synthetic_demos(3, 50, 4, np.random.default_rng(1))
    b = synthetic_demos(3, 50, 4, np.random.default_rng(1))
    assert len(a) == 3 and a[0].positions.shape == (50, 4) and a[0].duration == pytest.approx(10.0)
    np.testing.assert_array_equal(a[2].positions, b[2].positions)
    assert not np.allclose(a[0].positions, a[1].positions)


def test_compare_prints_both_likelihood_paths_and_their_common_optimum(tmp_path, capsys):
    out = tmp_path / "compare.json"
    assert main(["bench", "scaling", "--compare", "2", "30", "2", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["filter"]["log_likelihood"] == pytest.approx(result["dense"]["log_likelihood"], rel=1e-8)
    assert "dense / filter time" in capsys.readouterr().out
