"""MP-GPR-PC against independent references: the kernel assembled pair by pair, a dense joint Gaussian
solve, the sample covariance, scipy's Gaussian density; the incremental update against the batch solve."""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.linalg import block_diag
from scipy.optimize import minimize_scalar
from scipy.stats import invgamma, multivariate_normal
from scipy.stats import t as student_t

from robocell.lfd.demos import demos_from_arrays
from robocell.lfd.errors import InputError, ModelError, ViaPointError
from robocell.lfd.gmm import gmr_responsibilities
from robocell.lfd.kernels import kernel
from robocell.lfd.mpgpr import checked_model_via_points, prior_mean
from robocell.lfd.mpgpr_pc import (
    DEFAULT_REACH_FRACTION,
    LOCAL_SCALE_DOF,
    LOCAL_SCALE_MIXTURE,
    NO_MIXTURE,
    MemberEvidence,
    MixturePosterior,
    PCPosterior,
    PCPrior,
    PCTerm,
    adaptation_errors,
    best_shape,
    checked_pc_term,
    chosen_local_scale,
    condition_dense,
    demo_components,
    fit_pc_term,
    gaussian_log_evidences,
    kernel_matrix,
    marginal_covariances,
    pc_kernel,
    pc_mean,
    pointwise_amplitude,
    scale_objective,
    student_amplitude,
    via_log_evidences,
    with_local_mixture,
    with_reach,
)
from robocell.lfd.skill import Skill, learn_skill, plan


def synthetic_demos(n_demos: int, n: int, seed: int):
    """Demos of one 2-D motion whose amplitude and end point vary together (a shared whole-motion mode)."""
    rng = np.random.default_rng(seed)
    times, positions = [], []
    for _ in range(n_demos):
        t = np.linspace(0.0, 3.0, n)
        phase, gain = t / 3.0, rng.normal(1.0, 0.2)
        y = np.column_stack([0.3 * gain * np.sin(np.pi * phase), 0.2 * phase * gain])
        times.append(t)
        positions.append(y + 0.003 * rng.standard_normal(y.shape))
    return demos_from_arrays(times, positions)


@pytest.fixture(scope="module")
def learned():
    demos = synthetic_demos(n_demos=4, n=40, seed=5)
    skill, _ = learn_skill(demos, n_components=2, n_points=30)
    return skill


@pytest.fixture(scope="module")
def prior(learned):
    # A finite reach, c != 1 and a partial coupling so that every part of the kernel is exercised.
    pc = learned.pc
    term = checked_pc_term(pc.grid, pc.offset, pc.factors, 0.7, 1.3, 0.4 * learned.duration, 1.6, 0.35)
    return PCPrior(learned.prior, term)


def reference_kernel(prior: PCPrior, t_a, t_b):
    """Block (i, j) = a sum_k h_k h_k' C_k kappa_k(|t_i - t_j|; c l_k) + b rho F(t_i) F(t_j)^T o G, pair by pair,
    G with lambda on and off the diagonal written out."""
    base, pc = prior.base, prior.pc
    d = base.n_outputs
    h_a, h_b = gmr_responsibilities(base.gmm, t_a), gmr_responsibilities(base.gmm, t_b)

    def f(t):  # (r, D) by np.interp per component and output
        return np.array([[np.interp(t, pc.grid, pc.factors[j, :, e]) for e in range(d)] for j in range(pc.rank)])

    g = np.full((d, d), pc.coupling)
    np.fill_diagonal(g, 1.0)
    out = np.zeros((t_a.size * d, t_b.size * d))
    for i, ta in enumerate(t_a):
        for j, tb in enumerate(t_b):
            lag = abs(ta - tb)
            local = sum(
                h_a[i, k] * h_b[j, k] * base.conditional[k] * kernel(name, lag, pc.lengthscale_factor * ell)
                for k, (name, ell) in enumerate(zip(base.kernels, base.lengthscales))
            )
            rho = np.exp(-0.5 * (lag / pc.reach) ** 2)
            out[i * d : (i + 1) * d, j * d : (j + 1) * d] = pc.local_scale * local + pc.pc_scale * rho * g * (
                f(ta).T @ f(tb)
            )
    return out


def via_points(skill, n=3, offset=0.05):
    t = np.linspace(0.1, 0.9, n) * skill.duration
    return checked_model_via_points(skill.prior, t, prior_mean(skill.prior, t) + offset)


def test_kernel_matches_the_pair_by_pair_assembly(prior):
    t_a = np.array([0.0, 0.37, 1.21, 2.9])
    t_b = np.array([0.05, 1.0, 2.2])
    assert np.allclose(kernel_matrix(prior, t_a, t_b), reference_kernel(prior, t_a, t_b))
    blocks = marginal_covariances(prior, t_a)
    full = reference_kernel(prior, t_a, t_a)
    for i in range(t_a.size):
        assert np.allclose(blocks[i], full[2 * i : 2 * i + 2, 2 * i : 2 * i + 2])
    assert np.linalg.eigvalsh(kernel_matrix(prior, prior.pc.grid)).min() > -1e-12


def test_components_are_the_sample_covariance():
    rng = np.random.default_rng(0)
    residuals = rng.standard_normal((5, 7, 2))
    offset, factors = demo_components(residuals)
    assert np.allclose(offset, residuals.mean(0))
    flat = residuals.reshape(5, -1)
    assert np.allclose(np.tensordot(factors, factors, axes=([0], [0])).reshape(14, 14), np.cov(flat, rowvar=False))
    # Coupling 0: each output's own sample covariance, nothing between outputs.
    term = checked_pc_term(np.arange(7.0), offset, factors, 1.0, 1.0, np.inf, 1.0, 0.0)
    low_rank = pc_kernel(term, term.grid, term.grid).reshape(7, 2, 7, 2)
    assert np.allclose(low_rank[:, 0, :, 1], 0.0)
    assert np.allclose(low_rank[:, 1, :, 1], np.cov(residuals[:, :, 1], rowvar=False))


def dense_joint_solve(prior: PCPrior, query, t_v, y_v, s_v):
    """Posterior mean (N D,) and covariance (N D, N D) of the Gaussian prior with the pair-by-pair kernel."""
    k_vv = reference_kernel(prior, t_v, t_v) + np.kron(np.eye(t_v.size), s_v[0])
    k_qv = reference_kernel(prior, query, t_v)
    k_qq = reference_kernel(prior, query, query)
    gain = np.linalg.solve(k_vv, k_qv.T).T
    dense_mean = pc_mean(prior, query).reshape(-1) + gain @ (y_v - pc_mean(prior, t_v)).reshape(-1)
    return dense_mean, k_qq - gain @ k_qv.T


