"""MP-GPR against independent references: ordinary GP regression, finite differences, dense solves, sampling."""

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import block_diag

from robocell.data import RAIL_P01_DIR
from robocell.lfd.demos import load_demo_dir
from robocell.lfd.errors import InputError, ModelError, ViaPointError
from robocell.lfd.gmm import checked_gmm
from robocell.lfd.kernels import kernel
from robocell.lfd.mpgpr import (
    MPGPRPosterior,
    condition_batch,
    fit_hyperparameters,
    log_marginal_likelihood,
    make_prior,
    prior_kernel,
    prior_marginal_covariances,
    prior_mean,
    sample_prior,
    tracking_covariances,
)
from robocell.lfd.skill import METHODS, Skill, learn_skill, plan
from tests.helpers import reference_gmr_mean

#: Closed-form kernels (one call for every component) and a mix with a Bessel Matern (one call each).
KERNEL_CHOICES = st.sampled_from(["matern52", "se", "matern12", ("matern32", "se", "matern:2")])


def random_prior(seed, k=3, d=2, duration=5.0, kernels="matern52"):
    rng = np.random.default_rng(seed)
    means = np.column_stack([np.linspace(0.5, duration - 0.5, k), rng.standard_normal((k, d))])
    covs = []
    for _ in range(k):
        a = rng.standard_normal((1 + d, 1 + d)) * 0.3
        covs.append(a @ a.T + np.diag([0.5] + [0.05] * d))
    gmm = checked_gmm(rng.dirichlet(np.ones(k) * 5), means, covs)
    return make_prior(gmm, duration, kernels, lengthscales=rng.uniform(0.3, 1.5, k), noise=np.full(d, 1e-3))


def constant_mean_prior(variance, lengthscale, kernel_name="matern52"):
    """One component with no time-output correlation: constant mean mu^y, kernel C kappa(t, t')."""
    cov = np.diag([4.0, *variance])
    gmm = checked_gmm([1.0], [[1.0, 0.3, -0.2][: 1 + len(variance)]], [cov])
    return make_prior(gmm, 3.0, kernel_name, lengthscales=[lengthscale], noise=np.full(len(variance), 1e-3))


def gp_regression(train_t, train_y, test_t, variance, lengthscale, noise, mean):
    """Textbook zero-mean GP regression on y - mean with kernel variance * kappa, one output."""

    def k(a, b):
        return variance * kernel("matern52", a[:, None] - b[None, :], lengthscale)

    a = k(train_t, train_t) + noise * np.eye(train_t.size)
    k_star = k(test_t, train_t)
    post_mean = mean + k_star @ np.linalg.solve(a, train_y - mean)
    post_cov = k(test_t, test_t) - k_star @ np.linalg.solve(a, k_star.T)
    return post_mean, post_cov


def test_one_component_constant_mean_is_ordinary_gp_regression():
    prior = constant_mean_prior([0.04], 0.6)
    train_t = np.array([0.2, 0.9, 1.7, 2.5])
    train_y = np.array([0.35, 0.1, 0.5, 0.2])
    test_t = np.linspace(0, 3, 13)
    noise = 1e-4
    mean, cov = condition_batch(prior, test_t, train_t, train_y[:, None], noise)
    expected_mean, expected_cov = gp_regression(train_t, train_y, test_t, 0.04, 0.6, noise, 0.3)
    np.testing.assert_allclose(mean[:, 0], expected_mean, atol=1e-10)
    np.testing.assert_allclose(cov[:, 0, 0], np.diag(expected_cov), atol=1e-12)
    incremental = MPGPRPosterior(prior, test_t).add_via_points(train_t, train_y[:, None], noise)
    np.testing.assert_allclose(incremental.full_covariance, expected_cov, atol=1e-12)


def test_one_component_two_outputs_is_coregionalised_gp():
    prior = constant_mean_prior([0.04, 0.09], 0.6)
    t = np.array([0.0, 0.5, 2.0])
    expected = np.kron(kernel("matern52", t[:, None] - t[None, :], 0.6), np.diag([0.04, 0.09]))
    np.testing.assert_allclose(prior_kernel(prior, t), expected, atol=1e-14)
    np.testing.assert_allclose(prior_mean(prior, t), np.tile([0.3, -0.2], (3, 1)))


