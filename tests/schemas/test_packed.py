"""The packed encoding of a RecoveryPath (schemas.packed): the same message as its JSON, and every bad
payload refused with an error naming the field and the value, as the JSON decoder refuses it."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robocell.lfd.errors import InputError
from robocell.schemas import JointTrajectory, RecoveryPath
from robocell.schemas.errors import MalformedPayloadError, PayloadTooLargeError, SchemaVersionError
from robocell.schemas.packed import MAGIC, is_packed, pack, unpack


def path_fields(n: int = 6, dim: int = 3, orientations: bool = True, seed: int = 0) -> dict:
    """Every field of a valid RecoveryPath, arrays as numpy arrays."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    fields = dict(
        schema_version=2,
        skill="reaching",
        method="mpgpr",
        model_version=2,
        times=np.cumsum(rng.uniform(0.1, 0.5, n)),
        mean=rng.normal(size=(n, dim)),
        covariance=np.broadcast_to(np.eye(dim) * 1e-4, (n, dim, dim)).copy(),
        compute_time_ms=0.5,
        request_id="r-7",
        orientations=q / np.linalg.norm(q, axis=1, keepdims=True) if orientations else None,
        orientation_covariance=np.broadcast_to(np.eye(3) * 1e-3, (n, 3, 3)).copy() if orientations else None,
        joint_trajectory=None,
        via_time_tolerance_s=0.25,
    )
    return fields


def json_payload(fields: dict) -> bytes:
    return json.dumps({k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in fields.items()}).encode()


KEEP = object()


def packed_payload(fields: dict, layout=KEEP, tail: bytes = b"") -> bytes:
    """The packed payload of ``fields``; ``layout`` replaces the header's array list (bytes unchanged)."""
    payload = pack(RecoveryPath, fields)
    if layout is KEEP:
        return payload + tail
    size = int.from_bytes(payload[4:8], "little")
    header = json.loads(payload[8 : 8 + size])
    header["arrays"] = layout
    text = json.dumps(header).encode()
    text += b" " * (-(8 + len(text)) % 8)
    return MAGIC + len(text).to_bytes(4, "little") + text + payload[8 + size :] + tail


@pytest.mark.parametrize("orientations", [True, False])
def test_a_packed_path_is_the_same_message_as_its_json(orientations):
    fields = path_fields(orientations=orientations)
    packed, text = packed_payload(fields), json_payload(fields)
    assert is_packed(packed) and not is_packed(text)
    assert len(packed) < len(text)
    from_packed, from_json = RecoveryPath.from_payload(packed), RecoveryPath.from_payload(text)
    assert from_packed == from_json
    assert from_packed.to_payload() == from_json.to_payload()  # the very same doubles, as lists
    assert isinstance(from_packed.mean[0][0], float) and from_packed.mean_array().shape == (6, 3)


def test_a_nested_joint_trajectory_travels_in_the_header():
    trajectory = JointTrajectory(
        robot="arm", joint_names=["a", "b"], times=[0.0, 1.0], positions=[[0, 1], [1, 2]], velocities=[[0, 0], [0, 0]]
    )
    fields = path_fields() | {"joint_trajectory": trajectory}
    decoded = RecoveryPath.from_payload(pack(RecoveryPath, fields, default=lambda m: m.model_dump(mode="json")))
    assert decoded.joint_trajectory == trajectory


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"times": np.array([0.0, 0.2, 0.2, 0.3, 0.4, 0.5])}, "times[2]"),
        ({"mean": np.zeros((5, 3))}, "mean"),
        ({"covariance": np.zeros((6, 3, 2))}, "covariance[0][0]"),
        ({"covariance": np.zeros((5, 3, 3))}, "covariance"),
        ({"orientations": np.tile([0.0, 0.0, 0.0, 2.0], (6, 1))}, "orientations[0]"),
        ({"orientation_covariance": None}, "orientation_covariance"),
        ({"orientations": None}, "orientations"),
        ({"orientation_covariance": np.zeros((6, 2, 2))}, "orientation_covariance[0]"),
        ({"method": "teleport"}, "method"),
        ({"model_version": 0}, "model_version"),
        ({"skill": "bad skill"}, "skill"),
    ],
)
def test_a_bad_path_is_refused_naming_the_same_field_as_its_json(change, field):
    fields = path_fields() | change
    errors = []
    for payload in (json_payload(fields), packed_payload(fields)):
        with pytest.raises(InputError) as caught:
            RecoveryPath.from_payload(payload)
        errors.append(caught.value)
    assert [e.field for e in errors] == [field, field], [e.message for e in errors]
    assert type(errors[0]) is type(errors[1])