def test_posterior_matches_a_dense_joint_solve(learned, prior):
    t_v, y_v, s_v = via_points(learned)
    query = np.linspace(0.0, learned.duration, 17)
    mean, cov = condition_dense(prior, query, t_v, y_v, s_v)
    dense_mean, dense_cov = dense_joint_solve(prior, query, t_v, y_v, s_v)
    assert np.allclose(mean.reshape(-1), dense_mean, atol=1e-9, rtol=0)
    for i in range(query.size):
        assert np.allclose(cov[i], dense_cov[2 * i : 2 * i + 2, 2 * i : 2 * i + 2], atol=1e-12, rtol=0)


def scaled_local(prior: PCPrior, scale: float) -> PCPrior:
    """The Gaussian member of the mixture: local amplitude scale x a, no mixture."""
    pc = prior.pc
    term = checked_pc_term(
        pc.grid,
        pc.offset,
        pc.factors,
        scale * pc.local_scale,
        pc.pc_scale,
        pc.reach,
        pc.lengthscale_factor,
        pc.coupling,
    )
    return PCPrior(prior.base, term)


@pytest.mark.parametrize("offset", [0.0, 0.02, 0.3])
def test_mixture_evidence_is_scipys_density_and_the_posterior_that_of_its_mode(learned, prior, offset):
    mixed = PCPrior(prior.base, with_local_mixture(prior.pc, LOCAL_SCALE_MIXTURE))
    t_v, y_v, s_v = via_points(learned, n=4, offset=offset)
    evidences = via_log_evidences(mixed, t_v, y_v, s_v)
    expected = [
        multivariate_normal(
            pc_mean(prior, t_v).reshape(-1),
            reference_kernel(scaled_local(prior, s), t_v, t_v) + np.kron(np.eye(t_v.size), s_v[0]),
        ).logpdf(y_v.reshape(-1))
        for s in LOCAL_SCALE_MIXTURE
    ]
    assert np.allclose(evidences, expected, rtol=1e-9, atol=1e-8)
    # The inverse-gamma density of s (times s, the log grid's spacing), written out.
    log_prior = [
        np.log(invgamma(0.5 * LOCAL_SCALE_DOF, scale=0.5 * LOCAL_SCALE_DOF).pdf(s) * s) for s in LOCAL_SCALE_MIXTURE
    ]
    mode = LOCAL_SCALE_MIXTURE[int(np.argmax(np.add(expected, log_prior)))]
    assert chosen_local_scale(mixed, t_v, y_v, s_v) == mode
    query = np.linspace(0.0, learned.duration, 13)
    mean, cov = condition_dense(mixed, query, t_v, y_v, s_v)
    dense_mean, dense_cov = dense_joint_solve(scaled_local(prior, mode), query, t_v, y_v, s_v)
    assert np.allclose(mean.reshape(-1), dense_mean, atol=1e-9, rtol=0)
    for i in range(query.size):
        assert np.allclose(cov[i], dense_cov[2 * i : 2 * i + 2, 2 * i : 2 * i + 2], atol=1e-12, rtol=0)


def test_mixture_posterior_follows_the_mode_one_via_point_at_a_time(learned, prior):
    """After every addition: each member's evidence equals the batch evidence, and mean and covariance (on the
    grid, elsewhere, and the joint one) equal the dense solve of the mode, also when far via-points move the mode
    (its posterior is then formed anew from that member's factor)."""
    mixed = PCPrior(prior.base, with_local_mixture(prior.pc, LOCAL_SCALE_MIXTURE))
    t_v = np.array([0.2, 0.35, 0.5, 0.6, 0.8]) * learned.duration
    y_v = pc_mean(prior, t_v) + np.array([[0.0], [0.01], [0.3], [0.3], [0.0]])
    s_v = np.repeat(1e-6 * np.eye(2)[None], t_v.size, axis=0)
    query = np.linspace(0.0, learned.duration, 11)
    posterior = MixturePosterior(mixed, query)
    scales = []
    for j in range(t_v.size):
        posterior.add_via_point(t_v[j], y_v[j])
        assert np.allclose(
            posterior._evidence.log_evidences, via_log_evidences(mixed, t_v[: j + 1], y_v[: j + 1], s_v[: j + 1])
        )
        scales.append(posterior.local_scale)
        assert posterior.local_scale == chosen_local_scale(mixed, t_v[: j + 1], y_v[: j + 1], s_v[: j + 1])
        mean, cov = condition_dense(mixed, query, t_v[: j + 1], y_v[: j + 1], s_v[: j + 1])
        assert np.allclose(posterior.mean, mean, atol=1e-9, rtol=0)
        assert np.allclose(posterior.covariance, cov, atol=1e-12, rtol=0)
        elsewhere = np.array([0.13, 0.55, 0.9]) * learned.duration
        dense_mean, dense_cov = dense_joint_solve(
            scaled_local(prior, posterior.local_scale), elsewhere, t_v[: j + 1], y_v[: j + 1], s_v[: j + 1]
        )
        at, at_cov = posterior.predict(elsewhere)
        assert np.allclose(at.reshape(-1), dense_mean, atol=1e-9, rtol=0)
        assert np.allclose(
            at_cov, [dense_cov[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] for i in range(3)], atol=1e-12, rtol=0
        )
        _, joint = dense_joint_solve(
            scaled_local(prior, posterior.local_scale), query, t_v[: j + 1], y_v[: j + 1], s_v[: j + 1]
        )
        assert np.allclose(posterior.full_covariance, joint, atol=1e-12, rtol=0)
    assert len(set(scales)) > 1  # the mode moved on the way
    batch = MixturePosterior(mixed, query).add_via_points(t_v, y_v, s_v)
    assert np.allclose(batch.mean, posterior.mean) and batch.local_scale == posterior.local_scale
    # All or nothing: a batch with a time already taken leaves the posterior as it was.
    with pytest.raises(ViaPointError):
        batch.add_via_points([0.1 * learned.duration, t_v[0]], y_v[:2])
    assert batch.n_via == t_v.size and np.allclose(batch.mean, posterior.mean)
    # Also when its first via-point moved the mode before the second was refused.
    near = MixturePosterior(mixed, query).add_via_points(t_v[:2], y_v[:2], s_v[:2])
    mean, cov, scale = near.mean.copy(), near.covariance, near.local_scale
    far = pc_mean(prior, t_v[2:3]) + 0.3
    assert MixturePosterior(mixed, query).add_via_points(t_v[:3], np.vstack([y_v[:2], far])).local_scale != scale
    with pytest.raises(ViaPointError):
        near.add_via_points([t_v[2], t_v[0]], np.vstack([far, y_v[:1]]))
    assert near.local_scale == scale and np.allclose(near.mean, mean) and np.allclose(near.covariance, cov)
    near.add_via_point(t_v[3], y_v[3])
    mean, cov = condition_dense(mixed, query, t_v[[0, 1, 3]], y_v[[0, 1, 3]], s_v[:3])
    assert np.allclose(near.mean, mean, atol=1e-9, rtol=0) and np.allclose(near.covariance, cov, atol=1e-12, rtol=0)


