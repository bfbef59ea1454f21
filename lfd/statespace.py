"""The MP-GPR training likelihood in O(N): half-integer Matern kernels as linear state-space models.

A unit-variance Matern kernel of smoothness nu = p - 1/2 (matern12, matern32, matern52) is the covariance of
the first coordinate of a p-dimensional linear SDE dz = F z dt + noise, stationary covariance P_inf. The MP-GPR
prior f(t) = sum_k h_k(t) L_k z_k(t), with L_k L_k^T = C_k and z_k holding D independent such processes of
lengthscale l_k, has exactly the kernel sum_k h_k h_k' C_k kappa_k (lfd.mpgpr). Its likelihood is then a Kalman
filter over the N times, and its gradient the expectation of the complete-data score under the
Rauch-Tung-Striebel smoother (Fisher's identity), both linear in N. The M demos share every covariance: only
the means carry one column per demo.

State layout: index ((k * D) + c) * p + r is derivative r of process c of component k.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm_frechet
from scipy.linalg.lapack import dpotrf, dpotrs

from robocell.lfd.errors import ModelError
from robocell.lfd.gmm import LOG_2PI

#: Kernel names with an exact state-space form, by state order p.
STATE_ORDER = {"matern12": 1, "matern32": 2, "matern52": 3}


def matern_state_space(order: int, lengthscale: float) -> tuple[np.ndarray, ...]:
    """Feedback matrix F, stationary covariance P_inf and their derivatives in log lengthscale (p, p) each,
    for the unit-variance Matern kernel of state order ``order`` (nu = order - 1/2); F in 1/s."""
    lam = np.sqrt(2.0 * order - 1.0) / lengthscale
    if order == 1:
        f, df = np.array([[-lam]]), np.array([[-1.0]])
        p_inf, dp_inf = np.ones((1, 1)), np.zeros((1, 1))
    elif order == 2:
        f = np.array([[0.0, 1.0], [-(lam**2), -2.0 * lam]])
        df = np.array([[0.0, 0.0], [-2.0 * lam, -2.0]])
        p_inf, dp_inf = np.diag([1.0, lam**2]), np.diag([0.0, 2.0 * lam])
    elif order == 3:
        f = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-(lam**3), -3.0 * lam**2, -3.0 * lam]])
        df = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [-3.0 * lam**2, -6.0 * lam, -3.0]])
        p_inf = np.array([[1.0, 0.0, -(lam**2) / 3.0], [0.0, lam**2 / 3.0, 0.0], [-(lam**2) / 3.0, 0.0, lam**4]])
        dp_inf = np.array(
            [[0.0, 0.0, -2.0 * lam / 3.0], [0.0, 2.0 * lam / 3.0, 0.0], [-2.0 * lam / 3.0, 0.0, 4.0 * lam**3]]
        )
    else:
        raise ValueError(f"state order must be 1, 2 or 3, got {order}")
    # d/d log l = -lam d/d lam
    return f, p_inf, -lam * df, -lam * dp_inf


def discrete_transition(order: int, lengthscale: float, step: float) -> tuple[np.ndarray, ...]:
    """A = expm(F step), Q = P_inf - A P_inf A^T and their derivatives in log lengthscale (p, p) each."""
    f, p_inf, df, dp_inf = matern_state_space(order, lengthscale)
    a, da = expm_frechet(f * step, df * step)
    q = p_inf - a @ p_inf @ a.T
    dq = dp_inf - da @ p_inf @ a.T - a @ dp_inf @ a.T - a @ p_inf @ da.T
    return a, 0.5 * (q + q.T), da, 0.5 * (dq + dq.T)


def supports(kernels) -> bool:
    """Whether every kernel name has a state-space form (one state order for all)."""
    return len({STATE_ORDER.get(name) for name in kernels} - {None}) == 1 and all(n in STATE_ORDER for n in kernels)


def _buffer(workspace: dict | None, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """An uninitialised array of ``shape``: the one kept in ``workspace`` under ``name`` when it has that shape
    (else a new one, kept there); always a new one without a workspace."""
    if workspace is None:
        return np.empty(shape)
    kept = workspace.get(name)
    if kept is None or kept.shape != shape:
        kept = workspace[name] = np.empty(shape)
    return kept


def _diagonal_blocks(blocks: int, p: int) -> np.ndarray:
    """Flat indices of the B diagonal p x p blocks of a (B p, B p) C-ordered matrix, shape (B p p,), in the
    order of a (B, p, p) array of blocks."""
    b, r, c = np.ogrid[:blocks, :p, :p]
    return (((b * p + r) * (blocks * p)) + b * p + c).reshape(-1)


def _apply_blocks(blocks: np.ndarray, x: np.ndarray) -> np.ndarray:
    """blockdiag(blocks) @ x for blocks (B, p, p) and x (..., B p, n), batched over the leading axes of x."""
    b, p, _ = blocks.shape
    lead, n = x.shape[:-2], x.shape[-1]
    return np.matmul(blocks, x.reshape(*lead, b, p, n)).reshape(*lead, b * p, n)


def _sandwich(blocks: np.ndarray, x: np.ndarray) -> np.ndarray:
    """A x A^T for A = blockdiag(blocks) and symmetric x (..., S, S)."""
    return _apply_blocks(blocks, np.swapaxes(_apply_blocks(blocks, x), -1, -2))


def log_likelihood(
    kernels,
    lengthscales: np.ndarray,
    noise: np.ndarray,
    conditional: np.ndarray,
    responsibilities: np.ndarray,
    times: np.ndarray,
    residuals: np.ndarray,
    with_gradient: bool = False,
    workspace: dict | None = None,
):
    """Log marginal likelihood of M residual sequences under the MP-GPR prior plus white noise, O(N).

    The gradient is the filter's reverse-mode derivative: one backward sweep over the stored filter states
    carries the adjoints of the predicted means and covariances (S x M and S x S, whatever the number of
    hyperparameters), and the transition, its noise and the observation noise collect their adjoints on the
    way. It needs no inverse of the transition noise (hopeless for lengthscales much longer than the step).

    Parameters
    ----------
    kernels : K names of STATE_ORDER (one state order).
    lengthscales : (K,) s. noise : (D,) m^2. conditional : (K, D, D) m^2, the C_k.
    responsibilities : (N, K), h_k(t_i). times : (N,) s, strictly increasing.
    residuals : (M, N, D) m, demos minus the prior mean.
    with_gradient : also return the gradient in (log l_1..log l_K, log noise_1..log noise_D).
    workspace : a dict the caller keeps across calls of one size (the evaluations of one search), in which the
        filter's buffers are kept: the stored states (about 70 MB at N = 1000, M = 50, D = 6, K = 4) are
        then allocated and first touched once.

    Returns
    -------
    value (nats), and gradient (K + D,) if asked.
    """
    p = STATE_ORDER[kernels[0]]
    k_count, d = conditional.shape[:2]
    m, n, _ = residuals.shape
    blocks, size = k_count * d, k_count * d * p
    try:
        roots = np.linalg.cholesky(conditional)  # (K, D, D)
    except np.linalg.LinAlgError:
        raise ModelError("a component's conditional covariance is singular", field="gmm", value=None) from None
    # H_i = [h_k(t_i) L_k on the value coordinates]: (D, S).
    obs_base = np.zeros((d, k_count, d, p))
    obs_base[:, :, :, 0] = roots.transpose(1, 0, 2)  # [a, k, c] = L_k[a, c]
    observations = (obs_base[None] * responsibilities[:, None, :, None, None]).reshape(n, d, size)
    steps = np.diff(times)
    uniform = steps.size == 0 or np.ptp(steps) <= 1e-9 * steps.mean()
    step_of = np.zeros(max(n - 1, 0), dtype=int) if uniform else np.arange(n - 1)
    own = np.arange(k_count).repeat(d)  # the component of each block
    transitions = []
    for step in steps[:1] if uniform else steps:
        parts = [discrete_transition(p, ell, step) for ell in lengthscales]
        a, q, da, dq = (np.array([part[i] for part in parts]) for i in range(4))  # (K, p, p) each
        transitions.append((a[own], q[own], da, dq))  # A and Q per block (B, p, p), derivatives per component
    stationary = np.array([matern_state_space(p, ell)[1] for ell in lengthscales])
    y = residuals.transpose(1, 2, 0)  # (N, D, M)
    identity = np.eye(d)

    q_index = _diagonal_blocks(blocks, p)  # Q is added there: one gather and scatter
    mean = np.zeros((size, m))
    cov = np.zeros((size, size))
    cov.reshape(-1)[q_index] = stationary[own].reshape(-1)
    # Right-hand sides of each step's solve: [H P^- | innovations | I], the identity written once.
    rhs = np.zeros((d, size + m + d))
    rhs[:, size + m :] = identity
    log_diagonals = np.empty((n, d))  # of each innovation covariance's factor
    quadratic = 0.0  # sum of the innovations' v^T S_y^-1 v
    if with_gradient:  # what the backward sweep reads: updated states, and per step [G | w | S_y^-1]
        kept_mean, kept_cov = _buffer(workspace, "mean", (n, size, m)), _buffer(workspace, "cov", (n, size, size))
        kept_solved = _buffer(workspace, "solved", (n, d, size + m + d))
    for i in range(n):
        if i:
            a, q = transitions[step_of[i - 1]][:2]
            mean = _apply_blocks(a, mean)
            cov = _sandwich(a, cov)
            cov.reshape(-1)[q_index] += q.reshape(-1)
        obs = observations[i]
        projected = np.matmul(obs, cov, out=rhs[:, :size])  # H P^-, (D, S)
        innovation_cov = projected @ obs.T
        innovation_cov.flat[:: d + 1] += noise
        factor, info = dpotrf(innovation_cov, lower=1, clean=1, overwrite_a=1)
        if info != 0:
            raise ModelError("innovation covariance is not positive definite", field="noise", value=None)
        innovation = np.subtract(y[i], obs @ mean, out=rhs[:, size : size + m])  # (D, M)
        solved, info = dpotrs(factor, rhs, lower=1)
        gain, weighted = solved[:, :size], solved[:, size : size + m]
        log_diagonals[i] = factor.flat[:: d + 1]
        quadratic += np.vdot(innovation, weighted)
        mean += gain.T @ innovation
        cov -= projected.T @ gain
        cov += cov.T
        cov *= 0.5
        if with_gradient:
            kept_mean[i], kept_cov[i], kept_solved[i] = mean, cov, solved
    value = -0.5 * m * n * d * LOG_2PI - m * np.sum(np.log(log_diagonals)) - 0.5 * quadratic
    if not with_gradient:
        return value
    kept = (
        kept_mean,
        kept_cov,
        kept_solved[:, :, :size],
        kept_solved[:, :, size : size + m],
        kept_solved[:, :, size + m :],
    )
    stationary_derivatives = np.array([matern_state_space(p, ell)[3] for ell in lengthscales])
    return value, _gradient(observations, transitions, step_of, stationary_derivatives, noise, kept)


def _gradient(observations, transitions, step_of, stationary_derivatives, noise, kept) -> np.ndarray:
    """The backward sweep of :func:`log_likelihood`: its gradient (K + D,) in (log l, log noise).

    With G = S_y^-1 H P^- and w = S_y^-1 v (v the innovations), the adjoints of one update are
    S_y: -M/2 S_y^-1 + w w^T / 2 - G m+ w^T + G P+ G^T (with m+, P+ the adjoints of the updated state),
    the predicted mean: m+ + H^T (w - G m+), the predicted covariance: P+ + H^T Z + Z^T H with
    Z = S_y H / 2 - G P+ + w m+^T / 2; a prediction x' = A x, P' = A P A^T + Q hands A^T m' and A^T P' A
    back and adds m' x^T + 2 P' A P to the adjoint of A and P' to that of Q (their diagonal blocks only)."""
    kept_mean, kept_cov, kept_gain, kept_weighted, kept_inverse = kept
    n, d, size = observations.shape
    m = kept_mean.shape[2]
    k_count, p = stationary_derivatives.shape[:2]
    blocks = k_count * d
    q_index = _diagonal_blocks(blocks, p)
    mean_bar, cov_bar = np.zeros((size, m)), np.zeros((size, size))  # adjoints of the next predicted state
    noise_bar = np.zeros((d, d))
    grad_ell = np.zeros(k_count)
    # Adjoints of A (from the covariance, then from the mean) and of Q per block, summed over the steps that
    # share one transition (all of them on a uniform grid) before they meet dA and dQ.
    a_bar_cov, a_bar_mean, q_bar = np.zeros((blocks, p, p)), np.zeros((blocks, p, p)), np.zeros(blocks * p * p)
    part_cov, part_mean = np.empty((blocks, p, p)), np.empty((blocks, p, p))
    uniform = len(transitions) == 1

    def collect(da, dq):
        a_bar = (2.0 * a_bar_cov + a_bar_mean).reshape(k_count, d, p, p).sum(axis=1)
        q_sum = q_bar.reshape(k_count, d, p, p).sum(axis=1)
        a_bar_cov[:], a_bar_mean[:], q_bar[:] = 0.0, 0.0, 0.0
        return np.einsum("kij,kij->k", a_bar, da) + np.einsum("kij,kij->k", q_sum, dq)

    for i in range(n - 1, -1, -1):
        if i < n - 1:
            a, _, da, dq = transitions[step_of[i]]
            a_cov = _apply_blocks(a, kept_cov[i])  # A P, (S, S)
            np.matmul(cov_bar.reshape(blocks, p, size), a_cov.reshape(size, blocks, p).transpose(1, 0, 2), out=part_cov)
            a_bar_cov += part_cov
            np.matmul(
                mean_bar.reshape(blocks, p, m), kept_mean[i].reshape(blocks, p, m).transpose(0, 2, 1), out=part_mean
            )
            a_bar_mean += part_mean
            q_bar += cov_bar.reshape(-1)[q_index]
            if not uniform:
                grad_ell += collect(da, dq)
            a_t = a.transpose(0, 2, 1)
            mean_plus, cov_plus = _apply_blocks(a_t, mean_bar), _sandwich(a_t, cov_bar)
        else:
            mean_plus, cov_plus = mean_bar, cov_bar  # the zeros of the last step, updated in place below
        obs, gain, weighted = observations[i], kept_gain[i], kept_weighted[i]
        gain_mean = gain @ mean_plus  # (D, M)
        gain_cov = gain @ cov_plus  # (D, S)
        s_bar = 0.5 * weighted @ weighted.T - 0.5 * m * kept_inverse[i] - gain_mean @ weighted.T + gain_cov @ gain.T
        s_bar = 0.5 * (s_bar + s_bar.T)
        noise_bar += s_bar
        z = 0.5 * s_bar @ obs - gain_cov + 0.5 * weighted @ mean_plus.T
        mean_plus += obs.T @ (weighted - gain_mean)
        mean_bar = mean_plus
        spread = obs.T @ z
        cov_plus += spread
        cov_plus += spread.T
        cov_bar = cov_plus
    if uniform and n > 1:
        _, _, da, dq = transitions[0]
        grad_ell += collect(da, dq)
    p0_bar = cov_bar.reshape(-1)[q_index].reshape(k_count, d, p, p).sum(axis=1)
    grad_ell += np.einsum("kij,kij->k", p0_bar, stationary_derivatives)
    return np.concatenate([grad_ell, np.diag(noise_bar) * noise])