def test_a_packed_path_needs_its_required_arrays_and_a_known_schema_version():
    for name in ("times", "mean", "covariance"):
        with pytest.raises(InputError) as caught:
            RecoveryPath.from_payload(packed_payload(path_fields() | {name: None}))
        assert caught.value.field == name
    with pytest.raises(SchemaVersionError) as caught:
        RecoveryPath.from_payload(packed_payload(path_fields() | {"schema_version": 9}))
    assert caught.value.field == "schema_version" and caught.value.value == 9


def test_an_oversized_packed_payload_is_refused_before_decoding():
    with pytest.raises(PayloadTooLargeError):
        RecoveryPath.from_payload(MAGIC + b"\0" * RecoveryPath.max_payload_bytes)


@settings(max_examples=40, deadline=None)
@given(
    st.sampled_from(["times", "mean", "covariance", "orientations", "orientation_covariance"]),
    st.integers(0, 10_000),
    st.sampled_from([np.nan, np.inf, -np.inf]),
)
def test_a_non_finite_value_is_refused_naming_its_element(name, where, bad):
    fields = path_fields()
    array = fields[name].copy()
    index = np.unravel_index(where % array.size, array.shape)
    array[index] = bad
    with pytest.raises(InputError) as caught:
        RecoveryPath.from_payload(packed_payload(fields | {name: array}))
    assert caught.value.field == name + "".join(f"[{i}]" for i in index)
    assert caught.value.value is not None and not np.isfinite(caught.value.value)


@settings(max_examples=50, deadline=None)
@given(
    st.one_of(
        st.binary(max_size=64).map(lambda b: MAGIC + b),  # garbage after the magic
        st.integers(1, 400).map(lambda n: packed_payload(path_fields())[:-n]),  # truncated
        st.binary(min_size=1, max_size=16).map(lambda b: packed_payload(path_fields(), tail=b)),  # trailing bytes
        st.lists(
            st.tuples(
                st.sampled_from(["times", "mean", "covariance", "orientations", "nope", ""]),
                st.lists(st.integers(-2, 12), max_size=4),
            ),
            max_size=6,
        ).map(lambda layout: packed_payload(path_fields(), layout=[[n, s] for n, s in layout])),
        st.sampled_from([None, 3, "x", [["times"]], [["times", "6"]], [[1, [6]]], {"times": [6]}]).map(
            lambda layout: packed_payload(path_fields(), layout=layout)
        ),
    )
)
def test_a_corrupt_packed_payload_is_refused_naming_the_field(payload):
    with pytest.raises(InputError) as caught:
        RecoveryPath.from_payload(payload)
    error = caught.value
    assert error.field, error.message
    assert error.field.split("[")[0].split(".")[0] in {"payload", "arrays", *RecoveryPath.model_fields}, error.field
    assert error.code in ("invalid_input", "malformed_json"), error.code


def test_a_message_without_packed_arrays_cannot_be_unpacked():
    with pytest.raises(MalformedPayloadError):
        unpack(RecoveryPath, b"{}")
    with pytest.raises(NotImplementedError):
        JointTrajectory.check_arrays({})