def test_mixture_refuses_a_singular_via_point_and_keeps_serving(learned, prior):
    """A via-point 1e-8 s after an exact one, with a covariance just below zero (inside the validation's
    tolerance): the mode's covariance is no longer positive definite, ModelError names the field, nothing
    changes, and the next addition is the dense solve again."""
    mixed = PCPrior(prior.base, with_local_mixture(prior.pc, LOCAL_SCALE_MIXTURE))
    query = np.linspace(0.0, learned.duration, 11)
    t_v = np.array([0.4, 0.7]) * learned.duration
    y_v = pc_mean(prior, t_v) + 0.01
    posterior = MixturePosterior(mixed, query).add_via_point(t_v[0], y_v[0], np.zeros((2, 2)))
    mean, cov, scale = posterior.mean.copy(), posterior.covariance, posterior.local_scale
    evidences = posterior._evidence.log_evidences
    with pytest.raises(ModelError, match="singular") as raised:
        posterior.add_via_point(t_v[0] + 1e-8, y_v[0], -1e-13 * np.eye(2))
    assert raised.value.field == "via_points.covariance"
    assert posterior.n_via == 1 and posterior.local_scale == scale
    assert np.array_equal(posterior.mean, mean) and np.array_equal(posterior.covariance, cov)
    assert np.array_equal(posterior._evidence.log_evidences, evidences)
    s_v = np.stack([np.zeros((2, 2)), 1e-6 * np.eye(2)])
    posterior.add_via_point(t_v[1], y_v[1], s_v[1])
    dense_mean, dense_cov = condition_dense(mixed, query, t_v, y_v, s_v)
    assert np.allclose(posterior.mean, dense_mean, atol=1e-9, rtol=0) and np.allclose(
        posterior.covariance, dense_cov, atol=1e-12
    )


def test_a_member_that_stops_being_positive_definite_is_never_the_mode():
    """MemberEvidence on hand-made blocks: with a local covariance of -I the member s = 10 is not positive
    definite (-10 I + 5 I), s = 1 is (4 I): s = 10 gets -inf evidence and is never chosen, s = 1 keeps
    scipy's density; when the required member fails, nothing changes."""
    evidence = MemberEvidence((1.0, 10.0), 2)
    residual = np.array([0.3, -0.2])
    no_rows = np.zeros((2, 0))
    blocks = (-np.eye(2), 5.0 * np.eye(2), np.zeros((2, 2)))
    assert evidence.add(blocks[0], blocks[1], blocks[2], residual, required=1) is None
    assert evidence._size == 0 and np.all(np.isfinite(evidence.log_evidences))
    assert evidence.add(np.hstack([no_rows, blocks[0]]), blocks[1], blocks[2], residual, required=0) is not None
    expected = multivariate_normal(np.zeros(2), 4.0 * np.eye(2)).logpdf(residual)
    assert np.allclose(evidence.log_evidences, [expected, -np.inf])
    assert evidence.mode(np.array([0.0, 1e6])) == 0


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    d=st.integers(1, 3),
    n=st.integers(1, 6),
    tilt=st.one_of(st.just(0.0), st.floats(0.2, 0.4)),
)
def test_member_evidences_are_the_dense_densities_after_every_addition(seed, d, n, tilt):
    """MemberEvidence fed one block row at a time equals gaussian_log_evidences of the dense stacked covariances
    s local + rest + S_v after every addition (1e-9 relative), members that stop being positive definite
    included (-inf from then on, never the mode): with ``tilt`` the local covariance has the eigenvalue
    -tilt, so the large members fail by the last addition at the latest, and s = 1 never does."""
    rng = np.random.default_rng(seed)
    size = n * d
    x = rng.standard_normal((size, size - 1))
    local = x @ x.T / size - tilt * np.eye(size)
    y = rng.standard_normal((size, size))
    rest = y @ y.T / (4 * size)
    noise = [0.5 * np.eye(d) + 0.1 * np.diag(rng.random(d)) for _ in range(n)]
    residual = rng.standard_normal(size)
    scales = np.array([1.0, 10.0, 100.0, 1000.0])
    evidence = MemberEvidence(scales, d)
    for j in range(n):
        m, new = (j + 1) * d, slice(j * d, (j + 1) * d)
        assert evidence.add(local[new, :m], rest[new, :m], noise[j], residual[new], required=0) is not None
        stacked = scales[:, None, None] * local[:m, :m] + rest[:m, :m] + block_diag(*noise[: j + 1])
        assume(np.all(np.abs(np.linalg.eigvalsh(stacked)[:, 0]) > 1e-6))  # no member on the edge of failing
        expected = gaussian_log_evidences(stacked, residual[:m])[0]
        got = evidence.log_evidences
        assert np.array_equal(np.isfinite(got), np.isfinite(expected))
        assert np.allclose(got[np.isfinite(got)], expected[np.isfinite(expected)], rtol=1e-9, atol=0)
        assert np.isfinite(got[evidence.mode(np.zeros(scales.size))])
    if tilt:
        assert np.isinf(evidence.log_evidences[-1])


def test_far_via_points_raise_the_local_scale(learned, prior):
    """Via-points 30 cm outside the demos choose a larger local amplitude, and the band widens with it."""
    mixed = PCPrior(prior.base, with_local_mixture(prior.pc, LOCAL_SCALE_MIXTURE))
    t_v = np.array([0.45, 0.5, 0.55]) * learned.duration
    y_v = pc_mean(prior, t_v) + 0.3
    s_v = np.repeat(1e-6 * np.eye(2)[None], 3, axis=0)
    assert chosen_local_scale(mixed, t_v, y_v, s_v) > 1.0
    grid = prior.pc.grid
    wide = condition_dense(mixed, grid, t_v, y_v, s_v)[1]
    assert np.all(
        np.diagonal(wide, axis1=1, axis2=2)
        >= np.diagonal(condition_dense(prior, grid, t_v, y_v, s_v)[1], axis1=1, axis2=2) - 1e-15
    )
    assert with_local_mixture(prior.pc, NO_MIXTURE).local_mixture == (1.0,)


def added_one_by_one_against_the_dense_solve(prior, query, t_v, y_v, s_v) -> PCPosterior:
    """A PCPosterior on ``query`` given the via-points one at a time, its mean and per-time covariance
    checked against the dense solve on the via-points so far after each."""
    posterior = PCPosterior(prior, query)
    for j in range(t_v.size):
        posterior.add_via_point(t_v[j], y_v[j], s_v[j])
        mean, cov = condition_dense(prior, query, t_v[: j + 1], y_v[: j + 1], s_v[: j + 1])
        assert np.allclose(posterior.mean, mean, rtol=0, atol=1e-10)
        assert np.allclose(posterior.covariance, cov, rtol=0, atol=1e-12)
    return posterior


