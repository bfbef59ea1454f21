"""Schemas: exported JSON Schema files agree with the models; validation names the field and value."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robocell.lfd.errors import InputError, ViaPointError
from robocell.schemas import (
    ALL_MESSAGES,
    METHOD_NAMES,
    AnomalyEvent,
    Demonstration,
    ErrorReply,
    MalformedPayloadError,
    PayloadTooLargeError,
    RecoveryPath,
    RecoveryRequest,
    SchemaVersionError,
    SkillModel,
    TrainRequest,
    ViaPoint,
    limits,
)
from robocell.schemas.export import JSON_DIR, export_json_schemas, json_schemas, stale_schema_files


def demo_payload(**changes) -> dict:
    data = {
        "schema_version": 1,
        "skill": "reach",
        "demo_id": "d1",
        "times": [0.0, 0.5, 1.0],
        "positions": [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0]],
    }
    data.update(changes)
    return data


def raw(data: dict) -> bytes:
    return json.dumps(data).encode()


# -- exported files ---------------------------------------------------------------------------------
def test_committed_json_schemas_match_the_models():
    assert stale_schema_files() == [], "run `python -m robocell.schemas.export` and commit schemas/json/"
    assert {p.stem for p in JSON_DIR.glob("*.json")} == set(ALL_MESSAGES)


def test_a_changed_or_missing_schema_file_is_detected(tmp_path):
    export_json_schemas(tmp_path)
    assert stale_schema_files(tmp_path) == []
    path = tmp_path / "RecoveryRequest.json"
    schema = json.loads(path.read_text())
    schema["properties"]["method"]["default"] = "kmp"
    path.write_text(json.dumps(schema))
    (tmp_path / "ErrorReply.json").unlink()
    (tmp_path / "Old.json").write_text("{}")
    assert sorted(stale_schema_files(tmp_path)) == ["ErrorReply.json", "Old.json", "RecoveryRequest.json"]


def test_every_schema_carries_the_version_and_forbids_unknown_fields():
    for name, text in json_schemas().items():
        schema = json.loads(text)
        assert "schema_version" in schema["properties"], name
        assert schema.get("additionalProperties") is False, name


# -- validation ----------------------------------------------------------------------------------
def test_demonstration_round_trips_exactly_and_accepts_numpy():
    times = np.linspace(0.0, 1.0, 7)
    positions = np.random.default_rng(0).normal(size=(7, 3))
    demo = Demonstration(skill="reach", demo_id="d1", times=times, positions=positions)
    back = Demonstration.from_payload(demo.to_payload())
    assert back == demo
    np.testing.assert_array_equal(back.positions_array(), positions)


@pytest.mark.parametrize(
    "changes, error, field",
    [
        ({"times": [0.0, 1.0, 1.0]}, InputError, "times[2]"),
        ({"times": [0.0, 1.0]}, InputError, "positions"),
        ({"positions": [[0.0, 0.0, 0.0], [0.1, 0.0], [0.2, 0.0, 0.0]]}, InputError, "positions[1]"),
        ({"skill": "no/slash"}, InputError, "skill"),
        ({"demo_id": ""}, InputError, "demo_id"),
        ({"schema_version": 3}, SchemaVersionError, "schema_version"),
        ({"orientations": [[0, 0, 0, 1]]}, InputError, "orientations"),
        ({"colour": "red"}, InputError, "colour"),
    ],
)
def test_bad_demonstrations_name_the_field(changes, error, field):
    with pytest.raises(error) as caught:
        Demonstration.from_payload(raw(demo_payload(**changes)))
    assert caught.value.field == field
    assert field.split("[")[0] in str(caught.value)


def test_an_error_counts_the_fields_in_error_not_the_members_a_union_tried():
    with pytest.raises(InputError) as one:
        TrainRequest.from_data({"skill": "x", "kernels": "bogus"})  # str or list[str]: two members refuse it
    assert one.value.field == "kernels" and "in all" not in str(one.value)
    with pytest.raises(InputError) as three:
        TrainRequest.from_data({"skill": "x y", "kernels": "bogus", "n_components": 0})
    assert three.value.field == "skill" and str(three.value).endswith("; problems in 3 fields in all")


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_non_finite_numbers_are_rejected_with_their_position(token):
    text = json.dumps(demo_payload()).replace("0.5", token)
    with pytest.raises(InputError) as caught:
        Demonstration.from_payload(text.encode())
    assert caught.value.field == "times[1]"
    assert not math.isfinite(caught.value.value)


def test_malformed_json_and_oversized_payloads():
    with pytest.raises(MalformedPayloadError) as caught:
        RecoveryRequest.from_payload(b'{"skill": ')
    assert caught.value.field == "payload"
    with pytest.raises(MalformedPayloadError):
        RecoveryRequest.from_payload(b"\xff\xfe not utf-8")
    with pytest.raises(MalformedPayloadError):
        RecoveryRequest.from_payload(None)
    with pytest.raises(PayloadTooLargeError) as caught:
        RecoveryRequest.from_payload(b" " * (limits.MAX_REQUEST_BYTES + 1))
    assert caught.value.value == limits.MAX_REQUEST_BYTES + 1


def test_size_bounds():
    via = [{"t": i * 0.01, "position": [0, 0, 0]} for i in range(limits.MAX_VIA_POINTS + 1)]
    with pytest.raises(InputError) as caught:
        RecoveryRequest.from_data({"skill": "reach", "via_points": via})
    assert caught.value.field == "via_points"
    assert RecoveryRequest.from_data({"skill": "reach", "via_points": via[:-1]})
    with pytest.raises(InputError) as caught:
        RecoveryRequest.from_data({"skill": "reach", "query_times": list(range(limits.MAX_QUERY_POINTS + 1))})
    assert caught.value.field == "query_times"
    with pytest.raises(InputError) as caught:
        ViaPoint.from_data({"t": 0.0, "position": [0.0] * (limits.MAX_DIM + 1)})
    assert caught.value.field == "position"
    with pytest.raises(InputError):
        Demonstration.from_data(demo_payload(metadata={f"k{i}": i for i in range(limits.MAX_METADATA_ENTRIES + 1)}))


def test_via_point_checks():
    with pytest.raises(ViaPointError) as caught:
        RecoveryRequest.from_data(
            {"skill": "r", "via_points": [{"t": 0.5, "position": [0, 0, 0]}, {"t": 0.5, "position": [1, 0, 0]}]}
        )
    assert caught.value.field == "via_points[1].t"
    with pytest.raises(ViaPointError) as caught:
        RecoveryRequest.from_data(
            {"skill": "r", "via_points": [{"t": 0.5, "position": [0, 0, 0]}, {"t": 0.6, "position": [1, 0]}]}
        )
    assert caught.value.field == "via_points[1].position"
    asymmetric = [[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    with pytest.raises(ViaPointError) as caught:
        RecoveryRequest.from_data(
            {"skill": "r", "via_points": [{"t": 0.5, "position": [0, 0, 0], "covariance": asymmetric}]}
        )
    assert caught.value.field == "via_points[0].covariance"
    with pytest.raises(ViaPointError):
        ViaPoint.from_data({"t": 0.0, "position": [0, 0], "covariance": [[1.0, 0.0], [0.0, -1.0]]})
    with pytest.raises(ViaPointError):
        ViaPoint.from_data({"t": 0.0, "position": [0, 0, 0], "covariance": [[1.0, 0.0], [0.0, 1.0]]})
    with pytest.raises(InputError) as caught:
        RecoveryRequest.from_data({"skill": "r", "method": "spline"})
    assert caught.value.field == "method" and caught.value.value == "spline"
    mixed = RecoveryRequest.from_data(
        {
            "skill": "r",
            "via_points": [
                {"t": 0.1, "position": [0, 0, 0], "covariance": np.eye(3) * 1e-6},
                {"t": 0.2, "position": [0, 0, 0]},
            ],
        }
    )
    with pytest.raises(ViaPointError) as caught:
        mixed.via_arrays()
    assert caught.value.field == "via_points[1].covariance"


def test_via_arrays_shapes():
    request = RecoveryRequest(
        skill="r", via_points=[ViaPoint(t=0.1, position=[1, 2, 3]), ViaPoint(t=0.3, position=[4, 5, 6])]
    )
    times, positions, covariances = request.via_arrays()
    assert times.shape == (2,) and positions.shape == (2, 3) and covariances is None
    empty = RecoveryRequest(skill="r", learned_path=True).via_arrays()
    assert empty[0].shape == (0,) and empty[2] is None


def test_recovery_path_shapes():
    good = dict(
        skill="r",
        method="mpgpr",
        model_version=1,
        times=[0.0, 1.0],
        mean=np.zeros((2, 3)),
        covariance=np.tile(np.eye(3), (2, 1, 1)),
        compute_time_ms=0.1,
    )
    assert RecoveryPath.from_payload(RecoveryPath(**good).to_payload()).covariance_array().shape == (2, 3, 3)
    with pytest.raises(InputError) as caught:
        RecoveryPath.from_data({**good, "covariance": np.tile(np.eye(2), (2, 1, 1))})
    assert caught.value.field.startswith("covariance[0]")
    with pytest.raises(InputError) as caught:
        RecoveryPath.from_data({**good, "mean": np.zeros((3, 3))})
    assert caught.value.field == "mean"


def test_train_request_and_skill_model_checks():
    assert TrainRequest(skill="r").kernels == "matern52"
    with pytest.raises(InputError) as caught:
        TrainRequest.from_data({"skill": "r", "n_components": 2, "kernels": ["se", "se", "se"]})
    assert caught.value.field == "kernels"
    with pytest.raises(InputError) as caught:
        TrainRequest.from_data({"skill": "r", "kernels": "gaussian"})
    assert caught.value.field == "kernels"
    assert TrainRequest.from_data({"skill": "r", "kernels": "matern:2.5"}).kernels == "matern:2.5"
    model = dict(
        skill="r",
        version=1,
        created_unix=0.0,
        demo_ids=["a"],
        n_components=1,
        dim=3,
        kernels=["se"],
        lengthscales=[0.1],
        noise=[1e-6] * 3,
        time_range=(0.0, 1.0),
        n_points=100,
        parameters={"gmm": {"weights": [1.0]}},
    )
    assert SkillModel.from_payload(SkillModel(**model).to_payload()).parameters == model["parameters"]
    with pytest.raises(InputError) as caught:
        SkillModel.from_payload(
            raw({**model, "parameters": {"gmm": {"weights": [1.0, None]}}}).replace(b"null", b"NaN")
        )
    assert caught.value.field == "parameters.gmm.weights[1]"
    with pytest.raises(InputError) as caught:
        SkillModel.from_data({**model, "time_range": (1.0, 1.0)})
    assert caught.value.field == "time_range"
    deep: dict = {}
    node = deep
    for _ in range(limits.MAX_NESTING_DEPTH + 2):
        node["x"] = {}
        node = node["x"]
    with pytest.raises(InputError):
        SkillModel.from_data({**model, "parameters": deep})


def test_error_reply_of_exceptions():
    reply = ErrorReply.from_exception(ViaPointError("outside", field="via_points[2].t", value=9.0))
    assert (reply.code, reply.field, reply.value) == ("invalid_via_point", "via_points[2].t", "9.0")
    assert ErrorReply.from_exception(KeyError("x")).code == "internal_error"
    assert ErrorReply.from_payload(reply.to_payload()) == reply


def test_anomaly_event():
    event = AnomalyEvent(
        robot="arm1", skill="pick", t=1.2, stamp_unix=1.0, position=[0.1, 0.2, 0.3], contact_points=[[0.1, 0.2, 0.3]]
    )
    assert AnomalyEvent.from_payload(event.to_payload()) == event
    with pytest.raises(InputError):
        AnomalyEvent.from_data({**event.model_dump(), "t": -1.0})


def test_method_names_are_lfds():
    from robocell.lfd.skill import METHODS

    assert METHOD_NAMES == METHODS


def test_limits_table_lists_every_bound():
    rows = limits.limits_table()
    names = [row[0] for row in rows]
    assert len(names) == len(set(names))
    assert set(names) == {name for name in vars(limits) if name.isupper()}
    for name, value, description in rows:
        assert value == getattr(limits, name) and description, name


# -- generated input --------------------------------------------------------------------------------
finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


@st.composite
def demonstrations(draw):
    n = draw(st.integers(2, 30))
    dim = draw(st.integers(1, 4))
    steps = draw(st.lists(st.floats(1e-3, 10.0), min_size=n - 1, max_size=n - 1))
    times = draw(st.floats(0, 100)) + np.cumsum(np.concatenate([[0.0], steps]))
    positions = draw(st.lists(st.lists(finite, min_size=dim, max_size=dim), min_size=n, max_size=n))
    return Demonstration(
        skill="s",
        demo_id=draw(st.from_regex(r"[a-z0-9][a-z0-9_.\-]{0,20}", fullmatch=True)),
        times=times,
        positions=positions,
    )


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(demonstrations())
def test_generated_demonstrations_round_trip(demo):
    assert Demonstration.from_payload(demo.to_payload()) == demo


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=5), inner, max_size=4),
    max_leaves=20,
)


@settings(max_examples=150, deadline=None)
@given(st.one_of(st.binary(max_size=200), json_values.map(lambda v: json.dumps(v).encode())))
def test_generated_junk_raises_input_errors_only(payload):
    for cls in (RecoveryRequest, Demonstration, TrainRequest, SkillModel):
        try:
            cls.from_payload(payload)
        except InputError as exc:
            assert exc.field is not None
            assert ErrorReply.from_exception(exc).code != "internal_error"


def test_an_empty_via_point_list_is_refused_unless_the_learned_path_is_asked_for():
    with pytest.raises(ViaPointError) as caught:
        RecoveryRequest.from_data({"skill": "reach"})
    assert caught.value.field == "via_points" and "learned_path" in caught.value.message
    assert RecoveryRequest.from_data({"skill": "reach", "learned_path": True}).via_points == []
    with pytest.raises(ViaPointError) as caught:
        RecoveryRequest.from_data({"skill": "reach", "learned_path": True, "via_points": [{"t": 1, "position": [0]}]})
    assert caught.value.field == "learned_path"
    # Version 1 had no learned_path: its empty list asked for the learned path, and still reads so.
    assert RecoveryRequest.from_data({"skill": "reach", "schema_version": 1}).via_points == []
