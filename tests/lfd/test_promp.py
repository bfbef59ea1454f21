"""ProMP baseline against independent references: dense Gaussian conditioning, weight recovery."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robocell.lfd.errors import DemonstrationError, InputError, ModelError, ViaPointError
from robocell.lfd.promp import ProMPModel, condition_promp, fit_promp, predict_promp, promp_basis


def reference_basis(phase, n_basis, width):
    """Written out per basis function: exp(-(z - c)^2 / (2 width^2)), normalised over the basis."""
    centres = [j / (n_basis - 1) for j in range(n_basis)] if n_basis > 1 else [0.0]
    rows = []
    for z in phase:
        values = np.array([np.exp(-((z - c) ** 2) / (2.0 * width**2)) for c in centres])
        rows.append(values / values.sum())
    return np.array(rows)


def demo_set(rng, n_demos=5, n_points=100, n_dims=3, duration=8.0):
    """Smooth random demos: a shared shape plus per-demo low-frequency perturbations, metres."""
    times = np.linspace(0.0, duration, n_points)
    phase = times / duration
    base = np.stack([0.4 * np.sin(np.pi * phase * (d + 1)) + 0.1 * d for d in range(n_dims)], axis=1)
    demos = []
    for _ in range(n_demos):
        amplitude = rng.normal(scale=0.02, size=(3, n_dims))
        wiggle = sum(amplitude[k] * np.cos((k + 1) * np.pi * phase)[:, None] for k in range(3))
        demos.append(base + wiggle)
    return times, np.array(demos)


def random_model(rng, n_basis, n_dims):
    size = n_basis * n_dims
    factor = rng.normal(size=(size, size)) / np.sqrt(size)
    return ProMPModel(
        weight_mean=rng.normal(size=size),
        weight_cov=factor @ factor.T + 0.1 * np.eye(size),
        n_basis=n_basis,
        n_dims=n_dims,
        width=0.1,
        duration=2.0,
        noise=0.01,
    )


def test_basis_matches_the_written_out_definition():
    phase = np.linspace(-0.1, 1.1, 37)
    np.testing.assert_allclose(promp_basis(phase, 35, 0.05), reference_basis(phase, 35, 0.05), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(promp_basis(phase, 35, 0.05).sum(axis=1), 1.0)


def test_conditioning_equals_a_dense_joint_gaussian_solve():
    rng = np.random.default_rng(1)
    n_basis, n_dims = 8, 2
    model = random_model(rng, n_basis, n_dims)
    via_times = np.array([0.3, 1.1, 1.7])
    via_positions = rng.normal(size=(3, n_dims))
    noise_factors = rng.normal(scale=0.1, size=(3, n_dims, n_dims))
    via_covariances = noise_factors @ noise_factors.transpose(0, 2, 1) + 1e-3 * np.eye(n_dims)

    # Joint Gaussian of (w, v) with v_j = H_j w + e_j, built independently of lfd.promp.
    basis = reference_basis(via_times / model.duration, n_basis, model.width)
    observation = np.zeros((3 * n_dims, n_basis * n_dims))
    noise = np.zeros((3 * n_dims, 3 * n_dims))
    for j in range(3):
        for d in range(n_dims):
            observation[j * n_dims + d, d * n_basis : (d + 1) * n_basis] = basis[j]
        noise[j * n_dims : (j + 1) * n_dims, j * n_dims : (j + 1) * n_dims] = via_covariances[j]
    mean_w, cov_w = model.weight_mean, model.weight_cov
    cov_wv = cov_w @ observation.T
    cov_vv = observation @ cov_w @ observation.T + noise
    expected_mean = mean_w + cov_wv @ np.linalg.solve(cov_vv, via_positions.reshape(-1) - observation @ mean_w)
    expected_cov = cov_w - cov_wv @ np.linalg.solve(cov_vv, cov_wv.T)

    posterior = condition_promp(model, via_times, via_positions, via_covariances)
    np.testing.assert_allclose(posterior.weight_mean, expected_mean, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(posterior.weight_cov, expected_cov, rtol=1e-8, atol=1e-10)
    # The original model is untouched (operations return new objects).
    np.testing.assert_array_equal(model.weight_mean, mean_w)


def test_posterior_passes_near_via_points_on_demo_data():
    rng = np.random.default_rng(2)
    times, demos = demo_set(rng)
    model = fit_promp(times, demos)
    # Via-points taken from one demo lie in the span of the weight distribution: with a tiny via-point
    # noise the posterior mean must pass through them.
    index = np.array([25, 68])
    via_times, via_positions = times[index], demos[0, index]
    _, prior_cov = predict_promp(model, via_times)
    posterior = condition_promp(model, via_times, via_positions, np.stack([1e-8 * np.eye(3)] * 2))
    mean_at_via, cov_at_via = predict_promp(posterior, via_times)
    assert np.max(np.linalg.norm(mean_at_via - via_positions, axis=1)) < 1e-3
    # Variance shrinks at the via-points.
    assert np.all(np.trace(cov_at_via, axis1=1, axis2=2) < 0.05 * np.trace(prior_cov, axis1=1, axis2=2))
    # Off the span (a 3.5 cm offset per axis at 6 via-points) the weight covariance's regulariser is what
    # lets the posterior follow: the stronger one misses less.
    via_times = times[[10, 25, 40, 55, 70, 85]]
    misses = []
    for regulariser in (1e-3, 1e-1):
        loose = fit_promp(times, demos, cov_regulariser=regulariser)
        offset_via = predict_promp(loose, via_times)[0] + 0.035
        mean_at_via, _ = predict_promp(condition_promp(loose, via_times, offset_via), via_times)
        misses.append(np.max(np.linalg.norm(mean_at_via - offset_via, axis=1)))
    assert misses[1] < 0.5 * misses[0]
    assert misses[1] < 0.01


def test_regularised_conditioning_stays_finite_far_outside_the_demos():
    # 10 weights a dimension and a via-point 1 m outside the demos: the public implementation diverges
    # silently here (misses of 1e9 m); the regularised, noisy conditioning must stay finite and bounded.
    rng = np.random.default_rng(3)
    times, demos = demo_set(rng)
    model = fit_promp(times, demos, n_basis=10)
    via_times = np.array([1.0, 4.0, 7.0])
    via_positions = predict_promp(model, via_times)[0] + 1.0
    posterior = condition_promp(model, via_times, via_positions)
    mean, cov = predict_promp(posterior, times)
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))
    # A compromise between the demos and the via-points: it moves towards them (every coordinate at every
    # via-point), never past them, and nowhere further from the prior mean than the 1 m they ask for.
    prior_mean = predict_promp(model, times)[0]
    moved = predict_promp(posterior, via_times)[0] - predict_promp(model, via_times)[0]
    assert np.all(moved > 0.05) and np.all(moved <= 1.0)
    assert np.max(np.abs(mean - prior_mean)) <= 1.0


def test_fit_recovers_a_known_weight_distribution():
    rng = np.random.default_rng(4)
    n_basis, n_dims, n_demos = 6, 2, 4000
    width, duration = 0.15, 3.0
    times = np.linspace(0.0, duration, 60)
    size = n_basis * n_dims
    true_mean = rng.normal(scale=0.2, size=size)
    factor = rng.normal(scale=0.05, size=(size, size))
    true_cov = factor @ factor.T + 1e-3 * np.eye(size)
    weights = rng.multivariate_normal(true_mean, true_cov, size=n_demos)
    basis = reference_basis(times / duration, n_basis, width)
    demos = np.einsum("nb,mdb->mnd", basis, weights.reshape(n_demos, n_dims, n_basis))
    model = fit_promp(times, demos, n_basis=n_basis, width=width, ridge=0.0, cov_regulariser=0.0)
    # Standard error of a sample mean is sqrt(var / M); allow 5 of them.
    tolerance = 5 * np.sqrt(np.diag(true_cov) / n_demos)
    assert np.all(np.abs(model.weight_mean - true_mean) < tolerance)
    relative = np.linalg.norm(model.weight_cov - true_cov) / np.linalg.norm(true_cov)
    assert relative < 0.1


def test_prediction_is_the_pushforward_of_the_weight_distribution():
    rng = np.random.default_rng(5)
    model = random_model(rng, 7, 3)
    times = np.array([0.0, 0.4, 1.9])
    mean, cov = predict_promp(model, times)
    basis = reference_basis(times / model.duration, 7, model.width)
    for i in range(times.size):
        observation = np.kron(np.eye(3), basis[i][None, :])  # (3, 21), dimension-major weights
        np.testing.assert_allclose(mean[i], observation @ model.weight_mean, rtol=1e-12)
        np.testing.assert_allclose(cov[i], observation @ model.weight_cov @ observation.T, rtol=1e-10)
    _, noisy = predict_promp(model, times, include_noise=True)
    np.testing.assert_allclose(noisy - cov, np.broadcast_to(0.01 * np.eye(3), cov.shape), atol=1e-14)


def test_dict_round_trip_is_plain_json():
    rng = np.random.default_rng(6)
    model = fit_promp(*demo_set(rng, n_points=40), n_basis=12)
    text = json.dumps(model.to_dict())
    again = ProMPModel.from_dict(json.loads(text))
    np.testing.assert_array_equal(again.weight_mean, model.weight_mean)
    np.testing.assert_array_equal(again.weight_cov, model.weight_cov)
    assert (again.n_basis, again.n_dims, again.width, again.duration, again.noise) == (
        model.n_basis,
        model.n_dims,
        model.width,
        model.duration,
        model.noise,
    )
    broken = model.to_dict()
    broken["weight_cov"] = broken["weight_cov"][:-1]
    with pytest.raises(InputError) as info:
        ProMPModel.from_dict(broken)
    assert info.value.field == "weight_cov"
    del broken["noise"]
    with pytest.raises(InputError) as info:
        ProMPModel.from_dict(broken)
    assert info.value.field == "noise"


def test_bad_inputs_raise_named_errors():
    rng = np.random.default_rng(7)
    times, demos = demo_set(rng, n_points=30)
    with pytest.raises(DemonstrationError) as info:
        fit_promp(times, demos[:1])
    assert info.value.field == "demos"
    with pytest.raises(InputError) as info:
        fit_promp(times[:-1], demos)
    assert info.value.field == "demos"
    with pytest.raises(InputError) as info:
        fit_promp(times[::-1], demos)
    assert info.value.field == "times"
    bad = demos.copy()
    bad[1, 3, 0] = np.nan
    with pytest.raises(InputError) as info:
        fit_promp(times, bad)
    assert "finite" in info.value.message
    model = fit_promp(times, demos, n_basis=10)
    with pytest.raises(ViaPointError):
        condition_promp(model, [1.0, 1.0], np.zeros((2, 3)))
    with pytest.raises(ViaPointError):
        condition_promp(model, [1.0], np.zeros((1, 2)))
    with pytest.raises(ModelError):
        # Zero via covariance on a model whose weight covariance was forced singular.
        singular = ProMPModel(
            weight_mean=model.weight_mean,
            weight_cov=np.zeros_like(model.weight_cov),
            n_basis=model.n_basis,
            n_dims=model.n_dims,
            width=model.width,
            duration=model.duration,
            noise=model.noise,
        )
        condition_promp(singular, [1.0], np.zeros((1, 3)), np.zeros((1, 3, 3)))
    assert condition_promp(model, [], np.zeros((0, 3))) is model


@settings(max_examples=25, deadline=None)
@given(
    st.integers(2, 9),
    st.integers(1, 3),
    st.integers(1, 4),
    st.integers(0, 2**31 - 1),
)
def test_posterior_covariances_are_symmetric_psd_and_shrink(n_basis, n_dims, n_via, seed):
    rng = np.random.default_rng(seed)
    model = random_model(rng, n_basis, n_dims)
    via_times = np.sort(rng.choice(np.linspace(0.0, model.duration, 50), size=n_via, replace=False))
    via_positions = rng.normal(size=(n_via, n_dims))
    posterior = condition_promp(model, via_times, via_positions, np.stack([1e-2 * np.eye(n_dims)] * n_via))
    query = np.linspace(0.0, model.duration, 23)
    _, prior_cov = predict_promp(model, query)
    _, cov = predict_promp(posterior, query)
    for covariance in (posterior.weight_cov, *cov):
        np.testing.assert_allclose(covariance, covariance.T, atol=1e-12)
        assert np.linalg.eigvalsh(covariance)[0] > -1e-9
    # Conditioning never increases the variance.
    assert np.all(np.trace(cov, axis1=1, axis2=2) <= np.trace(prior_cov, axis1=1, axis2=2) + 1e-9)
    # Conditioning on the via-points one at a time equals conditioning on all at once.
    sequential = model
    for j in range(n_via):
        sequential = condition_promp(
            sequential, via_times[j : j + 1], via_positions[j : j + 1], 1e-2 * np.eye(n_dims)[None]
        )
    np.testing.assert_allclose(sequential.weight_mean, posterior.weight_mean, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(sequential.weight_cov, posterior.weight_cov, rtol=1e-7, atol=1e-8)
