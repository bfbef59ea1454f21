"""Full poses over real Zenoh: demonstrations with orientations stored, a model with an orientation part learned,
recovery through via-poses answered with orientations; bad via-orientations get an error naming the field and
the services keep serving."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from robocell.lfd.orientation import geodesic_distance
from robocell.schemas import Demonstration, RecoveryRequest, TrainRequest, ViaPoint
from robocell.schemas.errors import ServiceError
from tests.helpers import running_stack

SKILL = "turn"


def turning_demonstration(index: int, n: int = 30) -> Demonstration:
    t = np.linspace(0.0, 2.0 + 0.1 * index, n)
    s = t / t[-1]
    positions = np.column_stack([0.3 * s, 0.05 * index * np.sin(np.pi * s), 0.1 + 0.02 * s])
    turn = np.array([0.2 - 0.08 * index, 0.1 * (index % 2), 0.6 + 0.1 * index])
    orientations = Rotation.from_rotvec(np.column_stack([np.sin(np.pi * s), s, s]) * turn).as_quat()
    orientations[::7] *= -1.0  # sign flips, as recordings have them
    return Demonstration(
        skill=SKILL, demo_id=f"d{index}", times=t, positions=positions, orientations=orientations, source="test"
    )


@pytest.fixture(scope="module")
def pose_stack(tmp_path_factory):
    with running_stack(tmp_path_factory.mktemp("pose"), processes=False) as (stack, client):
        for i in range(4):
            client.put_demo(turning_demonstration(i))
        reply = client.train(
            TrainRequest(skill=SKILL, n_components=2, n_points=30, fit_hyperparameters=False), timeout=60
        )
        yield client, reply


def test_stored_orientations_train_an_orientation_model_and_recovery_passes_via_poses(pose_stack):
    client, reply = pose_stack
    assert all(s.has_orientations for s in client.list_demos(SKILL))
    model = client.get_model(SKILL, reply.version)
    assert model.orientation_reference is not None
    target = Rotation.from_rotvec([0.1, 0.2, 0.8]).as_quat().tolist()
    request = RecoveryRequest(
        skill=SKILL,
        n_points=50,
        via_points=[
            ViaPoint(t=0.6, position=[0.1, 0.02, 0.11]),
            ViaPoint(t=1.2, orientation=target, orientation_covariance=(1e-6 * np.eye(3)).tolist()),
        ],
    )
    path = client.recover(request)
    orientations = path.orientations_array()
    assert orientations.shape == (50, 4) and np.asarray(path.orientation_covariance).shape == (50, 3, 3)
    np.testing.assert_allclose(np.linalg.norm(orientations, axis=1), 1.0, atol=1e-9)
    at = client.recover(request.model_copy(update={"query_times": [1.2]}))
    assert np.degrees(geodesic_distance(at.orientations_array()[0], target)) < 0.5


@pytest.mark.parametrize(
    ("via", "field"),
    [
        ({"t": 1.0, "orientation": [0.0, 0.0, 0.0, 0.0]}, "via_points[0].orientation[0]"),
        ({"t": 1.0, "orientation": [0.0, 0.0, 0.0, 2.0]}, "via_points[0].orientation[0]"),
        (
            {"t": 1.0, "orientation": [0, 0, 0, 1.0], "orientation_covariance": [[1, 2, 0], [0, 1, 0], [0, 0, 1]]},
            "via_points[0].orientation_covariance",
        ),
        ({"t": 1.0, "orientation_covariance": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}, "via_points[0].position"),
    ],
)
def test_bad_via_orientations_are_refused_by_field_and_the_service_keeps_serving(pose_stack, via, field):
    client, _reply = pose_stack
    import json

    replies = list(client.session.get(client.keys.recovery, payload=json.dumps({"skill": SKILL, "via_points": [via]})))
    assert len(replies) == 1 and replies[0].err is not None
    from robocell.schemas import ErrorReply

    error = ErrorReply.from_payload(replies[0].err.payload.to_bytes())
    assert error.field == field, error
    assert client.recover(RecoveryRequest(skill=SKILL, n_points=10, learned_path=True)).orientations is not None


def test_a_via_orientation_for_a_positions_only_skill_is_refused(pose_stack):
    client, _reply = pose_stack
    positions_only = TrainRequest(
        skill=SKILL, n_components=2, n_points=30, fit_hyperparameters=False, orientation=False
    )
    version = client.train(positions_only, timeout=60).version
    request = RecoveryRequest(
        skill=SKILL, model_version=version, via_points=[ViaPoint(t=1.0, orientation=[0, 0, 0, 1])]
    )
    with pytest.raises(ServiceError) as caught:
        client.recover(request)
    assert caught.value.field == "via_points[0].orientation"  # the request's via-point, not lfd's count
    assert (
        client.recover(RecoveryRequest(skill=SKILL, model_version=version, n_points=10, learned_path=True)).orientations
        is None
    )


def test_import_keeps_orientations_and_says_when_a_source_has_none(tmp_path):
    from robocell.data import RAIL_P01_DIR
    from robocell.services.importer import demonstrations_from_path, orientation_note

    rail = demonstrations_from_path(RAIL_P01_DIR / "writing", "writing")
    assert all(np.asarray(d.orientations).shape == (len(d.times), 4) for d in rail)
    assert orientation_note(rail, RAIL_P01_DIR / "writing") == "orientations kept"
    (tmp_path / "a.csv").write_text("t,x,y,z\n0,0,0,0\n1,1,1,1\n")
    plain = demonstrations_from_path(tmp_path, "plain")
    assert plain[0].orientations is None
    assert orientation_note(plain, tmp_path) == f"{tmp_path} has no orientations: positions only"


def arm_demonstration(arm, index: int, n: int = 30) -> Demonstration:
    """A demonstration the Gen3 lite can follow: tool poses of a joint-space curve from its home."""
    from robocell.lfd.kinematics import tool_pose

    s = np.linspace(0.0, 1.0, n)[:, None]
    joints = arm.home + s * np.array([0.3, -0.2, 0.25, 0.2, -0.3, 0.4]) * (1.0 + 0.1 * index)
    poses = [tool_pose(arm, q) for q in joints]
    return Demonstration(
        skill="reach_pose",
        demo_id=f"a{index}",
        times=np.linspace(0.0, 2.0 + 0.1 * index, n),
        positions=[p for p, _ in poses],
        orientations=[q for _, q in poses],
    )


def test_recovery_answers_with_a_joint_trajectory_for_a_named_robot(pose_stack):
    pytest.importorskip("pinocchio")
    from robocell.lfd.kinematics import tool_pose
    from robocell.services.robots import robot_arm

    client, _reply = pose_stack
    arm = robot_arm("kinova_gen3_lite")[0]
    for i in range(3):
        client.put_demo(arm_demonstration(arm, i))
    client.train(TrainRequest(skill="reach_pose", n_components=2, n_points=30, fit_hyperparameters=False), timeout=60)
    request = RecoveryRequest(skill="reach_pose", n_points=40, robot="kinova_gen3_lite", learned_path=True)
    path = client.recover(request)
    trajectory = path.joint_trajectory
    assert trajectory.joint_names == list(arm.joint_names) and len(trajectory.times) == 40
    joints = np.asarray(trajectory.positions)
    assert np.all(joints >= arm.lower) and np.all(joints <= arm.upper)
    reached = [tool_pose(arm, q) for q in joints]
    assert max(np.linalg.norm(p - m) for (p, _), m in zip(reached, path.mean_array())) < 5e-4
    assert max(float(geodesic_distance(q, o)) for (_, q), o in zip(reached, path.orientations_array())) < 2e-3
    assert np.all(np.abs(np.asarray(trajectory.velocities)) <= arm.velocity_limits * (1 + 1e-6))
    for changes, code, field in [
        ({"robot": "ur5"}, "invalid_input", "robot"),
        ({"robot_base": [3.0, 0.0, 0.0]}, "unreachable", "path[0]"),
        ({"initial_joints": [0.0, 0.0]}, "invalid_input", "initial_joints"),
    ]:
        with pytest.raises(ServiceError) as caught:
            client.recover(request.model_copy(update=changes))
        assert (caught.value.code, caught.value.field) == (code, field)
    assert client.recover(request).joint_trajectory is not None  # still serving


def test_the_robot_models_load_once_ahead_of_the_first_request():
    pytest.importorskip("pinocchio")
    from robocell.services.robots import ROBOT_MODELS, load_robot_models, robot_arm

    assert load_robot_models() == list(ROBOT_MODELS)
    first = robot_arm("kinova_gen3_lite")
    assert load_robot_models() == list(ROBOT_MODELS) and robot_arm("kinova_gen3_lite") is first


def test_a_packed_reply_carries_the_same_path_as_json_and_a_plain_get_reads_it(pose_stack):
    """reply_encoding "packed" over real Zenoh: the same path as the JSON reply (compute time aside), sent
    with the octet-stream encoding naming the schema; a bad request still gets its ErrorReply."""
    from robocell.schemas import RecoveryPath
    from robocell.schemas.packed import is_packed

    client, reply = pose_stack
    request = RecoveryRequest(
        skill=SKILL,
        n_points=40,
        via_points=[ViaPoint(t=0.6, position=[0.1, 0.02, 0.11])],
        model_version=reply.version,  # the version with orientations
    )
    as_json = client.recover(request)
    packed_request = request.model_copy(update={"reply_encoding": "packed"})
    packed = client.recover(packed_request)
    assert packed.model_copy(update={"compute_time_ms": 0.0}) == as_json.model_copy(update={"compute_time_ms": 0.0})
    assert packed.orientations is not None
    replies = list(client.session.get(client.keys.recovery, payload=packed_request.to_payload(), timeout=10))
    assert len(replies) == 1 and replies[0].ok is not None
    sample = replies[0].ok
    assert str(sample.encoding) == "application/octet-stream;robocell.RecoveryPath"
    assert is_packed(sample.payload.to_bytes())
    assert RecoveryPath.from_payload(sample.payload.to_bytes()).times.tolist() == as_json.times.tolist()
    with pytest.raises(ServiceError) as caught:
        client.recover(packed_request.model_copy(update={"skill": "missing"}))
    assert caught.value.code == "not_found"
