"""The recovery service's refusals name the request's own via-point: lfd counts the via-points with a position and
those with an orientation apart (services.recovery.in_request_terms)."""

from __future__ import annotations

import pytest

from robocell.lfd.errors import ViaPointError
from robocell.schemas import RecoveryRequest
from robocell.services.recovery import in_request_terms

#: Via-points 0 and 2 have a position, 1 and 2 an orientation.
REQUEST = RecoveryRequest(
    skill="s",
    via_points=[
        {"t": 1.0, "position": [0.0, 0.0, 0.0]},
        {"t": 2.0, "orientation": [0.0, 0.0, 0.0, 1.0]},
        {"t": 3.0, "position": [0.0, 0.0, 0.0], "orientation": [0.0, 0.0, 0.0, 1.0]},
    ],
)


@pytest.mark.parametrize(
    ("lfd_field", "request_field"),
    [
        ("via_points[0].t", "via_points[0].t"),
        ("via_points[1].t", "via_points[2].t"),
        ("via_points[1].covariance", "via_points[2].covariance"),
        ("via_orientations[0].t", "via_points[1].t"),
        ("via_orientations[1]", "via_points[2].orientation"),
        ("via_orientations[1].covariance", "via_points[2].orientation_covariance"),
        ("via_orientations.orientation[1]", "via_points[2].orientation"),
        ("via_orientations", "via_points[1].orientation"),  # the skill has no orientations: the first one given
    ],
)
def test_a_via_point_is_named_by_its_place_in_the_request(lfd_field, request_field):
    told = in_request_terms(ViaPointError("outside", field=lfd_field, value=7), REQUEST)
    assert isinstance(told, ViaPointError) and told.field == request_field and told.value == 7
    index = request_field.split("]")[0] + "]"
    assert told.message == ("outside" if lfd_field.startswith(index) else f"{index}: outside")


@pytest.mark.parametrize("field", ["via_points", "via_points.covariance", "via_points[5].t", "query_times", None])
def test_a_field_naming_no_single_via_point_is_left_as_it_is(field):
    error = ViaPointError("as it was", field=field, value=None)
    assert in_request_terms(error, REQUEST) is error
