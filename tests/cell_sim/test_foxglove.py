"""The run log in Foxglove's well-known schemas (read back with mcap-protobuf-support, Foxglove's own
decoder), and the live view over the Foxglove WebSocket protocol (a websockets client)."""

from __future__ import annotations

import asyncio
import json
import struct

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from robocell.cell_sim import runlog
from robocell.cell_sim.cell import Cell
from robocell.cell_sim.executor import track_path
from robocell.cell_sim.scenario import Scenario
from robocell.schemas import AnomalyEvent, RecoveryPath, RecoveryRequest
from robocell.services.foxglove_view import LiveView


def small_path(n: int = 12) -> RecoveryPath:
    t = np.linspace(0.0, 1.0, n)
    mean = np.stack([0.3 + 0.1 * t, 0.05 * t, 0.25 + 0.0 * t], axis=1)
    cov = np.array([np.diag([1e-4 * (1 + i), 4e-4, 9e-4]) for i in range(n)])
    return RecoveryPath(
        skill="pick", method="mpgpr", model_version=1, times=t, mean=mean, covariance=cov, compute_time_ms=1.0
    )


#: An estimated box as Story.perception_summary() records it (a little off the default obstacle).
ESTIMATE = {"position": [0.452, 0.018], "size": [0.205, 0.106, 0.198], "yaw": 0.03}


@pytest.fixture(scope="module")
def execution():
    scenario = Scenario()
    with Cell(scenario) as cell:
        start = cell.tool_position()
        times = np.linspace(0.0, 0.3, 4)
        targets = start + np.outer(times, [0.05, 0.0, 0.0])
        return scenario, track_path(cell, times, targets, detect=False)


def write_run(path, scenario, execution, live=None):
    log = runlog.RunLog(path, live=live)
    log.scenario(scenario.to_dict())
    log.perception("nominal", {"estimates": [ESTIMATE], "estimate_errors": None, "frame_ms": [40.0]})
    request = RecoveryRequest(skill="pick", via_points=[{"t": 0.5, "position": [0.35, 0.02, 0.3]}])
    log.plan_exchange("recovery", request, small_path())
    log.anomaly(
        AnomalyEvent(robot="arm", t=0.2, stamp_unix=1.7e9, position=[0.3, 0.0, 0.2], contact_points=[[0.31, 0.0, 0.2]])
    )
    log.executed("recovery", execution)
    log.close()
    return log


def decoded(path) -> dict[str, list]:
    by_topic: dict[str, list] = {}
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        topics = [runlog.TOPIC_SCENE, runlog.TOPIC_TF]
        for _schema, channel, message, proto in reader.iter_decoded_messages(topics=topics):
            assert channel.metadata["clock"] == "cell"
            by_topic.setdefault(channel.topic, []).append((message.log_time, proto))
    return by_topic


def test_run_log_scene_and_link_transforms_read_back(tmp_path, execution):
    scenario, run = execution
    write_run(tmp_path / "run.mcap", scenario, run)
    by_topic = decoded(tmp_path / "run.mcap")
    scenes = [proto for _, proto in by_topic[runlog.TOPIC_SCENE]]
    last = {entity.id: entity for entity in scenes[-1].entities}
    assert {
        "table",
        "pedestal",
        "objects",
        "container",
        "obstacles",
        "estimated_obstacles",
        "recovery_path",
        "recovery_via_points",
        "contacts",
        "executed_recovery",
    } <= set(last)
    assert len(last["objects"].cubes) == len(scenario.objects) and len(last["container"].cubes) == 5
    obstacle = last["obstacles"].cubes[0]
    assert obstacle.size.z == pytest.approx(scenario.obstacles[0].size[2])
    assert obstacle.pose.position.z == pytest.approx(scenario.obstacles[0].size[2] / 2)
    # The cameras' estimate beside the truth: its own entity, colour and label.
    (estimated,) = last["estimated_obstacles"].cubes
    assert [estimated.size.x, estimated.size.y, estimated.size.z] == pytest.approx(ESTIMATE["size"])
    assert [estimated.pose.position.x, estimated.pose.position.y] == pytest.approx(ESTIMATE["position"])
    assert estimated.pose.position.z == pytest.approx(ESTIMATE["size"][2] / 2)
    assert estimated.pose.orientation.z == pytest.approx(np.sin(ESTIMATE["yaw"] / 2))
    assert (estimated.color.g, estimated.color.a) != (obstacle.color.g, obstacle.color.a)
    labels = {e: {kv.key: kv.value for kv in last[e].metadata} for e in ("obstacles", "estimated_obstacles")}
    assert "ground truth" in labels["obstacles"]["source"] and "estimate" in labels["estimated_obstacles"]["source"]
    before = {entity.id for entity in scenes[0].entities}
    assert "obstacles" in before and "estimated_obstacles" not in before, "estimated once sensed, not before"
    band = last["recovery_path"].spheres
    # the band: a sphere per path point, 2 * 2 std across on each axis
    assert (
        len(band) == 12 and band[3].size.x == pytest.approx(4 * np.sqrt(4e-4)) and band[0].size.z == pytest.approx(0.12)
    )
    assert [p.x for p in last["recovery_path"].lines[0].points] == pytest.approx(small_path().mean_array()[:, 0])
    assert last["recovery_via_points"].spheres[0].pose.position.z == pytest.approx(0.3)
    assert last["contacts"].spheres[0].pose.position.x == pytest.approx(0.31)
    transforms = by_topic[runlog.TOPIC_TF]
    assert len(transforms) == len(run.times)
    stamps = [stamp for stamp, _ in transforms]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)  # not every event at one instant
    children = [t.child_frame_id for t in transforms[-1][1].transforms]
    assert children == list(run.link_names) and "tool_frame" in children
    tool = transforms[-1][1].transforms[children.index("tool_frame")]
    np.testing.assert_allclose([tool.translation.x, tool.translation.y, tool.translation.z], run.actual[-1], atol=1e-6)


