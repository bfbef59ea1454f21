"""The ROS 2 bridge against zenoh-ros2-sdk, an rmw_zenoh peer robocell did not write, over real Zenoh.

The peer builds its own key expressions, liveliness tokens, attachments and type hashes from .msg/.srv
files (here: rosbags' standard definitions written out as files, and the repository's robocell_msgs),
so every exchange below checks robocell's reading of rmw_zenoh against another one.
"""

from __future__ import annotations

import shutil
import threading
import time

import numpy as np
import pytest

from robocell.ros2 import ROBOCELL_MSGS_DIR
from robocell.schemas import AnomalyEvent, Demonstration, RecoveryRequest, TrainRequest
from robocell.services import ros2_types
from robocell.services.ros2_bridge import (
    ANOMALY,
    JOINT_TRAJECTORY,
    PATH,
    PLAN_RECOVERY,
    POSE_STAMPED,
    TOPICS,
    Ros2Bridge,
)
from robocell.services.zenoh_session import open_session, zenoh_config
from tests.helpers import running_stack, synthetic_demonstration

SKILL = "pick"
#: The standard types the peer needs as .msg files (their dependencies follow).
STANDARD_TYPES = (PATH, POSE_STAMPED, JOINT_TRAJECTORY, "std_msgs/msg/String", "service_msgs/msg/ServiceEventInfo")
#: The PlanRecovery fields a call leaves at their defaults.
DEFAULTS = {
    "learned_path": False,
    "method": "",
    "model_version": -1,
    "robot": "",
    "initial_joints": np.zeros(0),
    "robot_base": np.zeros(0),
}
SEPARATOR = "=" * 80 + "\n"


def write_message_files(root) -> None:
    """The peer's messages directory: <pkg>/msg/<Name>.msg of the standard types, and robocell_msgs."""
    store = ros2_types.typestore()
    for typename in STANDARD_TYPES:
        text, _ = store.generate_msgdef(typename, ros_version=2)
        parts = text.split(SEPARATOR)
        definitions = {typename: parts[0]}
        for part in parts[1:]:
            header, body = part.split("\n", 1)
            package, name = header.removeprefix("MSG: ").split("/")
            definitions[f"{package}/msg/{name}"] = body
        for name, body in definitions.items():
            package, _, message = name.split("/")
            path = root / package / "msg" / f"{message}.msg"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(body)
    shutil.copytree(ROBOCELL_MSGS_DIR, root / "robocell_msgs")


def wait_for(predicate, timeout: float = 15.0, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while not (value := predicate()):
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)
    return value


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    """(stack, robocell client, bridge, sdk module, router port): a trained skill, the bridge, the peer."""
    zenoh_ros2_sdk = pytest.importorskip("zenoh_ros2_sdk")
    from zenoh_ros2_sdk import message_registry
    from zenoh_ros2_sdk.session import ZenohSession

    messages = tmp_path_factory.mktemp("ros2_messages")
    write_message_files(messages)
    message_registry._registry = message_registry.MessageRegistry(str(messages))
    with running_stack(tmp_path_factory.mktemp("store"), processes=False) as (stack, client):
        for i in range(4):
            client.put_demo(synthetic_demonstration(i, SKILL, n=30))
        client.train(TrainRequest(skill=SKILL, n_components=2, fit_hyperparameters=False, n_points=40))
        session = open_session(zenoh_config(connect=[stack.endpoint]))
        bridge = Ros2Bridge(session, stack.cell, frame="world").start()
        port = int(stack.endpoint.rsplit(":", 1)[1])
        ZenohSession._instance = None
        peer = ZenohSession.get_instance("127.0.0.1", port)
        try:
            yield stack, client, bridge, zenoh_ros2_sdk, port
        finally:
            bridge.close()
            session.close()
            peer.close()


def via_point(sdk, t: float, xyz, covariance=(), orientation=(), orientation_covariance=()):
    """A robocell_msgs/ViaPoint as the peer builds it; ``orientation`` a list of (x, y, z, w)."""
    point = sdk.get_message_class("geometry_msgs/msg/Point")(*xyz)
    quaternion = sdk.get_message_class("geometry_msgs/msg/Quaternion")
    return sdk.get_message_class("robocell_msgs/msg/ViaPoint")(
        t=t,
        position=point,
        covariance=np.asarray(covariance, dtype=np.float64).ravel(),
        orientation=[quaternion(*q) for q in orientation],
        orientation_covariance=np.asarray(orientation_covariance, dtype=np.float64).ravel(),
    )


