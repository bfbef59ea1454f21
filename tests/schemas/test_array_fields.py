"""RecoveryPath's array fields (schemas.base.AsArray): held as read-only float64 numpy arrays whichever way
the message came (JSON, packed, Python lists, numpy), checked as the field's list type checks them (the
list type is the reference: pydantic's TypeAdapter of it), with errors naming the field and the element."""

from __future__ import annotations

import json
from typing import Annotated

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import TypeAdapter, ValidationError

from robocell.lfd.errors import InputError
from robocell.schemas import RecoveryPath
from robocell.schemas.base import AsArray
from robocell.schemas.packed import pack
from tests.schemas.test_packed import json_payload, path_fields


def lists_of(fields: dict) -> dict:
    return {k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in fields.items()}


def test_every_way_in_gives_the_same_read_only_arrays():
    fields = path_fields()
    ways = {
        "json": RecoveryPath.from_payload(json_payload(fields)),
        "packed": RecoveryPath.from_payload(pack(RecoveryPath, fields)),
        "lists": RecoveryPath(**lists_of(fields)),
        "numpy": RecoveryPath(**fields),
        "from_data": RecoveryPath.from_data(fields),
    }
    for way, path in ways.items():
        for name in RecoveryPath.array_fields:
            array = getattr(path, name)
            assert isinstance(array, np.ndarray) and array.dtype == np.float64, (way, name)
            assert not array.flags.writeable, (way, name)
            np.testing.assert_array_equal(array, fields[name])
        assert path == ways["json"], way
        assert path.mean_array() is path.mean and path.times_array() is path.times
    assert ways["json"].model_dump() == lists_of(fields) | {"joint_trajectory": None}
    assert json.loads(ways["packed"].to_payload()) == json.loads(ways["json"].to_payload())


def test_a_numpy_argument_is_copied_not_frozen_in_place():
    fields = path_fields()
    path = RecoveryPath(**fields)
    fields["mean"][0, 0] = 99.0  # the caller's array stays writable, the message keeps its values
    assert path.mean[0, 0] != 99.0


def test_messages_differing_in_one_element_are_not_equal():
    fields = path_fields()
    changed = fields["covariance"].copy()
    changed[3, 1, 1] += 1e-9
    assert RecoveryPath(**fields) != RecoveryPath(**fields | {"covariance": changed})
    assert RecoveryPath(**fields) != RecoveryPath(**fields | {"orientations": None, "orientation_covariance": None})


@pytest.mark.parametrize(
    ("value", "field"),
    [
        (np.zeros((6, 3, 1)), "mean"),  # rank
        (np.zeros((6, 17)), "mean"),  # longer than MAX_DIM
        (np.zeros((6, 0)), "mean"),  # empty rows
        (np.array([[0.0, 1.0, 2.0]] * 5 + [[0.0, np.inf, 2.0]]), "mean[5][1]"),
        (np.array([["a", "b", "c"]] * 6), "mean"),  # not numbers
    ],
)
def test_a_bad_numpy_array_is_refused_naming_the_field_or_element(value, field):
    with pytest.raises(InputError) as caught:
        RecoveryPath.from_data(path_fields() | {"mean": value})
    assert caught.value.field == field, caught.value.message


@pytest.mark.parametrize(
    ("mean", "field"),
    [
        ([[0.0, 1.0, 2.0]] * 5 + [[0.0, 1.0]], "mean[5]"),  # ragged: the first short row
        ([[0.0, 1.0, 2.0]] * 5 + [[0.0, "x", 2.0]], "mean[5][1]"),  # not a number: pydantic's error
        ([[0.0, 1.0, 2.0]] * 5 + [[0.0, None, 2.0]], "mean[5][1]"),
        ([[0.0, 1.0, 2.0]] * 5 + [[0.0, [1.0], 2.0]], "mean[5][1]"),
        ([[0.0] * 17] * 6, "mean[0]"),  # longer than MAX_DIM
        ([[0.0, 1.0, 2.0]] * 5 + [{"x": 1}], "mean[5]"),
    ],
)
def test_a_bad_json_array_is_refused_naming_the_element(mean, field):
    payload = json.dumps(lists_of(path_fields()) | {"mean": mean}).encode()
    with pytest.raises(InputError) as caught:
        RecoveryPath.from_payload(payload)
    assert caught.value.field == field, caught.value.message


