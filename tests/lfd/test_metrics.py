"""Metrics on hand-computed cases, plus the shared input checks."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robocell.lfd.checks import all_finite, checked_array, checked_query_times
from robocell.lfd.errors import InputError
from robocell.lfd.metrics import (
    band_deviation,
    integrated_squared_jerk,
    mean_squared_jerk,
    rmse,
    variability,
    via_point_error,
)


def test_rmse_constant_offset_closed_form():
    # Every demo is offset by the same vector c from the reproduction at all N points:
    # RMSE = sqrt((1/M) * M * N * |c|^2) = sqrt(N) |c|.
    n_points, offset = 100, np.array([0.03, -0.04, 0.0])
    reproduction = np.random.default_rng(0).normal(size=(n_points, 3))
    demos = np.stack([reproduction + offset] * 5)
    assert rmse(demos, reproduction) == pytest.approx(math.sqrt(n_points) * 0.05, rel=1e-12)


def test_rmse_averages_over_demos_not_points():
    reproduction = np.zeros((2, 1))
    demos = np.array([[[1.0], [0.0]], [[0.0], [0.0]]])  # total squared error 1 over M = 2 demos
    assert rmse(demos, reproduction) == pytest.approx(math.sqrt(0.5))


def test_rmse_is_zero_for_a_perfect_reproduction():
    demos = np.ones((3, 10, 2))
    assert rmse(demos, np.ones((10, 2))) == 0.0


def test_variability_of_diagonal_covariances():
    variances = np.array([[1.0, 4.0, 4.0], [0.0, 0.0, 0.0], [0.01, 0.0, 0.0]])
    covariance = np.stack([np.diag(v) for v in variances])
    # sqrt(9) = 3, sqrt(0) = 0, sqrt(0.01) = 0.1
    assert variability(covariance) == pytest.approx((3.0 + 0.0 + 0.1) / 3)


def test_variability_ignores_off_diagonal_terms():
    covariance = np.array([[[1.0, 0.9], [0.9, 3.0]]])
    assert variability(covariance) == pytest.approx(2.0)


def test_variability_rejects_a_negative_trace():
    with pytest.raises(InputError) as info:
        variability(-np.eye(3)[None])
    assert info.value.field == "covariance"


def test_via_point_error_max_and_mean():
    via = np.zeros((3, 3))
    reproduced = np.array([[0.003, 0.004, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.001]])
    misses = via_point_error(via, reproduced)
    assert misses.max == pytest.approx(0.005)
    assert misses.mean == pytest.approx(0.002)


def test_band_deviation_inside_and_outside():
    demos = np.array([[[0.0, 0.0], [0.0, 0.0]], [[1.0, 1.0], [1.0, 1.0]]])  # band [0, 1] everywhere
    inside = np.array([[0.5, 0.5], [0.0, 1.0]])
    assert band_deviation(demos, inside) == 0.0
    outside = np.array([[1.3, -0.4], [0.5, 1.1]])  # excesses (0.3, 0.4) -> 0.5 and (0, 0.1) -> 0.1
    assert band_deviation(demos, outside) == pytest.approx(0.5)


def test_jerk_of_a_cubic_is_exact():
    # y = a t^3 + lower-order terms has constant jerk 6a.
    dt = 0.01
    t = np.arange(50) * dt
    a = np.array([2.0, -0.5])
    positions = np.stack([a[0] * t**3 + 0.3 * t**2 - t + 1.0, a[1] * t**3 + 4.0 * t], axis=1)
    expected = float(np.sum((6.0 * a) ** 2))  # m^2/s^6
    assert mean_squared_jerk(positions, dt) == pytest.approx(expected, rel=1e-6)
    assert integrated_squared_jerk(positions, dt) == pytest.approx(expected * (t.size - 3) * dt, rel=1e-6)


def test_jerk_of_a_quadratic_is_zero():
    t = np.linspace(0.0, 1.0, 20)
    positions = (t**2)[:, None]
    assert mean_squared_jerk(positions, t[1] - t[0]) == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize(
    "call, field",
    [
        (lambda: rmse(np.zeros((2, 5, 3)), np.zeros((4, 3))), "reproduction"),
        (lambda: rmse(np.zeros((5, 3)), np.zeros((5, 3))), "demos"),
        (lambda: rmse(np.full((1, 2, 1), np.nan), np.zeros((2, 1))), "demos"),
        (lambda: variability(np.zeros((3, 2, 3))), "covariance"),
        (lambda: via_point_error(np.zeros((2, 3)), np.zeros((3, 3))), "reproduction_at_via"),
        (lambda: band_deviation(np.zeros((2, 4, 3)), np.array([[np.inf, 0, 0]] * 4)), "reproduction"),
        (lambda: mean_squared_jerk(np.zeros((3, 2)), 0.1), "positions"),
        (lambda: mean_squared_jerk(np.zeros((5, 2)), 0.0), "dt"),
        (lambda: integrated_squared_jerk(np.zeros((5, 2)), -1.0), "dt"),
        (lambda: checked_array("thing", "abc", (None,)), "thing"),
    ],
)
def test_bad_input_names_the_field(call, field):
    with pytest.raises(InputError) as info:
        call()
    assert info.value.field == field
    assert field in info.value.message


@settings(max_examples=40, deadline=None)
@given(
    st.integers(1, 6),
    st.integers(1, 30),
    st.integers(1, 4),
    st.integers(0, 2**31 - 1),
)
def test_rmse_properties(n_demos, n_points, n_dims, seed):
    rng = np.random.default_rng(seed)
    demos = rng.normal(size=(n_demos, n_points, n_dims))
    reproduction = rng.normal(size=(n_points, n_dims))
    value = rmse(demos, reproduction)
    # Against a loop written out term by term.
    total = sum(
        float(np.dot(demos[m, i] - reproduction[i], demos[m, i] - reproduction[i]))
        for m in range(n_demos)
        for i in range(n_points)
    )
    assert value == pytest.approx(math.sqrt(total / n_demos), rel=1e-10)
    # The per-time mean minimises the RMSE over all reproductions.
    assert rmse(demos, demos.mean(axis=0)) <= value + 1e-12
    # Inside the band by construction.
    assert band_deviation(demos, demos.mean(axis=0)) == 0.0


def test_large_finite_values_pass_the_finiteness_checks_without_a_warning():
    huge = np.array([[1e308, 1e308], [1e308, -1e308]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert checked_array("positions", huge, (None, 2)).shape == (2, 2)
        assert checked_query_times(huge[0]).shape == (2,)
    with pytest.raises(InputError, match=r"positions must be finite, got inf at index \(1, 0\)"):
        checked_array("positions", [[0.0, 1.0], [np.inf, 2.0]], (None, 2))


@settings(max_examples=40, deadline=None)
@given(
    shape=st.sampled_from([(0,), (1,), (7,), (3, 0), (4, 3), (5, 3, 3)]),
    bad=st.sampled_from([None, np.nan, np.inf, -np.inf]),
    where=st.integers(0, 10**6),
    scale=st.sampled_from([1.0, 1e308]),
)
def test_all_finite_agrees_with_isfinite(shape, bad, where, scale):
    values = scale * np.linspace(-1.0, 1.0, math.prod(shape)).reshape(shape)
    if bad is not None and values.size:
        values.reshape(-1)[where % values.size] = bad
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert all_finite(values) is bool(np.isfinite(values).all())
