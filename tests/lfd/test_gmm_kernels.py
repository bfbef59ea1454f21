"""GMM by EM, GMR against Gaussian conditioning, kernels against closed forms and finite differences."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robocell.lfd.errors import DegenerateGMMError, InputError
from robocell.lfd.gmm import (
    GMM,
    checked_gmm,
    component_log_densities,
    fit_gmm,
    gmm_log_likelihood,
    gmr,
    gmr_mean,
    sample_gmm,
)
from robocell.lfd.kernels import kernel, kernel_and_derivative, matern_bessel
from tests.helpers import reference_gmr_mean


def random_spd(rng, n, scale=1.0):
    a = rng.standard_normal((n, n))
    return scale * (a @ a.T / n + 0.5 * np.eye(n))


def test_gmr_of_one_gaussian_is_gaussian_conditioning():
    rng = np.random.default_rng(1)
    mean = rng.standard_normal(4)
    cov = random_spd(rng, 4)
    gmm = GMM(np.ones(1), mean[None], cov[None])
    t = np.array([-1.0, 0.3, 2.0])
    result = gmr(gmm, t)
    for i, ti in enumerate(t):
        # Independent reference: the Schur complement written with a full solve.
        s_yy, s_yt, s_tt = cov[1:, 1:], cov[1:, :1], cov[:1, :1]
        expected_mean = mean[1:] + (s_yt @ np.linalg.solve(s_tt, [[ti - mean[0]]])).ravel()
        expected_cov = s_yy - s_yt @ np.linalg.solve(s_tt, s_yt.T)
        np.testing.assert_allclose(result.mean[i], expected_mean, atol=1e-12)
        np.testing.assert_allclose(result.covariance[i], expected_cov, atol=1e-12)
    np.testing.assert_allclose(gmr_mean(gmm, t), result.mean)


def test_gmr_mean_of_a_mixture_matches_the_written_out_sum():
    rng = np.random.default_rng(5)
    means = np.column_stack([[0.5, 2.0, 3.5], rng.standard_normal((3, 2))])
    gmm = checked_gmm([0.2, 0.5, 0.3], means, [random_spd(rng, 3, 0.3) for _ in range(3)])
    t = np.linspace(-0.5, 4.5, 23)
    expected = reference_gmr_mean(gmm, t)
    assert np.ptp(expected, axis=0).min() > 0.1  # the components' means differ: a wrong mix would show
    np.testing.assert_allclose(gmr_mean(gmm, t), expected, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(gmr(gmm, t).mean, expected, rtol=1e-10, atol=1e-12)


def test_gmr_total_covariance_matches_mixture_moments_by_sampling():
    # For a mixture, the conditional covariance of y given t is the law of total covariance; check it against
    # a Monte Carlo estimate from joint samples in a thin slab around t0.
    rng = np.random.default_rng(2)
    gmm = checked_gmm(
        [0.5, 0.5], [[0.0, 0.0, 1.0], [0.2, 1.0, -1.0]], [np.diag([0.1, 0.05, 0.02]), np.diag([0.1, 0.03, 0.04])]
    )
    samples = sample_gmm(gmm, 400_000, rng)
    t0 = 0.1
    slab = samples[np.abs(samples[:, 0] - t0) < 0.01, 1:]
    result = gmr(gmm, [t0])
    np.testing.assert_allclose(result.mean[0], slab.mean(0), atol=0.02)
    np.testing.assert_allclose(result.covariance[0], np.cov(slab.T), atol=0.02)


def test_component_log_densities_equal_scipy_per_component():
    from scipy.stats import multivariate_normal

    rng = np.random.default_rng(21)
    k, e = 3, 4
    gmm = checked_gmm(rng.dirichlet(np.ones(k)), rng.standard_normal((k, e)), [random_spd(rng, e) for _ in range(k)])
    data = rng.standard_normal((50, e)) * 2.0
    expected = np.column_stack(
        [np.log(gmm.weights[j]) + multivariate_normal(gmm.means[j], gmm.covariances[j]).logpdf(data) for j in range(k)]
    )
    np.testing.assert_allclose(component_log_densities(gmm, data), expected, rtol=1e-12, atol=1e-10)


def test_em_recovers_known_parameters_from_samples():
    rng = np.random.default_rng(3)
    truth = checked_gmm(
        [0.3, 0.7],
        [[1.0, 0.0, 2.0], [4.0, 1.0, -1.0]],
        [[[0.2, 0.05, 0.0], [0.05, 0.1, 0.0], [0.0, 0.0, 0.3]], [[0.3, 0.0, 0.1], [0.0, 0.2, 0.0], [0.1, 0.0, 0.2]]],
    )
    data = sample_gmm(truth, 20_000, rng)
    fitted = fit_gmm(data, 2, regularisation=1e-8)
    order = np.argsort(fitted.means[:, 0])
    np.testing.assert_allclose(fitted.weights[order], truth.weights, atol=0.02)
    np.testing.assert_allclose(fitted.means[order], truth.means, atol=0.03)
    np.testing.assert_allclose(fitted.covariances[order], truth.covariances, atol=0.03)
    assert gmm_log_likelihood(fitted, data) >= gmm_log_likelihood(truth, data) - 1e-3


def test_kmeans_initialisation_also_fits():
    rng = np.random.default_rng(4)
    truth = checked_gmm([0.5, 0.5], [[0.0, 0.0], [5.0, 3.0]], [np.eye(2) * 0.1, np.eye(2) * 0.1])
    fitted = fit_gmm(sample_gmm(truth, 4000, rng), 2, init="kmeans++", rng=rng)
    np.testing.assert_allclose(np.sort(fitted.means[:, 0]), [0.0, 5.0], atol=0.05)


def test_degenerate_gmm_inputs_raise_specific_errors():
    data = np.column_stack([np.linspace(0, 1, 20), np.linspace(0, 1, 20)])
    with pytest.raises(DegenerateGMMError, match="too few for 15 components"):
        fit_gmm(data, 15)
    # All points at two times: four time bins leave two of them empty.
    lumpy = np.column_stack([np.repeat([0.0, 1.0], 50), np.random.default_rng(0).standard_normal(100)])
    with pytest.raises(DegenerateGMMError, match="component .* is empty"):
        fit_gmm(lumpy, 4)
    with pytest.raises(InputError, match="non-finite"):
        fit_gmm(np.array([[0.0, np.nan], [1.0, 1.0]] * 10), 1)
    with pytest.raises(DegenerateGMMError, match="not positive definite"):
        checked_gmm([1.0], [[0.0, 0.0]], [[[1.0, 2.0], [2.0, 1.0]]])
    with pytest.raises(DegenerateGMMError, match="sum to 1"):
        checked_gmm([0.5, 0.2], [[0.0, 0.0], [1.0, 1.0]], [np.eye(2), np.eye(2)])


def test_gmm_dict_round_trip():
    gmm = checked_gmm([0.4, 0.6], [[0.0, 1.0], [2.0, 3.0]], [np.eye(2), 2 * np.eye(2)])
    again = GMM.from_dict(gmm.to_dict())
    for name in ("weights", "means", "covariances"):
        np.testing.assert_array_equal(getattr(again, name), getattr(gmm, name))


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 4), st.integers(1, 3), st.integers(0, 10_000))
def test_gmr_covariance_is_symmetric_psd_and_responsibilities_sum_to_one(k, d, seed):
    rng = np.random.default_rng(seed)
    weights = rng.dirichlet(np.ones(k))
    means = rng.standard_normal((k, 1 + d))
    covs = np.array([random_spd(rng, 1 + d) for _ in range(k)])
    result = gmr(checked_gmm(weights, means, covs), rng.uniform(-3, 3, 25))
    np.testing.assert_allclose(result.responsibilities.sum(1), 1.0)
    np.testing.assert_allclose(result.covariance, result.covariance.transpose(0, 2, 1), atol=1e-12)
    assert np.linalg.eigvalsh(result.covariance).min() > -1e-10


CLOSED = {"matern12": 0.5, "matern32": 1.5, "matern52": 2.5}


@pytest.mark.parametrize("name", sorted(CLOSED))
def test_closed_form_matern_equals_bessel_form(name):
    r = np.linspace(0, 3, 31)
    v, dv = kernel_and_derivative(name, r, 0.7)
    vb, dvb = matern_bessel(CLOSED[name], r, 0.7)
    np.testing.assert_allclose(v, vb, atol=1e-12)
    np.testing.assert_allclose(dv, dvb, atol=1e-12)
    np.testing.assert_allclose(kernel(name, r, 0.7), v)


def test_matern_tends_to_squared_exponential_for_large_nu():
    r = np.linspace(0, 2, 21)
    np.testing.assert_allclose(matern_bessel(50.0, r, 0.5)[0], kernel("se", r, 0.5), atol=6e-3)
    assert np.all(np.isfinite(matern_bessel(60.0, np.linspace(0, 5, 5001), 0.5)[0]))


@pytest.mark.parametrize("nu", [2.0, 10.0, 20.0, 40.0, 60.0])
def test_bessel_matern_is_finite_and_follows_its_series_at_tiny_lags(nu):
    # K_nu overflows below x = 5e-31 for nu = 10 and 3e-5 for nu = 60; the kernel must still be its series
    # 1 - x^2 / (4 (nu - 1)) there, and agree with it where K_nu is still finite.
    ell = 0.5
    r = np.concatenate(([0.0, 5e-324], np.logspace(-300, -4, 60))) * ell
    value, derivative = matern_bessel(nu, r, ell)
    x = np.sqrt(2.0 * nu) * r / ell
    assert np.all(np.isfinite(value)) and np.all(np.isfinite(derivative))
    np.testing.assert_allclose(value, 1.0 - x**2 / (4.0 * (nu - 1.0)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(derivative, x**2 / (2.0 * (nu - 1.0) * ell), rtol=1e-4, atol=1e-15)


@pytest.mark.parametrize("name", ["se", "matern12", "matern32", "matern52", "matern:2", "matern:0.8"])
def test_lengthscale_derivative_against_finite_differences(name):
    r = np.linspace(0.01, 2, 17)
    ell, eps = 0.45, 1e-6
    _, analytic = kernel_and_derivative(name, r, ell)
    numeric = (kernel(name, r, ell + eps) - kernel(name, r, ell - eps)) / (2 * eps)
    np.testing.assert_allclose(analytic, numeric, rtol=1e-5, atol=1e-8)
    assert kernel(name, np.array([0.0]), ell)[0] == pytest.approx(1.0)


def test_unknown_kernel_names_the_value():
    for bad in ("rbf", "matern:-1", "matern:x", "matern:500"):
        with pytest.raises(InputError, match=repr(bad)):
            kernel(bad, np.zeros(2), 1.0)


@settings(max_examples=30, deadline=None)
@given(
    st.sampled_from(["se", "matern12", "matern32", "matern52", "matern:2"]),
    st.floats(0.05, 5.0),
    st.integers(0, 10_000),
)
def test_kernel_gram_matrices_are_psd(name, ell, seed):
    t = np.sort(np.random.default_rng(seed).uniform(0, 10, 30))
    gram = kernel(name, t[:, None] - t[None, :], ell)
    assert np.linalg.eigvalsh(gram).min() > -1e-8