def test_incremental_update_equals_the_batch_solve(learned, prior):
    t_v, y_v, s_v = via_points(learned, n=4)
    query = np.linspace(0.0, learned.duration, 23)
    posterior = added_one_by_one_against_the_dense_solve(prior, query, t_v, y_v, s_v)
    # Anywhere else and as one joint covariance: the same dense solve.
    elsewhere = np.array([0.11, 0.6, 1.7]) * learned.duration / 2
    mean, cov = condition_dense(prior, elsewhere, t_v, y_v, s_v)
    assert np.allclose(posterior.predict(elsewhere)[0], mean, atol=1e-10, rtol=0)
    assert np.allclose(posterior.predict(elsewhere)[1], cov, atol=1e-12, rtol=0)
    k_qv = reference_kernel(prior, query, t_v)
    gain = np.linalg.solve(reference_kernel(prior, t_v, t_v) + np.kron(np.eye(4), s_v[0]), k_qv.T).T
    assert np.allclose(
        posterior.full_covariance, reference_kernel(prior, query, query) - gain @ k_qv.T, atol=1e-12, rtol=0
    )
    before = posterior.mean.copy()
    with pytest.raises(ViaPointError) as err:
        posterior.add_via_points([0.5 * learned.duration, t_v[1]], y_v[:2])
    assert err.value.field.startswith("via_points[")
    assert np.array_equal(posterior.mean, before) and posterior.n_via == 4


@pytest.mark.parametrize(("coupling", "reach"), [(0.0, np.inf), (1.0, np.inf), (0.6, 0.2)])
def test_every_addition_equals_the_batch_solve_at_any_coupling_and_reach(learned, coupling, reach):
    """The component term's row as b (F^T F) o G rho per block: uncoupled, fully coupled, tapered, each addition
    against the dense solve on the via-points so far."""
    pc = learned.pc
    term = checked_pc_term(pc.grid, pc.offset, pc.factors, 0.7, 1.3, reach * learned.duration, 1.0, coupling)
    prior = PCPrior(learned.prior, term)
    t_v, y_v, s_v = via_points(learned, n=3)
    query = np.linspace(0.0, learned.duration, 11)
    added_one_by_one_against_the_dense_solve(prior, query, t_v, y_v, s_v)


def test_leave_one_out_objective_is_the_held_out_gaussian_density(learned):
    grid = learned.pc.grid
    demos = synthetic_demos(n_demos=4, n=40, seed=5)
    from robocell.lfd.align import align_demos

    aligned = align_demos(demos, n_points=30)
    assert np.allclose(aligned.times, grid)
    log_params = np.log([0.8, 1.5, 1.2])
    value = scale_objective(learned.prior, grid, aligned.positions, reach=np.inf)(log_params)
    residuals = aligned.positions - prior_mean(learned.prior, grid)[None]
    expected = 0.0
    for m in range(4):
        others = np.delete(residuals, m, axis=0)
        offset, factors = demo_components(others)
        term = checked_pc_term(grid, offset, factors, 0.8, 1.5, np.inf, 1.2)
        cov = kernel_matrix(PCPrior(learned.prior, term), grid) + np.kron(np.eye(30), np.diag(learned.prior.noise))
        expected += multivariate_normal(np.zeros(60), cov).logpdf((residuals[m] - offset).reshape(-1))
    assert value == pytest.approx(expected, rel=1e-9)


def test_reach_leaves_the_prior_band_and_localises_the_adaptation(learned, prior):
    grid = prior.pc.grid
    wide = PCPrior(prior.base, with_reach(prior.pc, np.inf))
    narrow = PCPrior(prior.base, with_reach(prior.pc, 0.02 * learned.duration))
    assert np.allclose(marginal_covariances(wide, grid), marginal_covariances(narrow, grid))
    # One via-point: with a short reach the component term no longer carries it far away.
    t_v, y_v, s_v = via_points(learned, n=1, offset=0.1)
    far = grid < 0.2 * learned.duration
    shift_wide = np.abs(condition_dense(wide, grid, t_v, y_v, s_v)[0] - pc_mean(wide, grid))[far].max()
    shift_narrow = np.abs(condition_dense(narrow, grid, t_v, y_v, s_v)[0] - pc_mean(narrow, grid))[far].max()
    assert shift_narrow < shift_wide


def test_skill_round_trip_and_skills_without_components(learned):
    assert learned.pc.reach == pytest.approx(DEFAULT_REACH_FRACTION * learned.duration)
    assert learned.pc.local_mixture == LOCAL_SCALE_MIXTURE
    assert Skill.from_dict(learned.to_dict()).pc.local_mixture == LOCAL_SCALE_MIXTURE
    query = np.linspace(0.0, learned.duration, 11)
    t_v, y_v, _ = via_points(learned)
    again = Skill.from_dict(learned.to_dict())
    a, b = plan(learned, "mpgpr_pc", query, t_v, y_v), plan(again, "mpgpr_pc", query, t_v, y_v)
    assert np.allclose(a.mean, b.mean) and np.allclose(a.covariance, b.covariance)
    old = learned.to_dict()
    del old["pc"]
    stored_before = Skill.from_dict(old)
    with pytest.raises(ModelError) as err:
        plan(stored_before, "mpgpr_pc", query, t_v, y_v)
    assert err.value.field == "method"
    assert np.allclose(plan(stored_before, "mpgpr", query, t_v, y_v).mean, plan(learned, "mpgpr", query, t_v, y_v).mean)


@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("pc_reach_fraction", -1.0),
        ("pc_reach_fraction", 0.0),
        ("pc_criterion", "x"),
        ("pc_amplitude", "y"),
        ("pc_scale_prior", "z"),
    ],
)
def test_mpgpr_pc_options_are_refused_by_the_name_the_caller_gave(option, value):
    # A negative reach fraction was refused as field "reach" with the reach in seconds, after the fits.
    demos = synthetic_demos(3, 40, seed=1)
    with pytest.raises(InputError) as err:
        learn_skill(demos, n_components=2, optimise_hyperparameters=False, **{option: value})
    assert (err.value.field, err.value.value) == (option, value)


def test_a_skill_record_of_a_newer_format_is_refused(learned):
    record = learned.to_dict()
    for version in (2, 0, True, "1"):
        with pytest.raises(InputError) as err:
            Skill.from_dict({**record, "format": version})
        assert (err.value.field, err.value.value) == ("format", version)
    assert Skill.from_dict({k: v for k, v in record.items() if k != "format"}).n_points == learned.n_points


def test_demos_that_keep_one_orientation_round_trip_and_plan_with_every_method():
    # A tool held pointing down throughout (the usual taught grasp) leaves no orientation residual: the orientation
    # model's component term has rank 0, which a stored skill must read back as such (it was refused as shape (0,)).
    from robocell.lfd.demos import Demo
    from robocell.lfd.skill import METHODS

    s = np.linspace(0.0, 1.0, 60)
    down = np.tile([1.0, 0.0, 0.0, 0.0], (s.size, 1))
    demos = [
        Demo(
            3.0 * s,
            np.c_[0.3 + 0.2 * s + 0.01 * k, 0.1 * np.sin(np.pi * s) * (1 + 0.2 * k), 0.2 + 0.01 * k * s],
            orientations=down,
        )
        for k in range(5)
    ]
    skill, _ = learn_skill(demos, n_components=2, optimise_hyperparameters=False)
    assert skill.orientation.tangent.pc.rank == 0
    again = Skill.from_dict(skill.to_dict())
    assert again.orientation.tangent.pc.factors.shape == (0, *skill.orientation.tangent.pc.offset.shape)
    query = np.linspace(0.0, skill.duration, 21)
    for method in METHODS:
        planned = plan(again, method, query, [1.5], [[0.42, 0.1, 0.36]])
        assert np.allclose(np.abs(planned.orientations @ down[0]), 1.0, atol=1e-9), method
        assert np.allclose(planned.mean, plan(skill, method, query, [1.5], [[0.42, 0.1, 0.36]]).mean), method


