"""Time scaling: limits respected, rest to rest, and the closed-form minimum time of a straight 1-joint move."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("toppra")

from robocell.lfd.errors import InputError
from robocell.lfd.timescaling import time_scale


def test_straight_move_takes_the_bang_coast_bang_time():
    # Rest to rest over d with |v| <= vmax, |a| <= amax: T = d / vmax + vmax / amax when d >= vmax^2 / amax.
    distance, vmax, amax = 2.0, 0.5, 1.0
    trajectory = time_scale(np.linspace(0.0, distance, 201)[:, None], vmax, amax)
    assert trajectory.duration == pytest.approx(distance / vmax + vmax / amax, rel=0.02)
    # Too short to reach vmax: accelerate then brake, T = 2 sqrt(d / amax).
    short = time_scale(np.linspace(0.0, 0.1, 201)[:, None], vmax, amax)
    assert short.duration == pytest.approx(2.0 * np.sqrt(0.1 / amax), rel=0.02)


def test_limits_hold_and_the_path_starts_and_ends_at_rest():
    s = np.linspace(0.0, 1.0, 100)
    waypoints = np.column_stack([np.sin(3 * s), s**2, np.cos(2 * s) - 1.0, -s])
    vmax, amax = np.array([1.0, 0.5, 2.0, 1.0]), np.array([2.0, 1.0, 3.0, 2.0])
    trajectory = time_scale(waypoints, vmax, amax)
    assert trajectory.times[0] == 0.0 and np.all(np.diff(trajectory.times) > 0)
    np.testing.assert_array_equal(trajectory.positions, waypoints)
    np.testing.assert_allclose(trajectory.velocities[[0, -1]], 0.0, atol=1e-9)
    assert np.all(np.abs(trajectory.velocities) <= vmax * (1 + 1e-6))
    # Finite differences of the returned samples agree with the returned velocities and respect the limits.
    dt = np.diff(trajectory.times)[:, None]
    mean_velocity = 0.5 * (trajectory.velocities[1:] + trajectory.velocities[:-1])
    np.testing.assert_allclose(np.diff(waypoints, axis=0) / dt, mean_velocity, atol=0.05 * vmax.max())
    assert np.all(np.abs(np.diff(trajectory.velocities, axis=0) / dt) <= amax * 1.1)
    # Some joint is at its velocity limit somewhere: the timing is not merely feasible but fast.
    assert np.max(np.abs(trajectory.velocities) / vmax) > 0.99


def test_repeated_waypoints_share_a_time_and_a_standing_path_takes_none():
    waypoints = np.array([[0.0, 0.0], [0.5, 0.1], [0.5, 0.1], [1.0, 0.2]])
    trajectory = time_scale(waypoints, 1.0, 1.0)
    assert trajectory.times[1] == trajectory.times[2] and trajectory.times[3] > trajectory.times[2]
    standing = time_scale(np.zeros((5, 3)), 1.0, 1.0)
    assert standing.duration == 0.0 and not standing.velocities.any()


@pytest.mark.parametrize(
    ("waypoints", "vmax", "amax", "field"),
    [
        (np.zeros((1, 2)), 1.0, 1.0, "waypoints"),
        (np.array([[0.0, np.nan], [1.0, 1.0]]), 1.0, 1.0, "waypoints"),
        (np.zeros((3, 2)), [1.0, 0.0], 1.0, "velocity_limits[1]"),
        (np.zeros((3, 2)), 1.0, -1.0, "acceleration_limits[0]"),
        (np.zeros((3, 2)), [1.0, 1.0, 1.0], 1.0, "velocity_limits"),
    ],
)
def test_bad_input_names_the_field(waypoints, vmax, amax, field):
    with pytest.raises(InputError) as caught:
        time_scale(waypoints, vmax, amax)
    assert caught.value.field == field