@pytest.mark.parametrize("kernels", ["matern52", "se", ["matern12", "matern32", "matern:2"]])
def test_likelihood_gradient_matches_finite_differences(kernels):
    prior = random_prior(7, kernels=kernels)
    rng = np.random.default_rng(8)
    times = np.linspace(0, 5, 15)
    samples = sample_prior(prior, times, 4, rng) + 0.03 * rng.standard_normal((4, 15, 2))
    value, grad = log_marginal_likelihood(prior, times, samples, with_gradient=True)
    assert value == pytest.approx(log_marginal_likelihood(prior, times, samples))
    params = np.log(np.concatenate([prior.lengthscales, prior.noise]))
    k = prior.lengthscales.size
    eps = 1e-6
    for i in range(params.size):
        up, down = params.copy(), params.copy()
        up[i] += eps
        down[i] -= eps

        def f(p):
            return log_marginal_likelihood(
                make_prior(prior.gmm, prior.duration, prior.kernels, np.exp(p[:k]), np.exp(p[k:])), times, samples
            )

        numeric = (f(up) - f(down)) / (2 * eps)
        assert grad[i] == pytest.approx(numeric, rel=1e-5, abs=1e-6)


def test_likelihood_equals_dense_multivariate_normal():
    from scipy.stats import multivariate_normal

    prior = random_prior(9)
    times = np.linspace(0, 5, 8)
    y = sample_prior(prior, times, 2, np.random.default_rng(0))
    cov = prior_kernel(prior, times) + np.kron(np.eye(8), np.diag(prior.noise))
    mean = prior_mean(prior, times).reshape(-1)
    expected = sum(multivariate_normal(mean, cov).logpdf(s.reshape(-1)) for s in y)
    assert log_marginal_likelihood(prior, times, y) == pytest.approx(expected, rel=1e-10)


def lengthscale_problem(n_samples: int, n_times: int):
    """(true prior, times, noisy samples of it, a start far from it): lengthscale 0.5, noise 1e-3."""
    prior = constant_mean_prior([0.04], 0.5)
    times = np.linspace(0, 3, n_times)
    rng = np.random.default_rng(11)
    samples = sample_prior(prior, times, n_samples, rng)
    samples = samples + np.sqrt(1e-3) * rng.standard_normal((n_samples, n_times, 1))
    return prior, times, samples, make_prior(prior.gmm, prior.duration, "matern52", lengthscales=[2.0], noise=[1e-2])


def test_fit_recovers_lengthscale_from_samples():
    prior, times, samples, start = lengthscale_problem(30, 40)
    fit = fit_hyperparameters(start, times, samples)
    assert fit.prior.lengthscales[0] == pytest.approx(0.5, rel=0.15)
    assert fit.prior.noise[0] == pytest.approx(1e-3, rel=0.3)
    assert fit.log_likelihood >= log_marginal_likelihood(prior, times, samples) - 1.0


def test_the_hyperparameter_search_stops_where_its_check_raises():
    _prior, times, samples, start = lengthscale_problem(5, 20)
    calls = []

    class GiveUp(Exception):
        pass

    def check():
        calls.append(1)
        if len(calls) == 3:
            raise GiveUp

    with pytest.raises(GiveUp):
        fit_hyperparameters(start, times, samples, check=check)
    assert len(calls) == 3
    calls.clear()
    fit = fit_hyperparameters(start, times, samples, check=lambda: calls.append(1))
    assert len(calls) >= fit.iterations > 0  # checked at every evaluation of a search run to its end


def test_incremental_update_equals_dense_refit():
    prior = random_prior(12)
    rng = np.random.default_rng(13)
    query = np.linspace(0, 5, 30)
    via_t = rng.uniform(0, 5, 9)
    via_y = rng.standard_normal((9, 2))
    covs = [np.diag(rng.uniform(1e-5, 1e-3, 2)) for _ in range(9)]
    posterior = MPGPRPosterior(prior, query)
    for j in range(9):
        posterior.add_via_point(via_t[j], via_y[j], covs[j])
        mean, cov = condition_batch(prior, query, via_t[: j + 1], via_y[: j + 1], np.array(covs[: j + 1]))
        np.testing.assert_allclose(posterior.mean, mean, atol=1e-9)
        np.testing.assert_allclose(posterior.covariance, cov, atol=1e-11)
    other = np.linspace(-0.1, 5.1, 17)
    mean, cov = posterior.predict(other)
    dense_mean, dense_cov = condition_batch(prior, other, via_t, via_y, np.array(covs))
    np.testing.assert_allclose(mean, dense_mean, atol=1e-9)
    np.testing.assert_allclose(cov, dense_cov, atol=1e-11)