def test_objective_gradient_matches_finite_differences(learned):
    from robocell.lfd.align import align_demos

    aligned = align_demos(synthetic_demos(n_demos=4, n=40, seed=5), n_points=12)
    objective = scale_objective(learned.prior, aligned.times, aligned.positions, reach=2.0)
    x = np.log([0.8, 1.5, 1.2])
    _, grad = objective(x, with_gradient=True)
    eps = 1e-5
    numeric = [(objective(x + eps * e) - objective(x - eps * e)) / (2 * eps) for e in np.eye(3)]
    assert np.allclose(grad, numeric, rtol=1e-4, atol=1e-6)


@pytest.fixture(scope="module")
def five_demos(learned):
    from robocell.lfd.align import align_demos

    return align_demos(synthetic_demos(n_demos=5, n=40, seed=7), n_points=30)


def dense_inner_errors(base, grid, positions, counts, weights, compared=None):
    """Per held-out demo and via-point count: the squared error of the dense plan of the prior with the other
    demos' components and ``weights`` (checked_pc_term's arguments after the factors), through via-points read
    off the held-out demo, m^2, averaged over the grid indices ``compared`` (default all); yields (held, count
    index, error, prior, (t_v, y_v, s_v))."""
    compared = np.arange(grid.size) if compared is None else compared
    residuals = positions - prior_mean(base, grid)[None]
    for held in range(positions.shape[0]):
        offset, comps = demo_components(np.delete(residuals, held, axis=0))
        shaped = PCPrior(base, checked_pc_term(grid, offset, comps, *weights))
        for v, n in enumerate(counts):
            t_v = np.arange(1, n + 1) / (n + 1) * grid[-1]
            y_v = np.column_stack([np.interp(t_v, grid, positions[held, :, e]) for e in range(positions.shape[2])])
            s_v = np.repeat(1e-6 * np.eye(positions.shape[2])[None], n, axis=0)
            mean, _ = condition_dense(shaped, grid[compared], t_v, y_v, s_v)
            error = np.mean(np.sum((mean - positions[held][compared]) ** 2, axis=1))
            yield held, v, error, shaped, (t_v, y_v, s_v)


def test_adaptation_errors_match_a_dense_solve_per_shape(learned, five_demos):
    """Each entry (per held-out demo and via-point count, and their average) against the posterior mean of a
    PCPrior built for that shape and held-out demo."""
    grid, positions = five_demos.times, five_demos.positions
    base, reach = learned.prior, 0.5 * learned.duration
    ratios, factors, couplings, counts = (0.05, 2.0), (1.0, 3.0), (0.0, 0.6), (1, 3)
    errors = adaptation_errors(base, grid, positions, ratios, factors, couplings, reach, counts)
    per_fold = adaptation_errors(base, grid, positions, ratios, factors, couplings, reach, counts, per_fold=True)
    assert per_fold.shape == (5, len(counts), 2, 2, 2)
    for i, c in enumerate(factors):
        for j, ratio in enumerate(ratios):
            for k, lam in enumerate(couplings):
                total = 0.0
                for held, v, error, _, _ in dense_inner_errors(
                    base, grid, positions, counts, (ratio, 1.0, reach, c, lam)
                ):
                    assert per_fold[held, v, i, j, k] == pytest.approx(error, rel=1e-8)
                    total += error
                assert errors[i, j, k] == pytest.approx(total / (5 * len(counts)), rel=1e-8)


def test_a_long_grid_compares_at_the_adaptation_points_and_keeps_the_whole_grids_choice(monkeypatch):
    """A grid longer than ADAPTATION_POINTS: every entry is the dense plan's squared error averaged at
    adaptation_points (evenly spaced, both ends), within 2 % of its average over the whole grid, and the shape
    of least error is the one the whole grid gives."""
    from robocell.lfd import mpgpr_pc
    from robocell.lfd.align import align_demos

    n_points = 3 * mpgpr_pc.ADAPTATION_POINTS + 1
    aligned = align_demos(synthetic_demos(n_demos=5, n=n_points, seed=11), n_points=n_points)
    grid, positions = aligned.times, aligned.positions
    base = learn_skill(synthetic_demos(n_demos=4, n=40, seed=5), n_components=2, n_points=30)[0].prior
    base = replace(base, duration=aligned.duration)
    compared = mpgpr_pc.adaptation_points(grid)
    assert compared.size == mpgpr_pc.ADAPTATION_POINTS and compared[0] == 0 and compared[-1] == grid.size - 1
    step = grid[1] - grid[0]  # evenly spaced to within one grid step
    assert np.all(np.abs(np.diff(grid[compared]) - grid[-1] / (compared.size - 1)) <= step + 1e-12)
    assert np.array_equal(mpgpr_pc.adaptation_points(grid[:100]), np.arange(100))  # a default grid: whole
    ratios, factors, couplings, counts, reach = (0.01, 0.3, 3.0), (1.0, 4.0), (0.0, 1.0), (1, 3), 1.0
    shapes = (ratios, factors, couplings, reach, counts)
    errors = adaptation_errors(base, grid, positions, *shapes, per_fold=True)
    for i, c in enumerate(factors):
        for j, ratio in enumerate(ratios[:2]):
            for held, v, error, _, _ in dense_inner_errors(
                base, grid, positions, counts, (ratio, 1.0, reach, c, 1.0), compared
            ):
                assert errors[held, v, i, j, 1] == pytest.approx(error, rel=1e-8)
    averaged = errors.mean(axis=(0, 1))
    monkeypatch.setattr(mpgpr_pc, "ADAPTATION_POINTS", grid.size)
    whole = adaptation_errors(base, grid, positions, *shapes)
    assert np.allclose(averaged, whole, rtol=0.02)
    assert np.argmin(averaged) == np.argmin(whole)


@settings(max_examples=200, deadline=None)
@given(n_points=st.integers(2, 5000), at_most=st.integers(2, 400))
def test_evenly_spaced_indices_keep_both_ends_and_at_most_the_count(n_points, at_most):
    from robocell.lfd.mpgpr_pc import evenly_spaced

    index = evenly_spaced(n_points, at_most)
    assert index[0] == 0 and index[-1] == n_points - 1 and np.all(np.diff(index) > 0)
    assert index.size == min(n_points, at_most)  # no two rounded to the same index
    ideal = (n_points - 1) / (index.size - 1)
    assert np.all(np.abs(np.diff(index) - ideal) <= 1.0)


