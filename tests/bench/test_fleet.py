"""`robocell bench fleet` over real Zenoh: two simulated cells on two linked routers, each with its own
store, learner and recovery service, every request answered. Figures are printed (-s), never asserted."""

from __future__ import annotations

import json

from robocell.bench.fleet import cell_names
from robocell.cli import main
from robocell.commands.exits import EXIT_USAGE


def test_cell_names_sort_in_order():
    assert cell_names(3) == ["cell01", "cell02", "cell03"]
    assert cell_names(100)[-1] == "cell100" and cell_names(100)[0] == "cell001"


def test_fleet_of_two_cells_on_two_routers_answers_every_request(tmp_path):
    out = tmp_path / "fleet.json"
    argv = ["bench", "fleet", "--cells", "2", "--routers", "2", "--replicas", "1", "--seconds", "2"]
    assert main([*argv, "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    print(figures)
    [run] = figures["runs"]
    shape = {
        "cells": int,
        "routers": int,
        "replicas": int,
        "qps": float,
        "p50_ms": float,
        "p99_ms": float,
        "errors": int,
    }
    assert {key: type(run[key]) for key in shape} == shape
    assert (run["cells"], run["routers"], run["replicas"], run["errors"], run["ask"]) == (2, 2, 1, 0, "one")
    assert run["cpu"]["service_processes_s"] > 0 and run["cpu"]["client_processes_s"] > 0
    assert run["qps"] > 0 and 0 < run["p50_ms"] <= run["p99_ms"]
    # Each cell asked its own services, through its own router.
    assert sorted(run["per_cell"]) == ["cell01", "cell02"]
    assert all(cell["requests"] > 0 and cell["errors"] == 0 for cell in run["per_cell"].values())


def test_fleet_refuses_zero_cells_naming_the_option(capsys):
    assert main(["bench", "fleet", "--cells", "0"]) == EXIT_USAGE
    assert "--cells" in capsys.readouterr().err
