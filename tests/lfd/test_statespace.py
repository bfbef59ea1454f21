"""The state-space likelihood against the dense one: Matern kernels as SDEs, values, gradients, optima."""

from dataclasses import replace

import numpy as np
import pytest

from robocell.lfd import mpgpr, statespace
from robocell.lfd.errors import InputError
from robocell.lfd.gmm import gmr_responsibilities
from robocell.lfd.kernels import kernel
from robocell.lfd.mpgpr import fit_hyperparameters, log_marginal_likelihood, make_prior, prior_mean, sample_prior
from tests.lfd.test_mpgpr import random_prior

ORDERS = {"matern12": 1, "matern32": 2, "matern52": 3}


@pytest.mark.parametrize("name", ORDERS)
def test_state_space_reproduces_the_kernel(name):
    order, ell = ORDERS[name], 0.7
    _, p_inf, _, _ = statespace.matern_state_space(order, ell)
    for step in (0.01, 0.3, 2.0):
        a, q, _, _ = statespace.discrete_transition(order, ell, step)
        # Cov(f(t + step), f(t)) = (A P_inf)[0, 0]; the stationary covariance is kept.
        assert (a @ p_inf)[0, 0] == pytest.approx(kernel(name, step, ell), rel=1e-10)
        np.testing.assert_allclose(a @ p_inf @ a.T + q, p_inf, atol=1e-12 * np.abs(p_inf).max())