def test_pointwise_amplitude_maximises_the_per_time_likelihood(learned, five_demos):
    grid, positions = five_demos.times, five_demos.positions
    base, ratio, c, lam = learned.prior, 0.3, 2.0, 0.5
    residuals = positions - prior_mean(base, grid)[None]

    def log_likelihood(s):
        total = 0.0
        for held in range(5):
            offset, comps = demo_components(np.delete(residuals, held, axis=0))
            shaped = PCPrior(base, checked_pc_term(grid, offset, comps, s * ratio, s, np.inf, c, lam))
            blocks = marginal_covariances(shaped, grid)
            e = residuals[held] - offset
            total += sum(multivariate_normal(np.zeros(2), blocks[i]).logpdf(e[i]) for i in range(grid.size))
        return total

    best = pointwise_amplitude(base, grid, positions, ratio, c, lam)
    assert log_likelihood(best) > max(log_likelihood(0.9 * best), log_likelihood(1.1 * best))
    eps = 1e-4
    assert (log_likelihood(best * (1 + eps)) - log_likelihood(best * (1 - eps))) / (2 * eps) == pytest.approx(
        0, abs=1e-3
    )


def test_student_amplitude_maximises_the_per_value_student_likelihood(learned, five_demos):
    """Against scipy's Student-t density per held-out value, its maximiser found by a bounded scalar search
    (independent of the EM fixed point), and its relation to the Gaussian amplitude (smaller: the t does not
    read the large standardised residuals of a noisy variance estimate as spread)."""
    grid, positions = five_demos.times, five_demos.positions
    base, ratio, c, lam = learned.prior, 0.3, 2.0, 0.5
    residuals = positions - prior_mean(base, grid)[None]
    dof = positions.shape[0] - 2
    held_out = []
    for held in range(positions.shape[0]):
        offset, comps = demo_components(np.delete(residuals, held, axis=0))
        shaped = PCPrior(base, checked_pc_term(grid, offset, comps, ratio, 1.0, np.inf, c, lam))
        variances = np.diagonal(marginal_covariances(shaped, grid), axis1=1, axis2=2)
        held_out.append((residuals[held] - offset, variances))

    def log_likelihood(s):
        return sum(float(np.sum(student_t(dof, scale=np.sqrt(s * v)).logpdf(e))) for e, v in held_out)

    best = student_amplitude(base, grid, positions, ratio, c, lam)
    search = minimize_scalar(lambda x: -log_likelihood(np.exp(x)), bounds=(-12, 6), method="bounded")
    assert best == pytest.approx(np.exp(search.x), rel=1e-3)
    assert log_likelihood(best) >= log_likelihood(np.exp(search.x)) - 1e-6
    assert best < pointwise_amplitude(base, grid, positions, ratio, c, lam)
    with pytest.raises(InputError) as caught:
        student_amplitude(base, grid, positions[:2], ratio, c, lam)
    assert caught.value.field == "positions"


def test_adaptation_errors_of_the_plan_used_match_a_dense_solve(learned, five_demos):
    """With each shape's amplitude and the local scale mixture, each entry against condition_dense of a PCPrior
    built for that shape, amplitude and mixture (which conditions on the mode of s): the errors of the plan a
    request gets. The via-points choose s = 1 for some shapes and s > 1 for others."""
    grid, positions = five_demos.times, five_demos.positions
    base, reach = learned.prior, 0.5 * learned.duration
    ratios, factors, couplings, counts = (0.05, 2.0), (1.0, 3.0), (0.0, 0.6), (1, 3)
    amplitudes = np.random.default_rng(5).uniform(0.05, 2.0, (2, 2, 2))
    args = (base, grid, positions, ratios, factors, couplings, reach, counts)
    per_fold = adaptation_errors(*args, per_fold=True, amplitudes=amplitudes, local_mixture=LOCAL_SCALE_MIXTURE)
    chosen = set()
    for i, c in enumerate(factors):
        for j, ratio in enumerate(ratios):
            for k, lam in enumerate(couplings):
                amp = amplitudes[i, j, k]
                weights = (amp * ratio, amp, reach, c, lam, LOCAL_SCALE_MIXTURE)
                for held, v, error, shaped, via in dense_inner_errors(base, grid, positions, counts, weights):
                    assert per_fold[held, v, i, j, k] == pytest.approx(error, rel=1e-6)
                    chosen.add(chosen_local_scale(shaped, *via) > 1.0)
    assert chosen == {False, True}
    # One member and unit amplitudes: the Gaussian prior b = 1, a = ratio (the default).
    unit = adaptation_errors(*args, amplitudes=np.ones((2, 2, 2)), local_mixture=(1.0,))
    assert np.allclose(unit, adaptation_errors(*args), rtol=1e-12)


def test_shape_amplitudes_are_each_shapes_amplitude(learned, five_demos):
    from robocell.lfd import mpgpr_pc

    grid, positions = five_demos.times, five_demos.positions
    ratios, factors, couplings = (0.01, 0.3, 5.0), (1.0, 4.0), (0.0, 0.5, 1.0)
    for name, reference in (("student", student_amplitude), ("gaussian", pointwise_amplitude)):
        amplitudes = mpgpr_pc.shape_amplitudes(learned.prior, grid, positions, ratios, factors, couplings, name)
        for i, c in enumerate(factors):
            for j, ratio in enumerate(ratios):
                for k, lam in enumerate(couplings):
                    expected = reference(learned.prior, grid, positions, ratio, c, lam)
                    assert amplitudes[i, j, k] == pytest.approx(expected, rel=1e-9)