def test_a_posteriors_mean_and_covariance_are_copies():
    # Read before an addition, they stay as they were; written into, they leave the posterior alone.
    prior = random_prior(12)
    posterior = MPGPRPosterior(prior, np.linspace(0, 5, 30))
    mean, cov = posterior.mean, posterior.covariance
    posterior.add_via_point(2.5, np.ones(2), 1e-4 * np.eye(2))
    assert not np.allclose(mean, posterior.mean)
    np.testing.assert_array_equal(mean, MPGPRPosterior(prior, posterior.query_times).mean)
    expected = posterior.mean.copy()
    posterior.mean[:] = 0.0
    posterior.covariance[:] = 0.0
    np.testing.assert_array_equal(posterior.mean, expected)
    assert np.all(np.diagonal(posterior.covariance, axis1=1, axis2=2) > 0) and cov.shape == (30, 2, 2)


def test_many_tight_via_points_incrementally_equal_the_dense_solve():
    """40 via-points of 1e-8 m^2 in 3-D (an ill-conditioned factor grown past several buffer sizes), a refused
    one in between: the kept mean and per-time covariance equal one dense solve on the accepted via-points. The
    via-point covariance's condition number (3e8) amplifies rounding: orderings of the same sums differ by up to
    1.3e-9 m in the mean here (the incremental code before and after a rewrite, each against the dense solve)."""
    prior = random_prior(31, k=4, d=3)
    rng = np.random.default_rng(32)
    query = np.linspace(0, 5, 50)
    via_t = np.sort(rng.choice(np.linspace(0.05, 4.95, 400), 40, replace=False))
    via_y = prior_mean(prior, via_t) + 0.02 * rng.standard_normal((40, 3))
    posterior = MPGPRPosterior(prior, query)
    for j in range(40):
        posterior.add_via_point(via_t[j], via_y[j], 1e-8 * np.eye(3))
        if j == 20:
            with pytest.raises(ViaPointError, match="same time"):
                posterior.add_via_points([4.99, via_t[3]], np.zeros((2, 3)))
    mean, cov = condition_batch(prior, query, via_t, via_y, np.broadcast_to(1e-8 * np.eye(3), (40, 3, 3)))
    scale = np.abs(prior_marginal_covariances(prior, query)).max()
    np.testing.assert_allclose(posterior.mean, mean, rtol=0, atol=3e-9)
    np.testing.assert_allclose(posterior.covariance, cov, rtol=0, atol=1e-9 * scale)
    np.testing.assert_array_equal(posterior.via_times, via_t)


@settings(max_examples=20, deadline=None)
@given(
    st.integers(0, 10_000),
    st.integers(1, 3),
    st.integers(1, 7),
    KERNEL_CHOICES,
    st.sampled_from(["default", "scalar", "diagonal", "full"]),
)
def test_every_incremental_addition_equals_the_dense_solve(seed, d, n_via, kernels, form):
    """After each addition the kept mean and per-time covariance equal one dense solve on the via-points so far:
    closed-form kernels (one call for every component) and mixed ones with a Bessel Matern (one call each), one
    to three outputs, via-points in any order and up to the time range's tolerance, every covariance form."""
    prior = random_prior(seed % 50, k=3, d=d, kernels=kernels if isinstance(kernels, str) else list(kernels))
    rng = np.random.default_rng(seed)
    query = np.linspace(0, 5, 15)
    via_t = rng.choice(np.linspace(-0.2, 5.2, 300), n_via, replace=False)
    via_y = prior_mean(prior, via_t) + 0.05 * rng.standard_normal((n_via, d))
    covs = np.empty((n_via, d, d))
    posterior = MPGPRPosterior(prior, query)
    for j in range(n_via):
        if form == "default":
            given_cov, covs[j] = None, 1e-6 * np.eye(d)
        elif form == "scalar":
            given_cov = float(rng.uniform(1e-6, 1e-4))
            covs[j] = given_cov * np.eye(d)
        elif form == "diagonal":
            given_cov = covs[j] = np.diag(rng.uniform(1e-6, 1e-4, d))
        else:
            a = 1e-2 * rng.standard_normal((d, d))
            given_cov = covs[j] = a @ a.T + 1e-6 * np.eye(d)
        posterior.add_via_point(via_t[j], via_y[j], given_cov)
        mean, cov = condition_batch(prior, query, via_t[: j + 1], via_y[: j + 1], covs[: j + 1])
        np.testing.assert_allclose(posterior.mean, mean, rtol=0, atol=1e-9)
        np.testing.assert_allclose(posterior.covariance, cov, rtol=0, atol=1e-11)
    np.testing.assert_array_equal(posterior.via_covariances, covs)


