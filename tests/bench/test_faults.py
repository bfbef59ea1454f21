"""Faults with the services as processes (robocell.bench.faults): kill -9 the store mid-stream, kill and restart
the recovery service, restart the router, kill the learner mid-training. Nothing acknowledged is lost,
nothing partial becomes visible, everything serves again by itself. Times are printed (-s), never asserted."""

from __future__ import annotations

import json

import pytest

from robocell.bench import faults
from robocell.cli import main
from robocell.commands import bench_faults

N_DEMOS = 1000


def nothing_lost(figures: dict) -> None:
    assert figures["acknowledged"] > 0
    assert figures["lost"] == 0, figures
    assert figures["intact"] == figures["found_after_restart"] == figures["acknowledged"], figures
    assert figures["seconds_to_serve_again"] is not None
    print(f"{figures['scenario']}: {figures}")


def test_varied_demonstrations_are_distinct_and_reproducible():
    demos = faults.varied_demonstrations(12, "stream")
    assert len({d.demo_id for d in demos}) == 12
    assert len({tuple(d.positions[0]) for d in demos}) == 12
    assert demos == faults.varied_demonstrations(12, "stream")


@pytest.mark.slow
def test_kill_9_store_during_acknowledged_stream_loses_nothing(tmp_path):
    figures = faults.store_kill_during_stream(tmp_path, n_demos=N_DEMOS, kill_after=300)
    nothing_lost(figures)
    assert figures["acknowledged"] == N_DEMOS
    assert figures["killed_after"] >= 300
    # Killed mid-stream, with acks on either side of the restart. (The client asks again while nothing serves
    # the key, so requests fail only when the restart outlasts its timeout: under load it may.)
    assert figures["killed_after"] < N_DEMOS and figures["seconds_to_serve_again"] > 0
    assert figures["unexpected"] == 0 and figures["temp_files_left"] == 0


@pytest.mark.slow
def test_killed_recovery_service_serves_the_latest_model_after_restart(tmp_path):
    figures = faults.recovery_restart(tmp_path)
    nothing_lost(figures)
    assert figures["served_while_down"] is False
    assert figures["version_served_after_restart"] == figures["latest_version"] == 2


@pytest.mark.slow
def test_killing_one_of_two_recovery_replicas_leaves_no_request_unanswered(tmp_path):
    figures = faults.recovery_replica_kill(tmp_path, n_requests=200, clients=2)
    nothing_lost(figures)
    assert figures["unanswered"] == 0 and figures["requests"] == 200
    assert 0 < figures["killed_after"] < 200  # the kill fell in the middle of the requests
    assert figures["answered_after_kill"] is True


@pytest.mark.slow
def test_services_reconnect_after_a_router_restart(tmp_path):
    figures = faults.router_restart(tmp_path)
    nothing_lost(figures)
    assert figures["served_while_down"] is False
    assert figures["version_served_after_restart"] == 2


@pytest.mark.slow
def test_killing_the_learner_mid_training_leaves_no_partial_model(tmp_path):
    figures = faults.learner_kill_mid_training(tmp_path)
    nothing_lost(figures)
    assert figures["killed_mid_training"] is True, "the training finished before the kill"
    assert figures["models_served_by_store"] == figures["paths_served_by_recovery"] == figures["model_files"] == 0
    assert figures["version_after_retrain"] == 1


def test_bench_faults_names_every_scenario():
    assert tuple(faults.SCENARIOS) == bench_faults.SCENARIO_NAMES


@pytest.mark.slow
def test_bench_faults_prints_a_table_and_writes_json(tmp_path, capsys):
    out = tmp_path / "faults.json"
    assert main(["bench", "faults", "--demos", "30", "--only", "store_kill_during_stream", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    figures = report["scenarios"]["store_kill_during_stream"]
    assert report["n_demos"] == 30 and figures["acknowledged"] == 30 and figures["lost"] == 0
    table = capsys.readouterr().out
    assert "store_kill_during_stream" in table and "serve again" in table