def test_fit_takes_the_shape_of_least_adaptation_error(learned, five_demos):
    from robocell.lfd import mpgpr_pc

    grid, positions = five_demos.times, five_demos.positions
    shapes = (mpgpr_pc.SHAPE_RATIOS, mpgpr_pc.SHAPE_LENGTHSCALE_FACTORS, mpgpr_pc.SHAPE_COUPLINGS)
    term, figures = fit_pc_term(learned.prior, grid, positions, reach=np.inf, local_mixture=LOCAL_SCALE_MIXTURE)
    assert figures["criterion"] == "adaptation" and term.local_mixture == LOCAL_SCALE_MIXTURE
    errors = adaptation_errors(learned.prior, grid, positions, *shapes, np.inf)
    assert figures["adaptation_rmse"] == pytest.approx(np.sqrt(errors.min()))
    ratio = term.local_scale / term.pc_scale
    assert np.isclose(ratio, mpgpr_pc.SHAPE_RATIOS).any()
    # The amplitude scales the chosen shape: the Student-t one by default, the Gaussian one on request.
    shape = (ratio, term.lengthscale_factor, term.coupling)
    assert figures["amplitude"] == "student"
    assert term.pc_scale == pytest.approx(student_amplitude(learned.prior, grid, positions, *shape))
    gaussian, _ = fit_pc_term(learned.prior, grid, positions, reach=np.inf, amplitude="gaussian")
    assert gaussian.pc_scale == pytest.approx(pointwise_amplitude(learned.prior, grid, positions, *shape))
    assert gaussian.local_scale / gaussian.pc_scale == pytest.approx(ratio)
    # The inner error of the plan used (each shape's amplitude, the mode of the mixture) on request.
    term, figures = fit_pc_term(
        learned.prior, grid, positions, np.inf, "adaptation_mixture", local_mixture=LOCAL_SCALE_MIXTURE
    )
    amplitudes = mpgpr_pc.shape_amplitudes(learned.prior, grid, positions, *shapes, "student")
    errors = adaptation_errors(
        learned.prior, grid, positions, *shapes, np.inf, amplitudes=amplitudes, local_mixture=LOCAL_SCALE_MIXTURE
    )
    assert figures["criterion"] == "adaptation_mixture" and term.local_mixture == LOCAL_SCALE_MIXTURE
    assert figures["adaptation_rmse"] == pytest.approx(np.sqrt(errors.min()))
    shape = (term.local_scale / term.pc_scale, term.lengthscale_factor, term.coupling)
    assert term.pc_scale == pytest.approx(student_amplitude(learned.prior, grid, positions, *shape))
    for bad, field in ((dict(amplitude="median"), "amplitude"), (dict(criterion="median"), "criterion")):
        with pytest.raises(InputError) as caught:
            fit_pc_term(learned.prior, grid, positions, reach=np.inf, **bad)
        assert caught.value.field == field and caught.value.value == "median"
    # Two demos: no held-out spread to adapt to, the likelihood fits the weights.
    _, two = fit_pc_term(learned.prior, grid, positions[:2], reach=np.inf)
    assert two["criterion"] == "likelihood" and two["adaptation_rmse"] is None


def test_incremental_update_on_an_unevenly_spaced_component_grid(learned, prior):
    pc = prior.pc
    keep = np.unique(np.r_[0, np.round(np.geomspace(1, pc.grid.size - 1, 12)).astype(int)])
    term = checked_pc_term(pc.grid[keep], pc.offset[keep], pc.factors[:, keep], 0.7, 1.3, pc.reach, 1.6, 0.35)
    uneven = PCPrior(prior.base, term)
    t_v, y_v, s_v = via_points(learned, n=3)
    query = np.linspace(0.0, learned.duration, 19)
    posterior = PCPosterior(uneven, query).add_via_points(t_v, y_v, s_v)
    mean, cov = condition_dense(uneven, query, t_v, y_v, s_v)
    assert np.allclose(posterior.mean, mean, atol=1e-10, rtol=0) and np.allclose(
        posterior.covariance, cov, atol=1e-12, rtol=0
    )


def test_plans_on_one_grid_reuse_the_prior_terms_and_stay_independent(learned):
    """The kept query-grid terms give the same plan again, and a caller's changes to one answer (without
    via-points it is the prior itself) never reach the next one."""
    t_v, y_v, s_v = via_points(learned)
    query = np.linspace(0.0, learned.duration, 23)
    bare = plan(learned, "mpgpr_pc", query)
    bare.mean[:] += 1.0
    bare.covariance[:] *= 3.0
    again = plan(learned, "mpgpr_pc", query)
    fresh = condition_dense(PCPrior(learned.prior, learned.pc), query, t_v[:0], y_v[:0], s_v[:0])
    assert np.array_equal(again.mean, fresh[0]) and np.array_equal(again.covariance, fresh[1])
    through = plan(learned, "mpgpr_pc", query, t_v, y_v, s_v)
    expected = condition_dense(PCPrior(learned.prior, learned.pc), query, t_v, y_v, s_v)
    assert np.allclose(through.mean, expected[0], atol=1e-12, rtol=0) and np.allclose(through.covariance, expected[1])
    # Other via-points on the same grid (its kept responsibilities and components): the dense plan of the kernel
    # assembled pair by pair.
    kept = plan(learned, "mpgpr_pc", query, t_v[1:], y_v[1:] + 0.01, s_v[1:])
    scale = chosen_local_scale(PCPrior(learned.prior, learned.pc), t_v[1:], y_v[1:] + 0.01, s_v[1:])
    shaped = PCPrior(learned.prior, replace(learned.pc, local_scale=scale * learned.pc.local_scale))
    k_vv = reference_kernel(shaped, t_v[1:], t_v[1:]) + block_diag(*s_v[1:])
    k_qv = reference_kernel(shaped, query, t_v[1:])
    gain = np.linalg.solve(k_vv, ((y_v[1:] + 0.01) - pc_mean(shaped, t_v[1:])).reshape(-1))
    assert np.allclose(kept.mean, pc_mean(shaped, query) + (k_qv @ gain).reshape(-1, 2), atol=1e-10, rtol=0)


@pytest.mark.parametrize("mixture", [[], [0.5, 1.0], [1.0, float("nan")], "wide", [1.0, None]])
def test_a_bad_local_mixture_is_refused_by_name(prior, mixture):
    with pytest.raises(InputError) as err:
        with_local_mixture(prior.pc, mixture)
    assert err.value.field == "pc.local_mixture"
    record = with_local_mixture(prior.pc, LOCAL_SCALE_MIXTURE).to_dict()
    record["local_mixture"] = mixture
    with pytest.raises(InputError):
        PCTerm.from_dict(record)


@settings(max_examples=20, deadline=None)
@given(
    fractions=st.lists(st.floats(0.02, 0.98), min_size=1, max_size=5, unique=True),
    offsets=st.lists(st.floats(-0.4, 0.4), min_size=5, max_size=5),
)
def test_mixture_posterior_equals_the_dense_solve_on_generated_via_points(learned, prior, fractions, offsets):
    mixed = PCPrior(prior.base, with_local_mixture(prior.pc, LOCAL_SCALE_MIXTURE))
    t_v = np.sort(np.asarray(fractions)) * learned.duration
    if t_v.size > 1 and np.min(np.diff(t_v)) < 1e-3:
        return
    y_v = pc_mean(prior, t_v) + np.asarray(offsets[: t_v.size])[:, None]
    s_v = np.repeat(1e-6 * np.eye(2)[None], t_v.size, axis=0)
    query = np.linspace(0.0, learned.duration, 7)
    posterior = MixturePosterior(mixed, query)
    for j in range(t_v.size):
        posterior.add_via_point(t_v[j], y_v[j])
    mean, cov = condition_dense(mixed, query, t_v, y_v, s_v)
    assert posterior.local_scale == chosen_local_scale(mixed, t_v, y_v, s_v)
    assert np.allclose(posterior.mean, mean, atol=1e-8, rtol=0)
    assert np.allclose(posterior.covariance, cov, atol=1e-11, rtol=0)