def test_scenario_schema_describes_every_field_of_the_record():
    assert set(runlog.SCENARIO_SCHEMA["properties"]) >= set(Scenario().to_dict())


async def _subscribe_and_receive(url: str, topic: str, until=lambda payload: True, timeout: float = 20.0):
    """As a Foxglove WebSocket client: wait for ``topic``'s advertisement, subscribe, and return (channel,
    payload) of the first message whose payload satisfies ``until``."""
    import websockets

    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
        channel = None
        async with asyncio.timeout(timeout):
            while True:
                frame = await ws.recv()
                if isinstance(frame, str):
                    op = json.loads(frame)
                    if op.get("op") == "advertise":
                        for ch in op["channels"]:
                            if ch["topic"] == topic:
                                channel = ch
                                await ws.send(
                                    json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": ch["id"]}]})
                                )
                elif frame[0] == 1 and channel is not None:  # message data: opcode, subscription id, log time, payload
                    subscription, log_time = struct.unpack_from("<IQ", frame, 1)
                    assert subscription == 1 and log_time > 0
                    if until(frame[13:]):
                        return channel, frame[13:]


def test_live_view_serves_the_run_log_channels(tmp_path, execution):
    scenario, run = execution
    live = LiveView(port=0)
    try:
        received = {}

        async def clients_then_run():
            scenario_task = asyncio.create_task(_subscribe_and_receive(live.url, runlog.TOPIC_SCENARIO))
            # The scene as the cameras' estimate joins it (the entity id is in the protobuf payload).
            scene_task = asyncio.create_task(
                _subscribe_and_receive(live.url, runlog.TOPIC_SCENE, lambda payload: b"estimated_obstacles" in payload)
            )
            tasks = [scenario_task, scene_task]
            await asyncio.sleep(0.3)
            while not all(t.done() for t in tasks):  # advertised channels are only those logged after joining
                write_run(tmp_path / f"run{len(received)}.mcap", scenario, run, live=live)
                received[len(received)] = True
                await asyncio.wait(tasks, timeout=1.0, return_when=asyncio.ALL_COMPLETED)
            return await scenario_task, await scene_task

        (channel, payload), (scene_channel, _) = asyncio.run(clients_then_run())
        assert channel["schemaName"] == "robocell.Scenario" and channel["encoding"] == "json"
        assert json.loads(payload)["container"] == list(scenario.container)
        assert scene_channel["schemaName"] == "foxglove.SceneUpdate" and scene_channel["encoding"] == "protobuf"
    finally:
        live.close()


def test_scene_figure_draws_the_logged_scene(tmp_path, execution):
    from robocell.cell_sim.scene_figure import read_scene, scene_figure

    scenario, run = execution
    write_run(tmp_path / "run.mcap", scenario, run)
    scene = read_scene(tmp_path / "run.mcap")
    assert scene["scenario"]["container"] == list(scenario.container) and "recovery" in scene["paths"]
    assert scene["via_points"] == [[0.35, 0.02, 0.3]] and scene["contacts"] == [[0.31, 0.0, 0.2]]
    assert scene["estimates"] == [ESTIMATE]
    out = scene_figure(tmp_path / "run.mcap", tmp_path / "scene.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