def kinova_trajectory(client, **fields):
    """The recovery service's own joint trajectory for the robot tests' request (SKILL, one via-point)."""
    request = RecoveryRequest(
        skill=SKILL,
        via_points=[{"t": 0.8, "position": [0.2, 0.12, 0.22]}],
        n_points=25,
        robot="kinova_gen3_lite",
        **fields,
    )
    return client.recover(request).joint_trajectory


def turning_demonstration(index: int, skill: str) -> Demonstration:
    """synthetic_demonstration's reach with the tool turning about z by up to 0.6 rad as it goes."""
    demo = synthetic_demonstration(index, skill, n=30)
    angle = 0.6 * np.asarray(demo.times) / demo.times[-1] + 0.02 * index
    orientations = np.stack([np.zeros_like(angle), np.zeros_like(angle), np.sin(angle / 2), np.cos(angle / 2)], 1)
    return demo.model_copy(update={"orientations": orientations.tolist()})


def test_peer_lists_the_bridge_topics_and_service(cell):
    _stack, _client, _bridge, sdk, port = cell
    topics = dict(wait_for(lambda: sdk.get_topic_names_and_types(router_port=port, timeout=1.0), what="topics"))
    for _role, (name, typename) in TOPICS.items():
        if typename == PLAN_RECOVERY:
            continue
        assert topics.get(f"/{name}") == [typename], topics
    services = dict(sdk.get_service_names_and_types(router_port=port, timeout=1.0))
    assert services["/robocell/plan_recovery"] == [PLAN_RECOVERY]


def test_a_bridge_in_a_namespace_declares_it_as_an_rmw_zenoh_node_there_does(cell):
    # --namespace cellA: the node's and endpoints' tokens carry the namespace as rmw_zenoh mangles /cellA
    # (%cellA); they said cellA, so ROS tools filtering by namespace missed the bridge.
    stack, _client, _bridge, sdk, port = cell
    session = open_session(zenoh_config(connect=[stack.endpoint]))
    bridge = Ros2Bridge(session, stack.cell, namespace="cellA", node="robocell_a", domain=7).start()
    peer = sdk.ROS2Publisher(
        "/cellA/chatter", "std_msgs/msg/String", node_name="peer_a", namespace="/cellA", domain_id=7, router_port=port
    )
    try:

        def tokens():  # @ros2_lv/<domain>/<zid>/<nid>/<id>/<kind>/<enclave>/<namespace>/<node>/...
            keys = [
                str(r.ok.key_expr).split("/") for r in session.liveliness().get("@ros2_lv/7/**", timeout=2.0) if r.ok
            ]
            return keys if {"robocell_a", "peer_a"} <= {k[8] for k in keys if k[5] == "NN"} else None

        keys = wait_for(tokens, what="the tokens of both nodes")
        assert {k[8]: k[7] for k in keys if k[5] == "NN"} == {"robocell_a": "%cellA", "peer_a": "%cellA"}, keys
        assert {k[7] for k in keys} == {"%cellA"}, keys
    finally:
        peer.close()
        bridge.close()
        session.close()