def test_inner_evidences_are_each_held_out_priors_via_point_evidence(learned, five_demos):
    """Every fold's member evidences against via_log_evidences of the PCPrior built for that held-out demo."""
    from robocell.lfd.mpgpr_pc import inner_log_evidences

    grid, positions = five_demos.times, five_demos.positions
    base, reach, counts, mixture = learned.prior, 0.5 * learned.duration, (1, 3), (1.0, 10.0, 100.0)
    weights = (0.4, 1.7, reach, 2.0, 0.6)  # a, b, reach, c, lambda
    evidences = inner_log_evidences(base, grid, positions, 0.4, 1.7, 2.0, 0.6, mixture, reach, counts)
    assert evidences.shape == (5 * len(counts), len(mixture))
    for held, v, _, shaped, (t_v, y_v, s_v) in dense_inner_errors(base, grid, positions, counts, weights):
        s_v = np.repeat(1e-6 * np.eye(2)[None], t_v.size, axis=0)  # the default via-point covariance
        expected = via_log_evidences(shaped, t_v, y_v, s_v, mixture)
        assert np.allclose(evidences[held * len(counts) + v], expected, rtol=1e-8, atol=1e-6)


def synthetic_member_evidences(rng, weights, scales, n_folds):
    """Folds whose value is drawn from N(0, s) with s drawn from ``weights``: each member's log density."""
    members = rng.choice(len(scales), size=n_folds, p=weights)
    x = rng.standard_normal(n_folds) * np.sqrt(np.asarray(scales)[members])
    s = np.asarray(scales)[None]
    return -0.5 * x[:, None] ** 2 / s - 0.5 * np.log(2.0 * np.pi * s)


def test_learned_member_weights_recover_the_generating_weights_and_beat_a_grid():
    from robocell.lfd.mpgpr_pc import fit_local_scale_prior, scale_prior_log_marginal

    rng = np.random.default_rng(3)
    scales, truth = (1.0, 10.0, 100.0), np.array([0.6, 0.3, 0.1])
    evidences = synthetic_member_evidences(rng, truth, scales, 20000)
    weights, figures = fit_local_scale_prior(evidences, scales, "weights", floor=1e-4)
    assert np.allclose(weights, truth, atol=0.03) and weights.sum() == pytest.approx(1.0)
    # The EM optimum against a brute-force grid on the floored simplex (few folds: a rougher optimum).
    few = evidences[:40]
    weights, figures = fit_local_scale_prior(few, scales, "weights", floor=1e-3)
    assert figures["log_marginal"] == pytest.approx(scale_prior_log_marginal(few, weights))
    best = -np.inf
    for p0 in np.linspace(1e-3, 1 - 2e-3, 200):
        for p1 in np.linspace(1e-3, 1 - p0 - 1e-3, 200):
            best = max(best, scale_prior_log_marginal(few, np.array([p0, p1, 1.0 - p0 - p1])))
    assert figures["log_marginal"] >= best - 1e-6 and np.all(weights >= 1e-3 - 1e-12)
    # Evidences that all prefer s = 1 leave every other member exactly its floor: an obstacle can still move s.
    weights, _ = fit_local_scale_prior(np.tile([0.0, -5.0, -20.0], (10, 1)), scales, "weights", floor=1e-3)
    assert weights[1:] == pytest.approx([1e-3, 1e-3], rel=1e-3)


def test_learned_dof_is_the_grid_optimum_of_the_marginal_evidence():
    from robocell.lfd.mpgpr_pc import dof_prior, fit_local_scale_prior, scale_prior_log_marginal

    rng = np.random.default_rng(4)
    evidences = synthetic_member_evidences(
        rng, np.array([0.7, 0.2, 0.05, 0.03, 0.01, 0.005, 0.005]), LOCAL_SCALE_MIXTURE, 60
    )
    weights, figures = fit_local_scale_prior(evidences, LOCAL_SCALE_MIXTURE, "dof")
    grid = np.logspace(-2, 3, 2001)
    values = [scale_prior_log_marginal(evidences, dof_prior(LOCAL_SCALE_MIXTURE, nu)) for nu in grid]
    assert figures["log_marginal"] >= max(values) - 1e-6
    assert np.log(figures["dof"]) == pytest.approx(np.log(grid[int(np.argmax(values))]), abs=0.05)
    assert np.allclose(weights, dof_prior(LOCAL_SCALE_MIXTURE, figures["dof"]))
    # The family itself: the inverse-gamma(nu / 2, nu / 2) density times s, normalised over the members.
    s = np.asarray(LOCAL_SCALE_MIXTURE)
    density = invgamma.pdf(s, a=figures["dof"] / 2, scale=figures["dof"] / 2) * s
    expected = 0.993 * density / density.sum() + 1e-3
    assert np.allclose(weights, expected, rtol=1e-8)


def test_a_learned_scale_prior_is_stored_used_and_round_trips(five_demos):
    demos = synthetic_demos(n_demos=5, n=40, seed=7)
    skill, stats = learn_skill(demos, n_components=2, n_points=30, pc_scale_prior="weights")
    pc = skill.pc
    assert stats["pc_scale_prior"] == "weights" and len(pc.local_prior) == len(pc.local_mixture)
    assert sum(pc.local_prior) == pytest.approx(1.0) and min(pc.local_prior) >= 1e-3 - 1e-12
    again = Skill.from_dict(skill.to_dict())
    assert again.pc.local_prior == pytest.approx(pc.local_prior)
    # A term without the field (stored before it existed) keeps the inverse-gamma with nu = 1.
    record = skill.to_dict()
    del record["pc"]["local_prior"]
    assert Skill.from_dict(record).pc.local_prior is None
    # The mode of s is taken under the stored prior: a prior all but certain of s = 1000 moves it there.
    heavy = replace(pc, local_prior=(1e-12,) * 6 + (1.0 - 6e-12,))
    prior = PCPrior(skill.prior, heavy)
    t_v, y_v, s_v = via_points(skill, 2, 0.0)
    assert chosen_local_scale(prior, t_v, y_v, s_v) == 1000.0
    query = np.linspace(0.0, skill.duration, 9)
    mean, cov = condition_dense(prior, query, t_v, y_v, s_v)
    incremental = MixturePosterior(prior, query).add_via_points(t_v, y_v, s_v)
    assert incremental.local_scale == 1000.0 and np.allclose(incremental.mean, mean, atol=1e-9, rtol=0)
    with pytest.raises(InputError) as err:
        checked_pc_term(pc.grid, pc.offset, pc.factors, 1.0, 1.0, 1.0, local_mixture=(1.0, 10.0), local_prior=(1.0,))
    assert err.value.field == "pc.local_prior"


def test_the_shape_chosen_is_the_least_finite_error_and_none_finite_is_refused():
    errors = np.array([[[np.nan, 0.3], [0.2, np.inf]], [[0.5, 0.1], [np.nan, 0.4]]])
    assert best_shape(errors, ("matern52",)) == (1, 0, 1)
    with pytest.raises(ModelError) as caught:
        best_shape(np.full((2, 3), np.nan), ("matern:20",))
    assert caught.value.field == "kernels" and caught.value.value == ["matern:20"]