def dense_posterior(prior, query, via_t, via_y, covs):
    """Textbook GP conditioning on the whole (N + n) D joint prior covariance (prior_kernel), per-time blocks."""
    d, n_q = prior.n_outputs, query.size
    joint = prior_kernel(prior, np.concatenate((query, via_t)))
    k_qv, k_vv = joint[: n_q * d, n_q * d :], joint[n_q * d :, n_q * d :]
    k_vv = k_vv + block_diag(*covs)
    gain = np.linalg.solve(k_vv, k_qv.T).T
    mean = prior_mean(prior, query).reshape(-1) + gain @ (via_y - prior_mean(prior, via_t)).reshape(-1)
    cov = joint[: n_q * d, : n_q * d] - gain @ k_qv.T
    blocks = cov.reshape(n_q, d, n_q, d)[np.arange(n_q), :, np.arange(n_q), :]
    return mean.reshape(n_q, d), blocks


@settings(max_examples=25, deadline=None)
@given(
    st.integers(0, 10_000),
    st.integers(1, 3),
    st.integers(1, 12),
    KERNEL_CHOICES,
    st.booleans(),
)
def test_one_shot_plan_equals_the_dense_joint_solve(seed, d, n_via, kernels, kept_grid):
    """condition_batch (the components' basis, no cross-covariance formed) equals GP conditioning on the dense
    joint covariance: closed-form and mixed kernels, one to three outputs, full via-point covariances, on a
    grid the prior keeps terms for and on one it has not seen (planned on twice: the kept terms give the same)."""
    prior = random_prior(seed % 50, k=3, d=d, kernels=kernels if isinstance(kernels, str) else list(kernels))
    rng = np.random.default_rng(seed)
    query = np.linspace(0, 5, 20) if kept_grid else np.sort(rng.uniform(-0.2, 5.2, 13))
    via_t = rng.choice(np.linspace(-0.2, 5.2, 300), n_via, replace=False)
    via_y = prior_mean(prior, via_t) + 0.05 * rng.standard_normal((n_via, d))
    a = 1e-2 * rng.standard_normal((n_via, d, d))
    covs = a @ a.transpose(0, 2, 1) + 1e-5 * np.eye(d)
    dense_mean, dense_cov = dense_posterior(prior, query, via_t, via_y, covs)
    for _ in range(2):
        mean, cov = condition_batch(prior, query, via_t, via_y, covs)
        np.testing.assert_allclose(mean, dense_mean, rtol=0, atol=1e-10)
        np.testing.assert_allclose(cov, dense_cov, rtol=0, atol=1e-10)


@pytest.mark.parametrize("n_via", [2, 12])
def test_both_one_shot_products_equal_the_dense_joint_solve(n_via):
    """K n <= N (2 via-points, 3 components, 20 times): the factor times the C_k; K n > N (12): L^-1 K_vq."""
    prior = random_prior(4, k=3, d=3)
    rng = np.random.default_rng(n_via)
    query, via_t = np.linspace(0, 5, 20), rng.uniform(0, 5, n_via)
    via_y = prior_mean(prior, via_t) + 0.05 * rng.standard_normal((n_via, 3))
    covs = np.broadcast_to(1e-4 * np.eye(3), (n_via, 3, 3))
    for got, expected in zip(
        condition_batch(prior, query, via_t, via_y, covs), dense_posterior(prior, query, via_t, via_y, covs)
    ):
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-10)