def test_peer_calls_the_recovery_service_and_its_subscriber_receives_the_path(cell):
    _stack, client, _bridge, sdk, port = cell
    received = []
    got = threading.Event()
    subscriber = sdk.ROS2Subscriber(
        "/robocell/recovery_path", PATH, lambda msg: (received.append(msg), got.set()), router_port=port
    )
    caller = sdk.ROS2ServiceClient("/robocell/plan_recovery", PLAN_RECOVERY, router_port=port, timeout=20.0)
    try:
        time.sleep(0.5)  # the subscriber's declaration reaches the bridge's publisher
        via = [via_point(sdk, 0.8, (0.2, 0.12, 0.22))]
        response = caller.call(**{**DEFAULTS, "skill": SKILL, "via_points": via, "n_points": 25})
        assert response is not None and response.ok, getattr(response, "message", None)
        expected = client.recover(
            RecoveryRequest(skill=SKILL, via_points=[{"t": 0.8, "position": [0.2, 0.12, 0.22]}], n_points=25)
        )
        assert response.method == "mpgpr" and response.model_version == expected.model_version and response.dim == 3
        positions = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in response.path.poses])
        np.testing.assert_allclose(positions, expected.mean_array(), atol=1e-9)
        np.testing.assert_allclose(response.times, expected.times, atol=1e-12)
        np.testing.assert_allclose(response.covariance.reshape(25, 3, 3), expected.covariance_array(), atol=1e-12)
        assert response.path.header.frame_id == "world"
        assert got.wait(10.0), "the peer's subscriber got no path"
        np.testing.assert_allclose(
            [[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in received[0].poses], positions
        )
        # a bad request is an answer naming robocell's error, and the service goes on serving
        unknown = caller.call(**{**DEFAULTS, "skill": "nothing", "via_points": via, "n_points": 0})
        assert not unknown.ok and unknown.error_code == "not_found" and "nothing" in unknown.message
        empty = caller.call(**{**DEFAULTS, "skill": SKILL, "via_points": [], "n_points": 25})
        assert not empty.ok and empty.error_code == "invalid_via_point" and "via-point" in empty.message
        bad = caller.call(**{**DEFAULTS, "skill": SKILL, "via_points": via, "n_points": 1})
        assert not bad.ok and "n_points" in bad.message
        again = caller.call(**{**DEFAULTS, "skill": SKILL, "via_points": [], "learned_path": True, "n_points": 25})
        assert again.ok and len(again.path.poses) == 25 and len(again.joint_trajectory.points) == 0
        # a default-filled request (model_version 0, as rclpy fills an int32) asks for the latest version
        latest = caller.call(**{**DEFAULTS, "skill": SKILL, "via_points": via, "n_points": 25, "model_version": 0})
        assert latest.ok and latest.model_version == expected.model_version, latest.message
    finally:
        subscriber.close()
        caller.close()


def test_cell_anomaly_reaches_a_peer_subscriber(cell):
    _stack, client, _bridge, sdk, port = cell
    received, got = [], threading.Event()
    subscriber = sdk.ROS2Subscriber(
        "/robocell/anomalies", ANOMALY, lambda msg: (received.append(msg), got.set()), router_port=port
    )
    try:
        time.sleep(0.5)
        event = AnomalyEvent(
            robot="arm1",
            skill=SKILL,
            t=1.25,
            stamp_unix=1.7e9,
            position=[0.1, 0.2, 0.3],
            contact_points=[[0.1, 0.2, 0.31]],
        )
        client.publish_anomaly(event)
        assert got.wait(10.0)
        msg = received[0]
        assert (msg.robot, msg.kind, msg.skill, msg.t) == ("arm1", "collision", SKILL, 1.25)
        assert (msg.position.x, msg.position.y, msg.position.z) == (0.1, 0.2, 0.3)
        assert msg.contact_points[0].z == 0.31 and msg.header.stamp.sec == 1_700_000_000
    finally:
        subscriber.close()


def test_peer_publisher_feeds_a_demonstration_between_markers(cell):
    _stack, client, bridge, sdk, port = cell
    poses = sdk.ROS2Publisher("/robocell/demo_pose", POSE_STAMPED, router_port=port)
    markers = sdk.ROS2Publisher("/robocell/demo_marker", "std_msgs/msg/String", router_port=port)
    statuses: list[str] = []
    status = sdk.ROS2Subscriber(
        "/robocell/demo_status", "std_msgs/msg/String", lambda m: statuses.append(str(m.data)), router_port=port
    )
    cls = sdk.get_message_class
    try:
        time.sleep(0.8)  # the bridge's subscribers and the peer's publishers meet
        before = len(bridge.stored)
        path = synthetic_demonstration(9, SKILL, n=20).positions_array()

        def publish_pose(i, p, frame="world"):
            stamp = cls("builtin_interfaces/msg/Time")(sec=1_700_000_000 + i // 10, nanosec=(i % 10) * 100_000_000)
            header = cls("std_msgs/msg/Header")(stamp=stamp, frame_id=frame)
            pose = cls("geometry_msgs/msg/Pose")(
                position=cls("geometry_msgs/msg/Point")(*p), orientation=cls("geometry_msgs/msg/Quaternion")(0, 0, 0, 1)
            )
            poses.publish(header=header, pose=pose)

        publish_pose(0, path[0])  # before the start marker: not part of the demonstration
        time.sleep(0.1)
        markers.publish(data=f"start {SKILL}")
        time.sleep(0.2)
        for i, p in enumerate(path):
            publish_pose(i, p)
        time.sleep(0.3)
        markers.publish(data="stop")
        demo_id = wait_for(lambda: bridge.stored[before:] and bridge.stored[-1], what="a stored demonstration")
        demo = client.get_demo(SKILL, demo_id)
        np.testing.assert_allclose(demo.positions_array(), path, atol=1e-12)
        np.testing.assert_allclose(demo.times, 0.1 * np.arange(20), atol=1e-6)
        assert demo.source == "ros2:/robocell/demo_pose" and demo.metadata == {"frame": "world"}
        # the ROS side hears what became of it, and of a start that names no valid skill
        wait_for(lambda: f"stored {demo_id} of {SKILL} (20 poses)" in statuses, what="the stored status")
        assert f"recording {SKILL}" in statuses
        markers.publish(data="start bad/skill")
        wait_for(lambda: any(s.startswith("refused: the marker 'start bad/skill'") for s in statuses), what="refusal")
        # A second start while recording is ignored (as in a bag), not a restart that drops the poses so far.
        markers.publish(data=f"start {SKILL}")
        time.sleep(0.2)
        for i, p in enumerate(path):
            publish_pose(100 + i, p)
            if i == 9:
                time.sleep(0.1)
                markers.publish(data=f"start {SKILL}")
                time.sleep(0.1)
        time.sleep(0.3)
        markers.publish(data="stop")
        wait_for(lambda: any(s.endswith(f"of {SKILL} (20 poses)") and demo_id not in s for s in statuses), what="20")
        assert f"ignored: the marker 'start {SKILL}' while recording {SKILL}" in statuses
        # Poses in two frames are no one motion: refused, naming them, as a bag's are.
        markers.publish(data=f"start {SKILL}")
        time.sleep(0.2)
        for i, p in enumerate(path):
            publish_pose(200 + i, p, frame="world" if i < 10 else "base_link")
        time.sleep(0.3)
        markers.publish(data="stop")
        wait_for(lambda: any("frames ['base_link', 'world']" in s for s in statuses), what="the two frames refused")
    finally:
        poses.close()
        markers.close()
        status.close()


def test_garbled_samples_on_the_demo_topics_are_dropped_with_a_warning(cell, caplog):
    # Short or garbled CDR is bad input, not a bug: one warning naming the payload, no traceback, and the
    # bridge goes on recording.
    stack, _client, bridge, _sdk, _port = cell
    session = open_session(zenoh_config(connect=[stack.endpoint]))
    try:
        with caplog.at_level("WARNING", logger="robocell"):
            for role in ("demo_pose", "demo_marker"):
                session.put(bridge.endpoints[role].key(0), b"\x00\x01garbage")
            wait_for(lambda: sum("not a CDR" in r.getMessage() for r in caplog.records) >= 2, what="two warnings")
        dropped = [r for r in caplog.records if "not a CDR" in r.getMessage()]
        assert {r.levelname for r in dropped} == {"WARNING"} and all(r.exc_info is None for r in dropped)
        assert not [r for r in caplog.records if "internal error" in r.getMessage()]
    finally:
        session.close()


def test_a_malformed_request_is_answered_and_the_service_keeps_serving(cell):
    stack, _client, bridge, _sdk, _port = cell
    from robocell.services.ros2_bridge import attachment, parse_attachment

    session = open_session(zenoh_config(connect=[stack.endpoint]))
    try:
        key = bridge.endpoints["plan_recovery"].key(0)
        gid = bytes(range(16))
        replies = list(
            session.get(key, payload=b"\x00\x01garbage", attachment=attachment(7, time.time_ns(), gid), timeout=10)
        )
        assert len(replies) == 1 and replies[0].ok is not None
        sequence, _stamp, reply_gid = parse_attachment(replies[0].ok.attachment.to_bytes())
        assert (sequence, reply_gid) == (7, gid)  # the reply carries the request's sequence number and GID
        response = ros2_types.deserialize(replies[0].ok.payload.to_bytes(), f"{PLAN_RECOVERY}_Response")
        assert not response.ok and response.error_code == "invalid_input" and "payload" in response.message
    finally:
        session.close()


def test_joint_trajectory_for_a_named_robot_reaches_the_caller_and_a_subscriber(cell):
    _stack, client, _bridge, sdk, port = cell
    received, got = [], threading.Event()
    subscriber = sdk.ROS2Subscriber(
        "/robocell/recovery_joint_trajectory",
        JOINT_TRAJECTORY,
        lambda m: (received.append(m), got.set()),
        router_port=port,
    )
    caller = sdk.ROS2ServiceClient("/robocell/plan_recovery", PLAN_RECOVERY, router_port=port, timeout=30.0)
    try:
        time.sleep(0.5)
        via = [via_point(sdk, 0.8, (0.2, 0.12, 0.22))]
        response = caller.call(
            **{**DEFAULTS, "skill": SKILL, "via_points": via, "n_points": 25, "robot": "kinova_gen3_lite"}
        )
        assert response.ok, response.message
        expected = kinova_trajectory(client)
        trajectory = response.joint_trajectory
        assert list(trajectory.joint_names) == expected.joint_names
        np.testing.assert_allclose([p.positions for p in trajectory.points], expected.positions, atol=1e-9)
        np.testing.assert_allclose([p.velocities for p in trajectory.points], expected.velocities, atol=1e-9)
        stamps = [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in trajectory.points]
        np.testing.assert_allclose(stamps, expected.times, atol=1e-8)
        # stamped zero: a trajectory controller starts it on receipt, not part-way through
        assert (trajectory.header.stamp.sec, trajectory.header.stamp.nanosec) == (0, 0)
        assert got.wait(10.0) and len(received[0].points) == len(expected.times)
        unknown = caller.call(**{**DEFAULTS, "skill": SKILL, "via_points": via, "n_points": 25, "robot": "r2d2"})
        assert not unknown.ok and "r2d2" in unknown.message
    finally:
        subscriber.close()
        caller.close()


def test_a_skill_that_is_not_3d_is_refused_not_answered_as_a_cartesian_path(cell):
    _stack, client, _bridge, sdk, port = cell
    for i in range(4):  # six joint angles, rad, as a JointState import gives
        demo = synthetic_demonstration(i, "joints6", n=30)
        positions = np.hstack([demo.positions, 0.5 * np.asarray(demo.positions)])
        client.put_demo(Demonstration(skill="joints6", demo_id=demo.demo_id, times=demo.times, positions=positions))
    client.train(TrainRequest(skill="joints6", n_components=2, fit_hyperparameters=False, n_points=40))
    caller = sdk.ROS2ServiceClient("/robocell/plan_recovery", PLAN_RECOVERY, router_port=port, timeout=20.0)
    try:
        answer = caller.call(**{**DEFAULTS, "skill": "joints6", "via_points": [], "learned_path": True, "n_points": 20})
        assert not answer.ok and answer.error_code == "invalid_input" and "6-D" in answer.message
        assert len(answer.path.poses) == 0
        # Three joints are 3-D too: the demonstrations' space (a JointState import's metadata) tells them apart.
        for i in range(4):
            demo = synthetic_demonstration(i, "joints3", n=30)
            metadata = {"space": "joint", "joints": "j1,j2,j3"}
            client.put_demo(demo.model_copy(update={"skill": "joints3", "metadata": metadata}))
        client.train(TrainRequest(skill="joints3", n_components=2, fit_hyperparameters=False, n_points=40))
        answer = caller.call(**{**DEFAULTS, "skill": "joints3", "via_points": [], "learned_path": True, "n_points": 20})
        assert not answer.ok and answer.error_code == "invalid_input" and "joint positions" in answer.message
        fine = caller.call(**{**DEFAULTS, "skill": SKILL, "via_points": [], "learned_path": True, "n_points": 20})
        assert fine.ok  # and the bridge goes on serving
    finally:
        caller.close()


def test_via_points_with_covariance_and_orientation_reach_the_recovery_service(cell):
    # A ROS caller gives what robocell's RecoveryRequest takes: a via-point's covariance and orientation.
    # The bridge used to send positions only, so the path ignored the rest.
    _stack, client, _bridge, sdk, port = cell
    for i in range(4):
        client.put_demo(turning_demonstration(i, "turn"))
    client.train(TrainRequest(skill="turn", n_components=2, fit_hyperparameters=False, n_points=40))
    turned = [0.0, 0.0, np.sin(0.45), np.cos(0.45)]  # 0.9 rad about z, beyond what the demos show
    covariance = np.diag([1e-4, 4e-4, 1e-4])
    caller = sdk.ROS2ServiceClient("/robocell/plan_recovery", PLAN_RECOVERY, router_port=port, timeout=30.0)
    try:
        via = [
            via_point(sdk, 0.6, (0.15, 0.12, 0.22), covariance),
            via_point(sdk, 1.2, (0.25, 0.05, 0.23), covariance, [turned], 1e-4 * np.eye(3)),
        ]
        response = caller.call(**{**DEFAULTS, "skill": "turn", "via_points": via, "n_points": 25})
        assert response.ok, response.message
        expected = client.recover(
            RecoveryRequest(
                skill="turn",
                via_points=[
                    {"t": 0.6, "position": [0.15, 0.12, 0.22], "covariance": covariance.tolist()},
                    {
                        "t": 1.2,
                        "position": [0.25, 0.05, 0.23],
                        "covariance": covariance.tolist(),
                        "orientation": turned,
                        "orientation_covariance": (1e-4 * np.eye(3)).tolist(),
                    },
                ],
                n_points=25,
            )
        )
        poses = response.path.poses
        np.testing.assert_allclose(
            [[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in poses], expected.mean_array(), atol=1e-9
        )
        np.testing.assert_allclose(response.covariance.reshape(25, 3, 3), expected.covariance_array(), atol=1e-12)
        q = np.array(
            [[p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w] for p in poses]
        )
        np.testing.assert_allclose(q, expected.orientations_array(), atol=1e-9)
        near = int(np.argmin(np.abs(np.asarray(response.times) - 1.2)))
        assert abs(2 * np.arctan2(q[near, 2], q[near, 3]) - 0.9) < 0.1  # the path turns as the via-point asks
        # malformed optional fields are refused by name, and the bridge goes on serving
        eight = [via_point(sdk, 0.6, (0.1, 0.1, 0.2), [1e-4] * 8)]
        bad = caller.call(**{**DEFAULTS, "skill": "turn", "n_points": 25, "via_points": eight})
        assert not bad.ok and bad.error_code == "invalid_via_point" and "via_points[0].covariance" in bad.message
        doubled = [via[0], via_point(sdk, 1.2, (0.2, 0.1, 0.2), covariance, [turned, turned])]
        two = caller.call(**{**DEFAULTS, "skill": "turn", "n_points": 25, "via_points": doubled})
        assert not two.ok and "via_points[1].orientation" in two.message
        assert caller.call(**{**DEFAULTS, "skill": "turn", "n_points": 25, "via_points": via}).ok
    finally:
        caller.close()


def test_the_robot_base_reaches_the_joint_trajectory(cell):
    # PlanRecovery's robot_base is RecoveryRequest's: inverse kinematics in the base's frame. It had none.
    _stack, client, _bridge, sdk, port = cell
    caller = sdk.ROS2ServiceClient("/robocell/plan_recovery", PLAN_RECOVERY, router_port=port, timeout=30.0)
    try:
        via = [via_point(sdk, 0.8, (0.2, 0.12, 0.22))]
        ask = {**DEFAULTS, "skill": SKILL, "via_points": via, "n_points": 25, "robot": "kinova_gen3_lite"}
        base = [0.03, -0.02, 0.01]
        moved = caller.call(**{**ask, "robot_base": np.asarray(base)})
        assert moved.ok, moved.message
        expected = kinova_trajectory(client, robot_base=base)
        positions = [p.positions for p in moved.joint_trajectory.points]
        np.testing.assert_allclose(positions, expected.positions, atol=1e-9)
        at_origin = caller.call(**ask)
        assert at_origin.ok and not np.allclose([p.positions for p in at_origin.joint_trajectory.points], positions)
        wrong = caller.call(**{**ask, "robot_base": np.ones(2)})
        assert not wrong.ok and wrong.error_code == "invalid_input" and "robot_base" in wrong.message
    finally:
        caller.close()