def test_non_finite_json_numbers_are_malformed_or_refused_naming_the_element():
    text = json.dumps(lists_of(path_fields()))
    for bad in ("NaN", "Infinity", "-Infinity", "1e999"):
        payload = text.replace('"times": [', f'"times": [{bad}, ', 1).encode()
        with pytest.raises(InputError) as caught:
            RecoveryPath.from_payload(payload)
        assert caught.value.code == "malformed_json" or caught.value.field == "times[0]", caught.value.message


ODD = st.sampled_from([np.nan, np.inf, -np.inf, True, 0, 7, "1.5", "x", None, [], [1.0]])
#: Six rows of one width, most elements plain floats, some odd ones (those pydantic's lax floats take
#: and those it refuses), now and then a row of another width.
ROWS = st.integers(1, 4).flatmap(
    lambda width: st.tuples(
        st.lists(
            st.lists(st.floats(-1e3, 1e3) | st.floats(-1e3, 1e3) | ODD, min_size=width, max_size=width),
            min_size=6,
            max_size=6,
        ),
        st.none() | st.none() | st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=5),
    ).map(lambda rows_odd: rows_odd[0] if rows_odd[1] is None else [*rows_odd[0][:2], rows_odd[1], *rows_odd[0][3:]])
)


@settings(max_examples=50, deadline=None)
@given(ROWS, st.booleans())
def test_json_and_lists_are_checked_as_the_list_type_checks_them(rows, as_json):
    """Whatever pydantic's list type of ``mean`` accepts, the message accepts with those very values
    (when rectangular); whatever it refuses, the message refuses naming an element of ``mean``."""
    info = RecoveryPath.model_fields["mean"]
    constraints = tuple(m for m in info.metadata if not isinstance(m, AsArray))
    reference = TypeAdapter(Annotated[(info.annotation, *constraints)])
    width = len(rows[0])
    fields = lists_of(path_fields()) | {"mean": rows, "covariance": np.tile(np.eye(width), (6, 1, 1)).tolist()}
    try:
        expected = reference.validate_python(rows, strict=False)
        expected_ok = all(np.isfinite(v) for row in expected for v in row) and len(set(map(len, expected))) == 1
    except ValidationError:
        expected_ok = False
    try:
        if as_json:
            path = RecoveryPath.from_payload(json.dumps(fields, allow_nan=True).encode())
        else:
            path = RecoveryPath.from_data(fields)
    except InputError as exc:
        assert not expected_ok, exc.message
        assert exc.field.startswith("mean") or exc.code == "malformed_json", exc.field
        return
    assert expected_ok
    np.testing.assert_array_equal(path.mean, np.array(expected, dtype=float))


def test_the_largest_finite_doubles_are_kept_and_their_neighbours_named():
    fields = path_fields()
    mean = fields["mean"].copy()
    mean[:, 0] = [1.7e308, -1.7e308, 5e-324, -0.0, 1e308, -1e308]
    for way in (pack, lambda cls, f: json_payload(f)):
        np.testing.assert_array_equal(RecoveryPath.from_payload(way(RecoveryPath, fields | {"mean": mean})).mean, mean)
    mean[4, 2] = -np.inf
    with pytest.raises(InputError) as caught:
        RecoveryPath.from_payload(pack(RecoveryPath, fields | {"mean": mean}))
    assert (caught.value.field, caught.value.value) == ("mean[4][2]", -np.inf)