def test_a_one_shot_plan_with_a_singular_via_point_covariance_is_refused():
    """Two exact via-points 1e-8 s apart: A = K_vv + S_v is singular in double precision."""
    with pytest.raises(ModelError, match="singular") as raised:
        condition_batch(random_prior(3), np.linspace(0, 5, 10), [1.0, 1.0 + 1e-8], np.zeros((2, 2)), 0.0)
    assert raised.value.field == "via_points.covariance"


def test_repeated_query_grids_plan_as_a_fresh_prior_does():
    via_t, via_y = np.array([1.0, 3.5]), np.array([[0.2, -0.1], [0.4, 0.3]])
    prior = random_prior(5)
    for query in (np.linspace(0, 5, 30), np.linspace(0, 5, 31), np.linspace(0, 5, 30)):
        mean, cov = condition_batch(prior, query, via_t, via_y)
        fresh_mean, fresh_cov = condition_batch(random_prior(5), query, via_t, via_y)  # nothing kept yet
        np.testing.assert_array_equal(mean, fresh_mean)
        np.testing.assert_array_equal(cov, fresh_cov)
        mean[:] = 0.0  # the caller's arrays are its own
        cov[:] = 0.0
    np.testing.assert_array_equal(condition_batch(prior, query, via_t, via_y)[0], fresh_mean)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(1, 12))
def test_posterior_passes_plausible_via_points_within_noise_and_stays_psd(seed, n_via):
    prior = random_prior(seed % 50)
    rng = np.random.default_rng(seed)
    via_t = np.sort(rng.choice(np.linspace(0.1, 4.9, 200), n_via, replace=False))
    # Via-points drawn from the prior itself: plausible targets, which the posterior must reach.
    via_y = sample_prior(prior, via_t, 1, rng)[0]
    noise = 1e-6
    posterior = MPGPRPosterior(prior, np.linspace(0, 5, 40)).add_via_points(via_t, via_y, noise)
    mean, cov = posterior.predict(via_t)
    prior_var = np.trace(prior_marginal_covariances(prior, via_t), axis1=1, axis2=2)
    # Shrinkage towards the prior is at most noise / (prior variance + noise) of the residual.
    assert np.all(np.linalg.norm(mean - via_y, axis=1) <= 5 * np.sqrt(noise) + 1e-3 * np.sqrt(prior_var))
    full = posterior.full_covariance
    np.testing.assert_allclose(full, full.T, atol=1e-12)
    assert np.linalg.eigvalsh(full).min() > -1e-9
    assert np.all(np.trace(cov, axis1=1, axis2=2) <= 2 * noise + 1e-9 + 1e-6 * prior_var)


def test_posterior_samples_match_mean_and_covariance():
    prior = random_prior(14)
    posterior = MPGPRPosterior(prior, np.linspace(0, 5, 12)).add_via_points([1.0, 3.0], [[0.1, 0.2], [0.0, -0.1]], 1e-4)
    n = 40_000
    samples = posterior.sample(n, np.random.default_rng(15)).reshape(n, -1)
    sd = np.sqrt(np.diag(posterior.full_covariance))
    # Standard errors: mean sd / sqrt(n); covariance about sd_i sd_j sqrt(2 / n).
    assert np.all(np.abs(samples.mean(0) - posterior.mean.reshape(-1)) <= 5 * sd / np.sqrt(n) + 1e-12)
    assert np.all(
        np.abs(np.cov(samples.T) - posterior.full_covariance) <= 5 * np.outer(sd, sd) * np.sqrt(2 / n) + 1e-12
    )


def test_tracking_precision_scales_with_prior_covariance():
    prior = random_prior(16)
    t = np.array([1.0, 4.0])
    covs = tracking_covariances(prior, t, 100.0)
    np.testing.assert_allclose(covs, prior_marginal_covariances(prior, t) / 100.0, atol=1e-11)
    with pytest.raises(ViaPointError, match="precision"):
        tracking_covariances(prior, t, 0.0)


