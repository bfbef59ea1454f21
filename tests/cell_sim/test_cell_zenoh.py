"""`robocell demo` end to end over real Zenoh on loopback, the services as processes or sessions, PyBullet DIRECT.

Embedded: one run of the command on perception alone (``--via perception --detect precontact``: its own
router and services) is shared by the module; the tests read back what it wrote: the JSON report, the MCAP
log of the run (with the mcap reader), the figure, and the skill store's demonstration files. The paper's
story (a contact, a corrective demonstration) runs in the external-router tests. External: the command joins
a stack the test starts (--connect, and --zenoh-config with the cell identity under TLS and access control).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader

from robocell.cell_sim import runlog
from robocell.cell_sim.cell import ROBOT_MODEL
from robocell.cli import main
from robocell.commands.exits import EXIT_UNAVAILABLE
from robocell.schemas import AnomalyEvent, Demonstration, RecoveryPath, RecoveryRequest, TrainReply, TrainRequest
from robocell.services.launcher import start_stack
from robocell.services.zenoh_session import free_tcp_port, loopback_endpoint, open_router

pytestmark = pytest.mark.slow  # every test here runs `robocell demo` end to end


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    options = ["--via", "perception", "--detect", "precontact"]
    code = main(["demo", *options, "--out", str(out), "--json", str(out / "demo.json")])
    return code, out, json.loads((out / "demo.json").read_text())


def test_demo_succeeds_and_reports_the_story(demo_run):
    code, _, report = demo_run
    assert code == 0
    assert report["method"] == "mpgpr" and report["link"] == "zenoh"
    assert report["via_source"] == "perception" and report["detect"] == "precontact"
    assert "cameras" in report["via_source_note"] and "oracle" not in report["via_source_note"]
    assert report["obstacle_free"]["placed"] and not report["obstacle_free"]["collided"]
    # Seen before touching: the arm stopped short of the obstacle, and the AnomalyEvent went out.
    nominal = report["nominal"]
    assert nominal["detected_by"] == "precontact" and "pre-contact" in nominal["detection"]
    assert nominal["collided"] is False and nominal["contact_points"] == [] and nominal["anomaly_published"]
    assert 0.0 < nominal["stop_time_s"] < 10.0
    recovered = report["recovered"]
    assert recovered["collided"] is False and recovered["contact_steps"] == 0
    assert recovered["placed"] is True and recovered["fault"] is None
    assert recovered["min_clearance_m"] > 0.0 and recovered["route"] in ("over", "around_inside", "around_outside")
    assert recovered["stretched_duration_s"] >= recovered["planned_duration_s"] > 0.0
    perception = report["perception"]
    (estimate,) = perception["estimates"]
    (error,) = perception["estimate_errors"]["matched"]
    assert error["centre_mm"] < 10 and error["height_mm"] < 15, error
    assert perception["looks"] >= 2 and len(perception["frame_ms"]) == perception["looks"]
    for step in ("demonstrations", "store", "train", "background", "nominal_run", "recovery"):
        assert report["steps_s"][step] >= 0.0


def test_anomaly_crossed_the_router_and_demos_were_stored(demo_run):
    _, out, report = demo_run
    stack = report["outputs"]["stack"]
    assert stack["anomaly_events_received"] == 1
    assert stack["anomaly_received_matches"] is True
    assert stack["stored_demo_mcaps"] == len(report["demonstrations"]) == 5
    assert len(list((out / "stack" / "store").rglob("*.mcap"))) == 5


def read_run_log(path) -> tuple[dict[str, list[bytes]], dict[str, dict]]:
    """(topic -> message payloads in log order, metadata name -> record) of a run MCAP."""
    by_topic: dict[str, list] = {}
    with path.open("rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None
        assert {s.encoding for s in summary.schemas.values()} == {"jsonschema", "protobuf"}
        for _schema, channel, message in reader.iter_messages():
            by_topic.setdefault(channel.topic, []).append(message.data)
        metadata = {record.name: dict(record.metadata) for record in reader.iter_metadata()}
    return by_topic, metadata


def test_run_log_reads_back_with_mcap(demo_run):
    _, out, report = demo_run
    by_topic, _ = read_run_log(out / "run.mcap")
    demos = [Demonstration.from_payload(d) for d in by_topic[runlog.TOPIC_DEMO]]
    assert [d.demo_id for d in demos] == [d["demo_id"] for d in report["demonstrations"]]
    assert [d.metadata["name"] for d in demos] == [d["name"] for d in report["demonstrations"]]
    assert runlog.TOPIC_CORRECTIVE not in by_topic, "via-points from perception: no corrective demonstration"
    assert len(by_topic[runlog.TOPIC_DEMO + "/samples"]) == sum(d["samples"] for d in report["demonstrations"])
    (anomaly,) = [AnomalyEvent.from_payload(d) for d in by_topic[runlog.TOPIC_ANOMALY]]
    assert anomaly.kind == "other" and anomaly.metadata["detected_by"] == "precontact" and anomaly.contact_points == []
    (seen,) = [json.loads(d) for d in by_topic[runlog.TOPIC_PERCEPTION]]
    assert seen["estimates"] == report["perception"]["estimates"]
    (request,) = [RecoveryRequest.from_payload(d) for d in by_topic[runlog.TOPIC_REQUEST]]
    (path,) = [RecoveryPath.from_payload(d) for d in by_topic[runlog.TOPIC_PATH]]
    assert request.request_id == path.request_id
    via_t, via_p, _ = request.via_arrays()
    assert np.allclose(via_p, report["recovered"]["via_points"]["positions"], atol=1e-4)
    executed = [json.loads(d) for d in by_topic[runlog.TOPIC_EXECUTED]]
    assert {e["phase"] for e in executed} == {"obstacle_free", "nominal", "recovery"}
    recovery_z = [e["actual"][2] for e in executed if e["phase"] == "recovery"]
    assert max(recovery_z) > report["scenario"]["obstacles"][0]["size"][2]


def test_run_log_scene_shows_the_true_and_the_estimated_obstacles(demo_run):
    from mcap_protobuf.decoder import DecoderFactory

    _, out, report = demo_run
    with (out / "run.mcap").open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        scenes = [proto for *_, proto in reader.iter_decoded_messages(topics=[runlog.TOPIC_SCENE])]
    last = {entity.id: entity for entity in scenes[-1].entities}
    (true,) = last["obstacles"].cubes
    (estimated,) = last["estimated_obstacles"].cubes
    (logged,) = report["perception"]["estimates"]
    assert [estimated.size.x, estimated.size.y, estimated.size.z] == pytest.approx(logged["size"])
    assert [estimated.pose.position.x, estimated.pose.position.y] == pytest.approx(logged["position"])
    assert true.size.z == pytest.approx(report["scenario"]["obstacles"][0]["size"][2])
    assert (estimated.color.r, estimated.color.g, estimated.color.b) != (true.color.r, true.color.g, true.color.b)


def test_figure_is_a_png(demo_run):
    _, out, report = demo_run
    figure = out / "figure7.png"
    assert report["outputs"]["figure"] == str(figure)
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# -- joining an external router ------------------------------------------------------------------------
def run_demo(out, *options: str) -> tuple[int, dict]:
    code = main(["demo", "--wait", "20", *options, "--out", str(out), "--json", str(out / "demo.json")])
    report = json.loads((out / "demo.json").read_text()) if (out / "demo.json").exists() else None
    return code, report


def check_recovered_through(report: dict, out, endpoint: str) -> None:
    """The whole story ran through the external services and everything the cell exchanged is in its log."""
    assert report["link"] == "zenoh"
    stack = report["outputs"]["stack"]
    assert stack["router"] == "external" and stack["endpoint"].startswith(endpoint)
    assert report["nominal"]["collided"] is True
    recovered = report["recovered"]
    assert recovered["status"] is not None and recovered["fault"] is None
    assert recovered["placed"] is True and recovered["collided"] is False and recovered["contact_steps"] == 0
    assert stack["anomaly_events_received"] == 1 and stack["anomaly_received_matches"] is True
    ids = [d["demo_id"] for d in report["demonstrations"]]
    assert stack["demos_listed_by_store"] == len(ids) == 5
    assert sorted(report["training"]["demo_ids"]) == sorted(ids)

    by_topic, metadata = read_run_log(out / "run.mcap")
    assert metadata["zenoh"]["router"] == "external" and metadata["zenoh"]["endpoint"] == stack["endpoint"]
    assert [Demonstration.from_payload(d).demo_id for d in by_topic[runlog.TOPIC_DEMO]] == ids
    (train,) = [TrainRequest.from_payload(d) for d in by_topic[runlog.TOPIC_TRAIN_REQUEST]]
    assert train.demo_ids == ids
    (trained,) = [TrainReply.from_payload(d) for d in by_topic[runlog.TOPIC_TRAIN_REPLY]]
    version = trained.version
    # The learned mean path is a plan without via-points (the cell may not read models), pinned to the
    # version just trained, like the recovery; its only via-point is the tool's orientation at the grasp, and
    # it asks for the joint trajectory of the cell's arm, as the recovery does.
    nominal = [RecoveryRequest.from_payload(d) for d in by_topic[runlog.TOPIC_NOMINAL_REQUEST]]
    assert len(nominal) == 2 and all(r.model_version == version and r.robot == ROBOT_MODEL for r in nominal)
    assert all(len(r.via_points) == 1 and r.via_points[0].position is None for r in nominal)
    assert all(r.via_points[0].t == 0.0 and r.via_points[0].orientation is not None for r in nominal)
    nominal_paths = [RecoveryPath.from_payload(d) for d in by_topic[runlog.TOPIC_NOMINAL_PATH]]
    assert [p.model_version for p in nominal_paths] == [version] * 2
    assert all(p.joint_trajectory is not None and p.orientations is not None for p in nominal_paths)
    (request,) = [RecoveryRequest.from_payload(d) for d in by_topic[runlog.TOPIC_REQUEST]]
    assert request.via_points and request.model_version == version and request.robot == ROBOT_MODEL
    assert request.via_points[0].orientation is not None  # where the arm backed off to, as it is turned there
    (path,) = [RecoveryPath.from_payload(d) for d in by_topic[runlog.TOPIC_PATH]]
    assert path.request_id == request.request_id and path.model_version == version
    assert path.joint_trajectory is not None and recovered["joint_trajectory"] is True
    assert len(by_topic[runlog.TOPIC_ANOMALY]) == 1
    (corrective,) = [Demonstration.from_payload(d) for d in by_topic[runlog.TOPIC_CORRECTIVE]]
    assert corrective.metadata["role"] == "corrective"
    assert max(p[2] for p in corrective.positions) > report["scenario"]["obstacles"][0]["size"][2]


def test_demo_joins_an_external_router_with_connect_and_reruns_on_its_store(tmp_path):
    with start_stack(tmp_path / "stack", processes=False) as stack:
        code, report = run_demo(tmp_path / "run1", "--connect", stack.endpoint)
        assert code == 0
        check_recovered_through(report, tmp_path / "run1", stack.endpoint)
        assert len(list((stack.data_dir / "store").rglob("*.mcap"))) == 5
        assert not (tmp_path / "run1" / "stack").exists()  # no embedded stack was started

        # The store keeps its data: another run with other demonstrations neither collides with the stored
        # ones nor trains on them.
        code, again = run_demo(tmp_path / "run2", "--connect", stack.endpoint, "--seed", "1")
        assert code == 0
        check_recovered_through(again, tmp_path / "run2", stack.endpoint)
        assert not {d["demo_id"] for d in report["demonstrations"]} & {d["demo_id"] for d in again["demonstrations"]}
        assert again["training"]["version"] == report["training"]["version"] + 1
        assert len(list((stack.data_dir / "store").rglob("*.mcap"))) == 10


def test_demo_runs_as_the_cell_identity_under_access_control(tmp_path):
    """TLS, user/password and the router's access control: the cell identity has every right the demo uses."""
    with start_stack(tmp_path / "stack", secure=True, processes=False) as stack:
        cell_config = stack.secure_configs["cell"]
        password = (cell_config.parent / "cell.password").read_text().strip()
        assert f'"password": "{password}"' in cell_config.read_text()  # a plain Zenoh config
        code, report = run_demo(tmp_path / "out", "--zenoh-config", str(cell_config))
        assert code == 0
        check_recovered_through(report, tmp_path / "out", stack.endpoint)


def test_demo_says_which_services_are_missing_on_an_external_router(tmp_path, capsys):
    endpoint = loopback_endpoint(free_tcp_port())
    router = open_router(endpoint)
    try:
        code, report = run_demo(tmp_path, "--connect", endpoint, "--wait", "0.5")
    finally:
        router.close()
    error = capsys.readouterr().err
    assert code == EXIT_UNAVAILABLE and report is None
    for service in ("skill_store", "learner", "recovery"):
        assert f"robocell/cell1/alive/{service}" in error
    assert endpoint in error


def test_demo_says_when_the_external_router_is_unreachable(tmp_path, capsys):
    endpoint = loopback_endpoint(free_tcp_port())
    code, report = run_demo(tmp_path, "--connect", endpoint, "--wait", "0.5")
    assert code == EXIT_UNAVAILABLE and report is None
    assert f"could not reach the Zenoh router at {endpoint}" in capsys.readouterr().err


def test_demo_in_process_takes_no_zenoh_options(tmp_path, capsys):
    code, _ = run_demo(tmp_path, "--in-process", "--connect", "tcp/127.0.0.1:1")
    assert code == 2 and "--in-process" in capsys.readouterr().err