@pytest.mark.parametrize("order", [1, 2, 3])
def test_transition_derivatives_match_finite_differences(order):
    ell, step, eps = 0.4, 0.05, 1e-6
    _, _, da, dq = statespace.discrete_transition(order, ell, step)
    up = statespace.discrete_transition(order, ell * np.exp(eps), step)
    down = statespace.discrete_transition(order, ell * np.exp(-eps), step)
    np.testing.assert_allclose(da, (up[0] - down[0]) / (2 * eps), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(dq, (up[1] - down[1]) / (2 * eps), rtol=1e-6, atol=1e-9)


def state_space_terms(prior, times, samples):
    residuals = samples - prior_mean(prior, times)[None]
    h = gmr_responsibilities(prior.gmm, times)
    return statespace.log_likelihood(
        prior.kernels, prior.lengthscales, prior.noise, prior.conditional, h, times, residuals, with_gradient=True
    )


@pytest.mark.parametrize("name", ORDERS)
@pytest.mark.parametrize("uniform", [True, False])
def test_value_and_gradient_equal_the_dense_likelihood(name, uniform):
    prior = random_prior(7, kernels=name)
    rng = np.random.default_rng(8)
    times = np.linspace(0, 5, 40) if uniform else np.sort(rng.uniform(0, 5, 40))
    samples = sample_prior(prior, times, 4, rng) + 0.03 * rng.standard_normal((4, 40, 2))
    value, grad = state_space_terms(prior, times, samples)
    dense_value, dense_grad = log_marginal_likelihood(prior, times, samples, with_gradient=True)
    assert value == pytest.approx(dense_value, rel=1e-11)
    np.testing.assert_allclose(grad, dense_grad, rtol=1e-7, atol=1e-7 * np.abs(dense_grad).max())


@pytest.mark.parametrize(("lengthscale", "noise"), [(20.0, 1e-6), (0.05, 1e-9), (2.0, 1e-2)])
def test_gradient_stays_exact_for_long_lengthscales_and_tiny_noise(lengthscale, noise):
    """Long lengthscales make the transition noise nearly singular and tiny noise the filter nearly so."""
    base = random_prior(3, kernels="matern52")
    prior = make_prior(base.gmm, base.duration, "matern52", np.full(3, lengthscale), np.full(2, noise))
    rng = np.random.default_rng(4)
    times = np.linspace(0, 5, 80)
    samples = sample_prior(base, times, 3, rng) + 0.01 * rng.standard_normal((3, 80, 2))
    value, grad = state_space_terms(prior, times, samples)
    dense_value, dense_grad = log_marginal_likelihood(prior, times, samples, with_gradient=True)
    assert value == pytest.approx(dense_value, rel=1e-9)
    np.testing.assert_allclose(grad, dense_grad, rtol=1e-6, atol=1e-6 * np.abs(dense_grad).max())


def test_a_kept_workspace_gives_the_very_same_values_and_follows_a_change_of_size():
    """The buffers a search keeps between evaluations (lfd.mpgpr.fit_hyperparameters) change nothing: other
    hyperparameters, then a longer grid (new buffers), then the first again, each bit for bit as without."""
    prior = random_prior(9, kernels="matern52")
    rng = np.random.default_rng(10)
    workspace = {}
    for n, factor in ((30, 1.0), (30, 1.8), (50, 0.6), (30, 1.0)):
        times = np.linspace(0, 5, n)
        samples = sample_prior(prior, times, 3, np.random.default_rng(n)) + 0.02 * rng.standard_normal((3, n, 2))
        residuals = samples - prior_mean(prior, times)[None]
        h = gmr_responsibilities(prior.gmm, times)
        terms = (prior.kernels, prior.lengthscales * factor, prior.noise, prior.conditional, h, times, residuals)
        fresh = statespace.log_likelihood(*terms, with_gradient=True)
        kept = statespace.log_likelihood(*terms, with_gradient=True, workspace=workspace)
        assert kept[0] == fresh[0] and np.array_equal(kept[1], fresh[1])
        assert workspace["cov"].shape[0] == n
        dense = log_marginal_likelihood(replace(prior, lengthscales=prior.lengthscales * factor), times, samples)
        assert kept[0] == pytest.approx(dense, rel=1e-10)


def test_fit_through_the_filter_finds_the_dense_optimum():
    prior = random_prior(5, kernels="matern52")
    rng = np.random.default_rng(6)
    times = np.linspace(0, 5, 40)
    samples = sample_prior(prior, times, 3, rng) + 0.02 * rng.standard_normal((3, 40, 2))
    start = make_prior(prior.gmm, prior.duration, "matern52")
    dense = fit_hyperparameters(start, times, samples, method="dense")
    filtered = fit_hyperparameters(start, times, samples, method="filter")
    assert filtered.log_likelihood == pytest.approx(dense.log_likelihood, rel=1e-8)
    np.testing.assert_allclose(filtered.prior.lengthscales, dense.prior.lengthscales, rtol=1e-3)
    np.testing.assert_allclose(filtered.prior.noise, dense.prior.noise, rtol=1e-3)


def test_only_half_integer_matern_kernels_have_a_state_space_form():
    assert statespace.supports(("matern52", "matern52"))
    assert not statespace.supports(("matern52", "matern32"))
    assert not statespace.supports(("se",)) and not statespace.supports(("matern:2",))
    prior = random_prior(1, kernels="se")
    assert mpgpr.likelihood_method(prior, 10_000) == "dense"
    assert mpgpr.likelihood_method(random_prior(1), 10_000) == "filter"
    assert mpgpr.likelihood_method(random_prior(1), 10) == "dense"
    with pytest.raises(InputError, match="no state-space form") as info:
        log_marginal_likelihood(prior, np.linspace(0, 5, 4), np.zeros((2, 4, 2)), method="filter")
    assert info.value.field == "kernels"


@pytest.mark.parametrize("name", ["matern32", "matern52"])
def test_reverse_mode_gradient_matches_the_dense_one_with_more_components_and_outputs(name):
    """Four components, three outputs, five demos, an irregular grid: every hyperparameter's adjoint path."""
    prior = random_prior(11, k=4, d=3, kernels=name)
    rng = np.random.default_rng(12)
    times = np.sort(rng.uniform(0, 5, 35))
    samples = sample_prior(prior, times, 5, rng) + 0.02 * rng.standard_normal((5, 35, 3))
    value, grad = state_space_terms(prior, times, samples)
    dense_value, dense_grad = log_marginal_likelihood(prior, times, samples, with_gradient=True, method="dense")
    assert value == pytest.approx(dense_value, rel=1e-11)
    np.testing.assert_allclose(grad, dense_grad, rtol=1e-7, atol=1e-7 * np.abs(dense_grad).max())
    assert np.all(np.abs(grad) > 1e-6 * np.abs(grad).max())  # every entry takes part