def test_via_point_errors():
    prior = random_prior(17)
    posterior = MPGPRPosterior(prior, np.linspace(0, 5, 10))
    with pytest.raises(ViaPointError, match="at least one via-point"):
        condition_batch(prior, [1.0], [], np.zeros((0, 2)))
    with pytest.raises(ViaPointError, match="outside the model's time range") as info:
        posterior.add_via_point(50.0, [0.0, 0.0])
    assert info.value.value == 50.0
    posterior.add_via_point(2.0, [0.0, 0.0])
    with pytest.raises(ViaPointError, match="same time t = 2.0"):
        posterior.add_via_point(2.0, [1.0, 1.0])
    with pytest.raises(ViaPointError, match="same time"):
        condition_batch(prior, [1.0], [1.0, 1.0], np.zeros((2, 2)))
    # The rejected points left the factorisation untouched: it equals one built from the accepted point alone.
    assert posterior.n_via == 1
    with pytest.raises(ViaPointError, match="via-points 0 and 2 are at the same time"):
        posterior.add_via_points([3.0, 2.0], [[1.0, 1.0], [1.0, 1.0]])  # all or nothing: 3.0 is not kept
    alone = MPGPRPosterior(prior, np.linspace(0, 5, 10)).add_via_point(2.0, [0.0, 0.0])
    np.testing.assert_array_equal(posterior.mean, alone.mean)
    np.testing.assert_array_equal(posterior.covariance, alone.covariance)
    assert posterior.n_via == 1
    # ... and it goes on from there like the other one.
    posterior.add_via_point(3.0, [1.0, 1.0])
    alone.add_via_point(3.0, [1.0, 1.0])
    np.testing.assert_array_equal(posterior.mean, alone.mean)
    np.testing.assert_array_equal(posterior.predict([2.5])[1], alone.predict([2.5])[1])
    with pytest.raises(InputError, match="one kernel per GMM component"):
        make_prior(prior.gmm, 5.0, ["se"])


@pytest.mark.parametrize(
    ("t", "position", "covariance", "field"),
    [
        (float("nan"), [0.0, 0.0], None, "via_points.t"),
        (5.3, [0.0, 0.0], None, "via_points[0].t"),
        (1.0, [0.0, float("inf")], None, "via_points.position"),
        (1.0, [0.0, 0.0, 0.0], None, "via_points.position"),
        (1.0, [0.0, 0.0], [[1e-6, 1e-7], [0.0, 1e-6]], "via_points[0].covariance"),
        (1.0, [0.0, 0.0], [[1e-6, 0.0], [0.0, -1e-3]], "via_points[0].covariance"),
        (1.0, [0.0, 0.0], np.eye(3), "via_points.covariance"),
    ],
)
def test_add_via_point_refuses_what_the_general_check_refuses(t, position, covariance, field):
    posterior = MPGPRPosterior(random_prior(17), np.linspace(0, 5, 10))
    with pytest.raises(ViaPointError) as info:
        posterior.add_via_point(t, position, covariance)
    assert info.value.field == field
    assert posterior.n_via == 0


def test_a_covariance_changed_after_it_was_accepted_is_checked_again():
    """The quick check remembers the last covariance it passed; the same array changed in place, or another
    one, is judged afresh."""
    posterior = MPGPRPosterior(random_prior(17), np.linspace(0, 5, 10))
    cov = np.diag([2e-6, 1e-6])
    posterior.add_via_point(1.0, [0.0, 0.0], cov)
    cov[1, 1] = -1e-3
    with pytest.raises(ViaPointError) as info:
        posterior.add_via_point(2.0, [0.0, 0.0], cov)
    assert info.value.field == "via_points[0].covariance"
    cov[0, 1] = 1e-7  # not symmetric
    cov[1, 1] = 1e-6
    with pytest.raises(ViaPointError):
        posterior.add_via_point(2.0, [0.0, 0.0], cov)
    assert posterior.n_via == 1


