"""The shared via-point validation."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robocell.lfd.errors import InputError, ViaPointError
from robocell.lfd.viapoints import DEFAULT_VIA_VARIANCE, block_diagonal, checked_via_points


def test_defaults_and_covariance_forms():
    t, y, s = checked_via_points([0.1, 0.2], np.zeros((2, 3)), None, n_dims=3)
    np.testing.assert_array_equal(s, np.stack([DEFAULT_VIA_VARIANCE * np.eye(3)] * 2))
    for form in (1e-4, [1e-4, 1e-4], [[1e-4] * 3] * 2, np.stack([1e-4 * np.eye(3)] * 2)):
        _, _, s = checked_via_points([0.1, 0.2], np.zeros((2, 3)), form, n_dims=3)
        np.testing.assert_allclose(s, np.stack([1e-4 * np.eye(3)] * 2))
    t, y, s = checked_via_points([], [], None, n_dims=3)
    assert t.shape == (0,) and y.shape == (0, 3) and s.shape == (0, 3, 3)
    # One dimension: every form the error message lists, (n, D) = (n, 1) too.
    for form in (1e-4, [1e-4, 1e-4], [[1e-4], [1e-4]], [[[1e-4]], [[1e-4]]]):
        _, _, s = checked_via_points([0.1, 0.2], np.zeros((2, 1)), form, n_dims=1)
        np.testing.assert_allclose(s, np.full((2, 1, 1), 1e-4))


@pytest.mark.parametrize(
    "times, positions, cov, kwargs, field, fragment",
    [
        ([0.1, 0.1], np.zeros((2, 3)), None, {}, "via_points[1].t", "same time t = 0.1"),
        ([0.1], np.zeros((1, 2)), None, {}, "via_points.position", "shape"),
        ([0.1], [[np.nan, 0, 0]], None, {}, "via_points.position", "finite"),
        ([np.inf], [[0, 0, 0]], None, {}, "via_points.t", "finite"),
        ([0.1], np.zeros((1, 3)), -np.eye(3)[None], {}, "via_points[0].covariance", "positive semi-definite"),
        ([0.1], np.zeros((1, 3)), [[[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]], {}, "via_points[0].covariance", "symmetric"),
        ([0.1], np.zeros((1, 3)), np.eye(2)[None], {}, "via_points.covariance", "shape"),
        ([], [], None, {"require": True}, "via_points", "at least one via-point"),
        (
            [0.5, 12.0],
            np.zeros((2, 3)),
            None,
            {"time_range": (0.0, 10.0)},
            "via_points[1].t",
            "outside the model's time",
        ),
    ],
)
def test_bad_via_points_name_field_and_value(times, positions, cov, kwargs, field, fragment):
    with pytest.raises(ViaPointError) as info:
        checked_via_points(times, positions, cov, n_dims=3, **kwargs)
    assert info.value.field == field
    assert fragment in str(info.value)


def test_small_excursion_beyond_time_range_is_tolerated():
    checked_via_points([-0.2, 10.4], np.zeros((2, 3)), n_dims=3, time_range=(0.0, 10.0))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(-(10**6), 10**6), min_size=1, max_size=20, unique=True))
def test_valid_points_pass_and_come_back_unchanged(milliseconds):
    times = [m / 1000.0 for m in milliseconds]
    positions = np.arange(3 * len(times), dtype=float).reshape(-1, 3)
    t, y, s = checked_via_points(times, positions, n_dims=3)
    np.testing.assert_array_equal(t, times)
    np.testing.assert_array_equal(y, positions)


def test_block_diagonal_equals_scipy():
    from scipy.linalg import block_diag

    blocks = np.random.default_rng(0).standard_normal((4, 3, 3))
    np.testing.assert_array_equal(block_diagonal(blocks), block_diag(*blocks))
    assert block_diagonal(np.empty((0, 3, 3))).shape == (0, 0)


def _eigenvalue_verdict(matrix: np.ndarray) -> bool:
    """The PSD rule by the eigenvalues alone: least eigenvalue >= -1e-12 max(1, max |a_ij|)."""
    return np.linalg.eigvalsh(matrix).min() >= -1e-12 * max(1.0, float(np.abs(matrix).max()))


@settings(max_examples=40, deadline=None)
@given(
    dim=st.integers(1, 4),
    rank=st.integers(0, 4),
    shift=st.sampled_from([0.0, 1e-14, -1e-14, -1e-13, -1e-11, 1e-6, -1e-6]),
    scale=st.sampled_from([1e-8, 1.0, 1e4]),
    seed=st.integers(0, 2**16),
)
def test_covariance_checks_decide_as_the_eigenvalues_do(dim, rank, shift, scale, seed):
    """The Cholesky shortcut (lfd.checks.cholesky_factorable) never changes a verdict: the schema's check of
    one via-point covariance and the planners' check of all of them accept exactly the matrices whose least
    eigenvalue the rule accepts, PSD, semi-definite of any rank and slightly indefinite ones alike."""
    from robocell.schemas.messages import check_covariance

    rng = np.random.default_rng(seed)
    factor = rng.normal(size=(dim, min(rank, dim)))
    matrix = scale * (factor @ factor.T + shift * np.eye(dim))
    matrix = 0.5 * (matrix + matrix.T)
    expected = _eigenvalue_verdict(matrix)
    blocks = np.stack([np.eye(dim), matrix])
    if expected:
        check_covariance(matrix.tolist(), "covariance")
        assert np.array_equal(checked_via_points([0.1, 0.2], np.zeros((2, dim)), blocks, n_dims=dim)[2], blocks)
    else:
        with pytest.raises(ViaPointError, match="positive semi-definite"):
            check_covariance(matrix.tolist(), "covariance")
        with pytest.raises(ViaPointError, match="positive semi-definite") as caught:
            checked_via_points([0.1, 0.2], np.zeros((2, dim)), blocks, n_dims=dim)
        assert caught.value.field == "via_points[1].covariance"


def test_a_non_finite_via_point_names_the_number_and_where_it_is():
    import math

    from robocell.lfd.checks import checked_array

    with pytest.raises(InputError) as caught:
        checked_array("via_positions", [[0.1, 0.0, 0.2], [0.3, math.inf, 0.2]], (None, 3))
    assert caught.value.field == "via_positions" and caught.value.value == math.inf
    assert "got inf at index (1, 1)" in str(caught.value)
