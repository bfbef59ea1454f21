"""`robocell demo` end to end: the embedded Zenoh router, the services as processes, PyBullet DIRECT.

One run of the command is shared by the module; the tests read back what it wrote: the JSON report, the
MCAP log of the run (with the mcap reader), the figure, and the skill store's demonstration files.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader

from cell_sim import runlog
from robocell.cli import main
from schemas import AnomalyEvent, Demonstration, RecoveryPath, RecoveryRequest


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    code = main(["demo", "--out", str(out), "--json", str(out / "demo.json")])
    return code, out, json.loads((out / "demo.json").read_text())


def test_demo_succeeds_and_reports_the_story(demo_run):
    code, _, report = demo_run
    assert code == 0
    assert report["method"] == "mpgpr" and report["link"] == "zenoh"
    assert report["obstacle_free"]["placed"] and not report["obstacle_free"]["collided"]
    assert report["nominal"]["collided"] is True
    assert report["nominal"]["contact_points"]
    recovered = report["recovered"]
    assert recovered["collided"] is False and recovered["contact_steps"] == 0
    assert recovered["placed"] is True
    assert recovered["min_clearance_m"] > 0.0
    for step in ("demonstrations", "store", "train", "nominal_run", "recovery"):
        assert report["steps_s"][step] >= 0.0


def test_anomaly_crossed_the_router_and_demos_were_stored(demo_run):
    _, out, report = demo_run
    stack = report["outputs"]["stack"]
    assert stack["anomaly_events_received"] == 1
    assert stack["anomaly_received_matches"] is True
    assert stack["stored_demo_mcaps"] == len(report["demonstrations"]) == 5
    assert len(list((out / "stack" / "store").rglob("*.mcap"))) == 5


def test_run_log_reads_back_with_mcap(demo_run):
    _, out, report = demo_run
    by_topic: dict[str, list] = {}
    with (out / "run.mcap").open("rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None
        assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
        for schema, channel, message in reader.iter_messages():
            by_topic.setdefault(channel.topic, []).append(message.data)
    demos = [Demonstration.from_payload(d) for d in by_topic[runlog.TOPIC_DEMO]]
    assert [d.demo_id for d in demos] == [d["name"] for d in report["demonstrations"]]
    (corrective,) = [Demonstration.from_payload(d) for d in by_topic[runlog.TOPIC_CORRECTIVE]]
    assert max(p[2] for p in corrective.positions) > report["scenario"]["obstacle"]["size"][2]
    assert len(by_topic[runlog.TOPIC_DEMO + "/samples"]) == sum(d["samples"] for d in report["demonstrations"])
    (anomaly,) = [AnomalyEvent.from_payload(d) for d in by_topic[runlog.TOPIC_ANOMALY]]
    assert anomaly.kind == "collision"
    assert anomaly.contact_points == [c["point"] for c in report["nominal"]["contact_points"]]
    (request,) = [RecoveryRequest.from_payload(d) for d in by_topic[runlog.TOPIC_REQUEST]]
    (path,) = [RecoveryPath.from_payload(d) for d in by_topic[runlog.TOPIC_PATH]]
    assert request.request_id == path.request_id
    via_t, via_p, _ = request.via_arrays()
    assert np.allclose(via_p, report["recovered"]["via_points"]["positions"], atol=1e-4)
    executed = [json.loads(d) for d in by_topic[runlog.TOPIC_EXECUTED]]
    assert {e["phase"] for e in executed} == {"obstacle_free", "nominal", "recovery"}
    recovery_z = [e["actual"][2] for e in executed if e["phase"] == "recovery"]
    assert max(recovery_z) > report["scenario"]["obstacle"]["size"][2]


def test_figure_is_a_png(demo_run):
    _, out, report = demo_run
    figure = out / "figure7.png"
    assert report["outputs"]["figure"] == str(figure)
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
