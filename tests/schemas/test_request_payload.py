"""A RecoveryRequest travels without its null fields (RecoveryRequest.to_payload) and reads back the same."""

from __future__ import annotations

import json
import types
from typing import Union, get_args, get_origin

from hypothesis import given, settings
from hypothesis import strategies as st

from robocell.schemas import RecoveryRequest, ViaPoint


def accepts_none(annotation) -> bool:
    return get_origin(annotation) in (Union, types.UnionType) and type(None) in get_args(annotation)


def test_every_field_that_may_be_null_defaults_to_null():
    """What leaving the null fields out relies on: an absent field reads as null."""
    for cls in (RecoveryRequest, ViaPoint):
        for name, info in cls.model_fields.items():
            if accepts_none(info.annotation):
                assert not info.is_required() and info.default is None, (cls.__name__, name)


COORDINATES = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3)
VIA = st.builds(
    lambda t, position, covariance, orientation: ViaPoint(
        t=t,
        position=position if position is not None or orientation else [0.0, 0.0, 0.0],
        covariance=[[1e-4, 0, 0], [0, 1e-4, 0], [0, 0, 1e-4]] if covariance and position is not None else None,
        orientation=[0.0, 0.0, 0.0, 1.0] if orientation else None,
    ),
    st.floats(0.0, 5.0),
    st.none() | COORDINATES,
    st.booleans(),
    st.booleans(),
)


@settings(max_examples=30, deadline=None)
@given(
    st.lists(VIA, min_size=1, max_size=4, unique_by=lambda v: v.t),
    st.none() | st.integers(1, 5),
    st.none() | st.text("abc", max_size=5),
    st.none() | COORDINATES,
    st.sampled_from(["json", "packed"]),
)
def test_a_request_reads_back_the_same_without_its_null_fields(via, version, request_id, base, encoding):
    request = RecoveryRequest(
        skill="reach",
        via_points=via,
        model_version=version,
        request_id=request_id,
        robot=None if base is None else "kinova_gen3_lite",
        robot_base=base,
        reply_encoding=encoding,
    )
    payload = request.to_payload()
    assert b"null" not in payload
    assert json.loads(payload)["schema_version"] == request.schema_version
    assert RecoveryRequest.from_payload(payload) == request
    assert RecoveryRequest.from_payload(request.model_dump_json()) == request  # the full form reads the same
