"""The recovery service writes its RecoveryPath payload straight from the plan's arrays
(services.convert.recovery_path_payload): the same fields and the same values as the message's own JSON."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from robocell.lfd.errors import ModelError
from robocell.lfd.skill import Plan, learn_skill, plan
from robocell.schemas import JointTrajectory, RecoveryPath
from robocell.services.convert import demo_of, recovery_path_of, recovery_path_payload
from tests.helpers import rail_demonstrations

META = dict(skill="reaching", model_version=3, compute_time_ms=0.25, request_id="r-1", via_time_tolerance_s=0.4)


@pytest.fixture(scope="module")
def turning_plan() -> Plan:
    """A 30-point MP-GPR plan through two via-points of a skill with orientations (RAIL reaching)."""
    demos = [demo_of(d) for d in rail_demonstrations(limit=3, orientations=True)]
    skill, _ = learn_skill(demos, n_components=2, n_points=40, optimise_hyperparameters=False)
    query = np.linspace(0.0, skill.duration, 30)
    prior = plan(skill, "gmr", query).mean
    return plan(skill, "mpgpr", query, query[[5, 20]], prior[[5, 20]] + 0.01)


def test_the_payload_is_the_messages_own_json(turning_plan):
    trajectory = JointTrajectory(
        robot="arm", joint_names=["a", "b"], times=[0.0, 1.0], positions=[[0, 1], [1, 2]], velocities=[[0, 0], [0, 0]]
    )
    for extra in ({}, {"joint_trajectory": trajectory}):
        encoded = recovery_path_payload(turning_plan, **META, **extra)
        message = recovery_path_of(turning_plan, **META, **extra)
        assert encoded.schema is RecoveryPath
        assert json.loads(encoded.payload) == json.loads(message.to_payload())
        assert RecoveryPath.from_payload(encoded.payload) == RecoveryPath.from_payload(message.to_payload())
    assert turning_plan.orientations is not None and json.loads(encoded.payload)["orientations"] is not None


@settings(max_examples=30, deadline=None)
@given(
    arrays(
        np.float64,
        (4, 2),
        elements=st.floats(allow_nan=False, allow_infinity=False, width=64) | st.sampled_from([5e-324, -0.0, 1e308]),
    )
)
def test_every_float_reads_back_to_the_same_double(turning_plan, values):
    path = replace(
        turning_plan,
        times=np.arange(4.0),
        mean=values,
        covariance=np.zeros((4, 2, 2)),
        orientations=None,
        orientation_covariance=None,
    )
    decoded = json.loads(recovery_path_payload(path, **META).payload)
    assert decoded["mean"] == values.tolist()  # == on floats: the very same doubles


def test_a_non_finite_plan_is_refused_naming_the_array(turning_plan):
    covariance = turning_plan.covariance.copy()
    covariance[3, 0, 0] = np.nan
    with pytest.raises(ModelError) as caught:
        recovery_path_payload(replace(turning_plan, covariance=covariance), **META)
    assert caught.value.field == "covariance" and caught.value.value == 1


@pytest.mark.parametrize("name", ["mean", "covariance", "orientations"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_non_finite_plan_is_refused_naming_the_array_in_either_encoding(turning_plan, name, bad):
    values = getattr(turning_plan, name).copy()
    values.reshape(-1)[[1, -1]] = bad
    for encoding in ("json", "packed"):
        with pytest.raises(ModelError) as caught:
            recovery_path_payload(replace(turning_plan, **{name: values}), encoding, **META)
        assert caught.value.field == name and caught.value.value == 2
