"""KMP baseline against a dense solve written out here, and the reference insertion rule."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robocell.lfd.errors import InputError, ViaPointError
from robocell.lfd.kmp import (
    REPLACE_THRESHOLD,
    condition_kmp,
    condition_kmp_batch,
    fit_kmp,
    insert_kmp_via_point,
    predict_kmp,
)


def reference_database(rng, n_points=30, n_dims=3, duration=4.0):
    times = np.linspace(0.0, duration, n_points)
    means = np.stack([0.3 * np.sin(times * (d + 1) / duration * np.pi) + 0.2 for d in range(n_dims)], axis=1)
    factors = rng.normal(scale=0.03, size=(n_points, n_dims, n_dims))
    covariances = factors @ factors.transpose(0, 2, 1) + 1e-4 * np.eye(n_dims)
    return times, means, covariances


def dense_kmp(times, means, covariances, query, *, sigma, ell, lam, lam_c, scale):
    """KMP written out block by block from Huang et al. (2019): no kron, no reuse of lfd.kmp."""
    n_points, n_dims = means.shape

    def k(a, b):
        return sigma**2 * np.exp(-(((a - b) / scale) ** 2) / ell) * np.eye(n_dims)

    gram = np.zeros((n_points * n_dims, n_points * n_dims))
    big_sigma = np.zeros_like(gram)
    for i in range(n_points):
        for j in range(n_points):
            gram[i * n_dims : (i + 1) * n_dims, j * n_dims : (j + 1) * n_dims] = k(times[i], times[j])
        big_sigma[i * n_dims : (i + 1) * n_dims, i * n_dims : (i + 1) * n_dims] = covariances[i]
    mu = means.reshape(-1)
    out_mean, out_cov = [], []
    for t in query:
        k_star = np.hstack([k(t, times[i]) for i in range(n_points)])  # (D, N D)
        out_mean.append(k_star @ np.linalg.solve(gram + lam * big_sigma, mu))
        reduction = k_star @ np.linalg.solve(gram + lam_c * big_sigma, k_star.T)
        out_cov.append(n_points / lam_c * (k(t, t) - reduction))
    return np.array(out_mean), np.array(out_cov)


def assert_predicts(model, query, expected_mean, expected_cov):
    mean, cov = predict_kmp(model, query)
    np.testing.assert_allclose(mean, expected_mean, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(cov, expected_cov, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("time_scale", [1.0, None, 0.5])
def test_mean_and_covariance_equal_a_dense_solve(time_scale):
    rng = np.random.default_rng(0)
    times, means, covariances = reference_database(rng)
    model = fit_kmp(times, means, covariances, time_scale=time_scale)
    query = np.linspace(-0.2, 4.3, 17)
    scale = times[-1] - times[0] if time_scale is None else time_scale
    expected_mean, expected_cov = dense_kmp(
        times, means, covariances, query, sigma=0.05, ell=0.1, lam=0.1, lam_c=0.1, scale=scale
    )
    assert_predicts(model, query, expected_mean, expected_cov)


def test_dense_solve_after_via_points_uses_the_grown_database():
    rng = np.random.default_rng(1)
    times, means, covariances = reference_database(rng, n_points=20)
    model = fit_kmp(times, means, covariances, lambda_mean=0.3, lambda_cov=0.7, kernel_sigma=0.2, lengthscale=0.4)
    via_time, via_position, via_cov = 1.37, np.array([0.5, 0.1, 0.0]), 1e-5 * np.eye(3)
    grown = insert_kmp_via_point(model, via_time, via_position, via_cov)
    assert grown.size == 21 and model.size == 20
    query = np.linspace(0.0, 4.0, 9)
    expected_mean, expected_cov = dense_kmp(
        np.append(times, via_time),
        np.vstack([means, via_position]),
        np.concatenate([covariances, via_cov[None]]),
        query,
        sigma=0.2,
        ell=0.4,
        lam=0.3,
        lam_c=0.7,
        scale=1.0,
    )
    assert_predicts(grown, query, expected_mean, expected_cov)


def test_insertion_replaces_within_the_threshold_and_appends_beyond():
    rng = np.random.default_rng(2)
    times, means, covariances = reference_database(rng, n_points=10)
    model = fit_kmp(times, means, covariances)
    target = times[4]
    position = np.array([1.0, 2.0, 3.0])
    near = insert_kmp_via_point(model, target + 0.9 * REPLACE_THRESHOLD, position)
    assert near.size == model.size
    assert near.times[4] == pytest.approx(target + 0.9 * REPLACE_THRESHOLD)
    np.testing.assert_array_equal(near.means[4], position)
    np.testing.assert_allclose(near.covariances[4], 1e-6 * np.eye(3))
    far = insert_kmp_via_point(model, target - 1.1 * REPLACE_THRESHOLD, position)
    assert far.size == model.size + 1
    np.testing.assert_array_equal(far.means[-1], position)
    np.testing.assert_array_equal(far.means[:-1], means)
    # The threshold is in scaled time: with a phase (time_scale = span = 4 s) it is 4x wider in seconds.
    phased = fit_kmp(times, means, covariances, time_scale=None)
    assert insert_kmp_via_point(phased, target + 3.0 * REPLACE_THRESHOLD, position).size == phased.size
    # A second via-point near an appended one replaces the appended one.
    again = insert_kmp_via_point(far, target - 1.2 * REPLACE_THRESHOLD, 2 * position)
    assert again.size == far.size
    np.testing.assert_array_equal(again.means[-1], 2 * position)


def test_posterior_passes_near_a_via_point_with_tiny_covariance():
    rng = np.random.default_rng(3)
    times, means, covariances = reference_database(rng, n_points=40, duration=8.0)
    model = fit_kmp(times, means, covariances)
    via_times = np.array([2.1, 5.0])
    via_positions = predict_kmp(model, via_times)[0] + 0.035
    posterior = condition_kmp(model, via_times, via_positions, np.stack([1e-8 * np.eye(3)] * 2))
    mean, cov = predict_kmp(posterior, via_times)
    assert np.max(np.linalg.norm(mean - via_positions, axis=1)) < 1e-3
    _, prior_cov = predict_kmp(model, via_times)
    assert np.all(np.trace(cov, axis1=1, axis2=2) < np.trace(prior_cov, axis1=1, axis2=2))


def test_batch_variant_equals_the_faithful_one():
    rng = np.random.default_rng(4)
    times, means, covariances = reference_database(rng, n_points=25)
    model = fit_kmp(times, means, covariances)
    via_times = np.array([0.55, times[7] + 1e-4, 3.3])
    via_positions = rng.normal(scale=0.1, size=(3, 3))
    faithful = condition_kmp(model, via_times, via_positions)
    batch = condition_kmp_batch(model, via_times, via_positions)
    np.testing.assert_array_equal(faithful.times, batch.times)
    query = np.linspace(0.0, 4.0, 31)
    for a, b in zip(predict_kmp(faithful, query), predict_kmp(batch, query)):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9)
    assert faithful.size == 25 + 2  # one of the three replaced a grid point


def test_bad_inputs_raise_named_errors():
    rng = np.random.default_rng(5)
    times, means, covariances = reference_database(rng, n_points=8)
    with pytest.raises(InputError) as info:
        fit_kmp(times, means[:-1], covariances)
    assert info.value.field == "means"
    with pytest.raises(InputError) as info:
        fit_kmp(times[::-1], means, covariances)
    assert info.value.field == "times"
    with pytest.raises(InputError) as info:
        fit_kmp(times, means, covariances, lengthscale=0.0)
    assert info.value.field == "lengthscale"
    model = fit_kmp(times, means, covariances)
    with pytest.raises(ViaPointError) as info:
        insert_kmp_via_point(model, 1.0, np.zeros(2))
    assert info.value.field == "via_points.position"
    with pytest.raises(ViaPointError) as info:
        condition_kmp(model, [1.0, 1.0], np.zeros((2, 3)))
    assert info.value.field == "via_points[1].t"
    with pytest.raises(ViaPointError):
        insert_kmp_via_point(model, np.nan, np.zeros(3))
    with pytest.raises(InputError) as info:
        predict_kmp(model, np.array([[0.0]]))
    assert info.value.field == "query_times"
    assert condition_kmp(model, [], np.zeros((0, 3))) is model


@settings(max_examples=20, deadline=None)
@given(
    st.integers(3, 15),
    st.integers(1, 3),
    st.integers(0, 3),
    st.floats(0.05, 2.0),
    st.integers(0, 2**31 - 1),
)
def test_covariance_is_symmetric_psd(n_points, n_dims, n_via, lengthscale, seed):
    rng = np.random.default_rng(seed)
    times, means, covariances = reference_database(rng, n_points=n_points, n_dims=n_dims, duration=3.0)
    model = fit_kmp(times, means, covariances, lengthscale=lengthscale, kernel_sigma=0.1)
    via_times = rng.uniform(0.0, 3.0, size=n_via)
    query = np.linspace(-0.5, 3.5, 21)
    if np.unique(via_times).size == n_via:
        via_positions = rng.normal(scale=0.1, size=(n_via, n_dims))
        batch = condition_kmp_batch(model, via_times, via_positions)
        model = condition_kmp(model, via_times, via_positions)
        # One rebuild at the end equals rebuilding after every insertion.
        for a, b in zip(predict_kmp(model, query), predict_kmp(batch, query)):
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-8 * model.size / model.lambda_cov)
    _, cov = predict_kmp(model, query)
    np.testing.assert_allclose(cov, cov.transpose(0, 2, 1), atol=1e-14)
    scale = model.size / model.lambda_cov * model.kernel_sigma**2
    assert np.min(np.linalg.eigvalsh(cov)) > -1e-8 * scale
    # Never above the prior k(t, t) N / lambda_cov.
    assert np.max(np.linalg.eigvalsh(cov)) <= scale * (1 + 1e-9)
