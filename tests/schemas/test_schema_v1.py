"""Schema version 2 reads what version 1 wrote: the messages and the skill store directory in tests/data/schema_v1
were written by the code of schema version 1 (see generate.py there)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from robocell.schemas import ALL_MESSAGES, SCHEMA_VERSION, RecoveryRequest, SkillModel
from robocell.services.convert import demo_of, skill_of
from robocell.services.recovery import plan_recovery
from robocell.services.storage import SkillRepository

V1 = Path(__file__).resolve().parents[1] / "data" / "schema_v1"
MODEL_FILE = V1 / "store" / "models" / "reaching" / "v000001.json"


def v1_payloads() -> dict[str, bytes]:
    files = {p.stem: p.read_bytes() for p in (V1 / "messages").glob("*.json")}
    files["SkillModel"] = MODEL_FILE.read_bytes()  # the store's model file is the message's payload
    return files


#: Messages version 2 added: version 1 had none of them to write.
MESSAGES_NEW_IN_2 = {"SkillIndex", "SkillSummary", "JointTrajectory"}
V1_MESSAGES = sorted(set(ALL_MESSAGES) - MESSAGES_NEW_IN_2)


def test_the_fixture_is_version_1_and_covers_every_message():
    assert SCHEMA_VERSION == 2
    payloads = v1_payloads()
    assert set(payloads) == set(V1_MESSAGES)
    assert all(json.loads(data)["schema_version"] == 1 for data in payloads.values())


@pytest.mark.parametrize("name", V1_MESSAGES)
def test_every_version_1_message_is_read_with_its_values(name):
    data = v1_payloads()[name]
    message = ALL_MESSAGES[name].from_payload(data)
    written = json.loads(data)
    assert_kept(written, message.model_dump(mode="json"))


#: The fields version 2 added, with the value a version 1 message reads as.
NEW_IN_2 = {
    "orientation": None,  # ViaPoint
    "orientation_covariance": None,  # ViaPoint, RecoveryPath
    "orientations": None,  # RecoveryPath (Demonstration had them in version 1)
    "orientation_reference": None,  # SkillModel
    "has_orientations": False,  # DemoSummary
    "joint_trajectory": None,  # RecoveryPath
    "robot": None,  # RecoveryRequest
    "robot_base": None,  # RecoveryRequest
    "initial_joints": None,  # RecoveryRequest
    "learned_path": False,  # RecoveryRequest (version 1 read an empty via-point list as the learned path)
    "skill_cell": None,  # RecoveryRequest
    "reply_encoding": "json",  # RecoveryRequest
    "via_time_tolerance_s": None,  # RecoveryPath
    "already_trained": False,  # TrainReply
}
NEW_IN_2_TRAIN_REQUEST = {"orientation": True, "request_id": None}


def assert_kept(written, read, where="message"):
    """``read`` has every value of ``written``; what it adds are the fields version 2 added, at their defaults."""
    if isinstance(written, dict):
        for key, value in written.items():
            assert_kept(value, read[key], f"{where}.{key}")
        new = NEW_IN_2_TRAIN_REQUEST if "fit_hyperparameters" in read else NEW_IN_2  # a TrainRequest, or not
        for key in set(read) - set(written):
            assert key in new and read[key] == new[key], f"{where}.{key} = {read[key]!r}"
    elif isinstance(written, list):
        assert len(read) == len(written), where
        for i, (a, b) in enumerate(zip(written, read)):
            assert_kept(a, b, f"{where}[{i}]")
    else:
        assert read == written, where


def test_a_version_1_store_directory_is_read_and_its_model_plans(tmp_path):
    store = tmp_path / "store"
    shutil.copytree(V1 / "store", store)
    repository = SkillRepository(store)
    assert (repository.report.demos, repository.report.models, repository.report.quarantined) == (3, 1, [])
    summaries = {s.demo_id: s for s in repository.demo_summaries("reaching")}
    assert [s.has_orientations for s in summaries.values()] == [True, False, False]
    demo = repository.demo("reaching", "p01_d01")
    # A full listing sends a version 1 record parsed (what it lacks at its defaults), not as stored.
    assert repository.demo_reply("reaching", "p01_d01") == demo
    assert np.asarray(demo.orientations).shape == (len(demo.times), 4)
    assert demo_of(demo).orientations is not None
    model = repository.model("reaching")
    assert isinstance(model, SkillModel) and model.orientation_reference is None
    request = RecoveryRequest.from_payload((V1 / "messages" / "RecoveryRequest.json").read_bytes())
    path = plan_recovery(request, model, skill_of(model))
    assert len(path.times) == request.n_points and path.orientations is None
    via = request.via_points[0]
    assert np.interp(via.t, path.times, path.mean_array()[:, 0]) == pytest.approx(via.position[0], abs=5e-3)


@pytest.mark.parametrize("version", ['"2"', "true", "2.0", "null"])
def test_a_schema_version_that_is_no_json_integer_is_refused_by_name(version):
    # pydantic's lax mode would read "2" and true as versions: a peer writing them has another format in mind.
    from robocell.schemas.errors import SchemaVersionError

    payload = f'{{"schema_version": {version}, "skill": "a", "learned_path": true}}'.encode()
    with pytest.raises(SchemaVersionError) as caught:
        RecoveryRequest.from_payload(payload)
    assert caught.value.field == "schema_version"
