"""Orientation fields of the messages: unit quaternions, shapes, and errors naming the field and the value."""

from __future__ import annotations

import numpy as np
import pytest

from robocell.lfd.errors import InputError
from robocell.schemas import Demonstration, RecoveryPath, RecoveryRequest, ViaPoint


def demo(orientations):
    return {
        "skill": "s",
        "demo_id": "d",
        "times": [0.0, 1.0],
        "positions": [[0.0], [1.0]],
        "orientations": orientations,
    }


@pytest.mark.parametrize(
    ("orientations", "field"),
    [
        ([[0, 0, 0, 1], [0, 0, 0, 0]], "orientations[1]"),
        ([[0, 0, 0, 1], [0, 0, 0.5, 0.5]], "orientations[1]"),
        ([[0, 0, 0, 1]], "orientations"),
        ([[0, 0, 0, 1], [0, 0, 1]], "orientations[1]"),
    ],
)
def test_bad_demonstration_orientations_name_the_row(orientations, field):
    with pytest.raises(InputError) as caught:
        Demonstration.from_data(demo(orientations))
    assert caught.value.field == field, caught.value.message


def test_via_poses_split_into_position_and_orientation_arrays():
    request = RecoveryRequest(
        skill="s",
        via_points=[
            ViaPoint(t=0.5, position=[0.1, 0.2]),
            ViaPoint(t=1.0, orientation=[0, 0, 0, 1.0]),
            ViaPoint(t=1.5, position=[0.3, 0.4], orientation=[1.0, 0, 0, 0]),
        ],
    )
    times, positions, covariances = request.via_arrays()
    assert times.tolist() == [0.5, 1.5] and positions.shape == (2, 2) and covariances is None
    times, quaternions, covariances = request.orientation_arrays()
    assert times.tolist() == [1.0, 1.5] and quaternions.shape == (2, 4) and covariances is None
    with pytest.raises(InputError) as caught:
        RecoveryRequest(
            skill="s",
            via_points=[
                ViaPoint(t=0.5, orientation=[0, 0, 0, 1.0], orientation_covariance=np.eye(3).tolist()),
                ViaPoint(t=1.0, orientation=[0, 0, 0, 1.0]),
            ],
        ).orientation_arrays()
    assert caught.value.field == "via_points[1].orientation_covariance"
    with pytest.raises(InputError) as caught:
        ViaPoint.from_data({"t": 0.0})
    assert caught.value.field == "position"
    with pytest.raises(InputError) as caught:
        ViaPoint.from_data({"t": 0.0, "orientation": [0, 0, 0, 1], "orientation_covariance": np.eye(2).tolist()})
    assert caught.value.field == "orientation_covariance"


def test_recovery_path_orientations_come_with_their_covariance_one_per_time():
    base = {"skill": "s", "method": "mpgpr", "model_version": 1, "times": [0.0, 1.0], "compute_time_ms": 1.0}
    base |= {"mean": [[0.0], [1.0]], "covariance": [[[1.0]], [[1.0]]]}
    good = RecoveryPath.from_data(
        {**base, "orientations": [[0, 0, 0, 1]] * 2, "orientation_covariance": [np.eye(3)] * 2}
    )
    assert good.orientations_array().shape == (2, 4)
    for changes, field in [
        ({"orientations": [[0, 0, 0, 1]] * 2}, "orientation_covariance"),
        ({"orientations": [[0, 0, 0, 1]], "orientation_covariance": [np.eye(3)] * 2}, "orientations"),
        ({"orientations": [[0, 0, 0, 1]] * 2, "orientation_covariance": [np.eye(2)] * 2}, "orientation_covariance[0]"),
    ]:
        with pytest.raises(InputError) as caught:
            RecoveryPath.from_data({**base, **changes})
        assert caught.value.field == field, caught.value.message