@pytest.mark.parametrize("covariance", [None, 2e-6, [[2e-6, 1e-7], [1e-7, 1e-6]], np.zeros((2, 2))])
def test_add_via_point_equals_the_generally_checked_batch(covariance):
    prior = random_prior(17)
    grid = np.linspace(0, 5, 10)
    one = (
        MPGPRPosterior(prior, grid)
        .add_via_point(1.5, [0.1, -0.2], covariance)
        .add_via_point(np.float64(5.1), np.array([0.0, 0.3]), covariance)
    )
    covs = covariance if covariance is None or np.ndim(covariance) == 0 else np.broadcast_to(covariance, (2, 2, 2))
    batch = MPGPRPosterior(prior, grid).add_via_points([1.5, 5.1], [[0.1, -0.2], [0.0, 0.3]], covs)
    np.testing.assert_allclose(one.mean, batch.mean, rtol=0, atol=1e-14)
    np.testing.assert_allclose(one.covariance, batch.covariance, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(one.via_covariances, batch.via_covariances)


@pytest.fixture(scope="module")
def pressing_skill():
    return learn_skill(load_demo_dir(RAIL_P01_DIR / "pressing", limit=5), learn_orientation=False)


def test_skill_round_trips_through_json_and_plans_every_method(pressing_skill):
    skill, stats = pressing_skill
    assert stats["n_demos"] == 5 and stats["converged"]
    again = Skill.from_dict(json.loads(json.dumps(skill.to_dict())))
    grid = skill.grid()
    via_t = np.array([2.0, 6.0])
    via_y = plan(skill, "gmr", via_t).mean + 0.01
    for method in METHODS:
        a = plan(skill, method, grid, via_t, via_y)
        b = plan(again, method, grid, via_t, via_y)
        np.testing.assert_allclose(a.mean, b.mean, atol=1e-12)
        np.testing.assert_allclose(a.covariance, b.covariance, atol=1e-14)
        assert a.mean.shape == (100, 3) and a.covariance.shape == (100, 3, 3)
    with pytest.raises(InputError, match="unknown method 'dmp'"):
        plan(skill, "dmp", grid)
    with pytest.raises(InputError, match="lacks field 'gmm'"):
        Skill.from_dict({k: v for k, v in skill.to_dict().items() if k != "gmm"})


def test_mpgpr_plan_without_via_points_is_gmr_mean(pressing_skill):
    skill, _ = pressing_skill
    grid = skill.grid()
    # Against a GMR mean written out per time and component (not lfd.gmm's code that both plans share).
    expected = reference_gmr_mean(skill.prior.gmm, grid)
    np.testing.assert_allclose(plan(skill, "mpgpr", grid).mean, expected, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(plan(skill, "gmr", grid).mean, expected, rtol=1e-9, atol=1e-12)
    # Kept per grid: a caller writing into its plan changes no later plan.
    first = plan(skill, "mpgpr", grid)
    first.mean[:] = 0.0
    first.covariance[:] = 0.0
    again = plan(skill, "mpgpr", grid)
    np.testing.assert_allclose(again.mean, expected, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(again.covariance, prior_marginal_covariances(skill.prior, grid), rtol=0, atol=0)


def test_a_via_point_an_ulp_from_a_grid_time_plans_finite_with_a_high_order_bessel_kernel():
    # matern:20's K_nu overflows at lags below 1e-15 lengthscales: the plan must stay finite and pass the point.
    skill, _ = learn_skill(
        load_demo_dir(RAIL_P01_DIR / "reaching", limit=5), kernels="matern:20", learn_orientation=False
    )
    grid = skill.grid()
    t = float(np.nextafter(grid[37], grid[38]))
    y = plan(skill, "gmr", [t]).mean + [0.0, 0.0, 0.05]
    for method in ("mpgpr", "mpgpr_pc"):
        result = plan(skill, method, np.append(grid, t), [t], y)
        assert np.all(np.isfinite(result.mean)) and np.all(np.isfinite(result.covariance)), method
        assert np.linalg.norm(result.mean[-1] - y[0]) < 2e-3, method


@pytest.mark.filterwarnings("ignore:overflow encountered", "ignore:invalid value encountered")
@pytest.mark.parametrize("method", sorted(set(METHODS) - {"gmr"}))
def test_a_plan_that_overflows_is_refused_not_returned_as_nan(method, pressing_skill):
    skill, _ = pressing_skill
    grid = skill.grid()
    with pytest.raises(ModelError) as caught:
        plan(skill, method, grid, grid[[30, 31]], [[1e308, 0, 0], [-1e308, 0, 0]])
    assert caught.value.field is not None
