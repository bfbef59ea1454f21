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
from scipy.linalg import cho_factor, cho_solve, expm_frechet

from robocell.lfd.errors import ModelError

#: Kernel names with an exact state-space form, by state order p.
STATE_ORDER = {"matern12": 1, "matern32": 2, "matern52": 3}
LOG_2PI = np.log(2.0 * np.pi)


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
):
    """Log marginal likelihood of M residual sequences under the MP-GPR prior plus white noise, O(N).

    The gradient comes from the filter's own derivative (the sensitivities of its means and covariances,
    carried along with them), which needs no inverse of the transition noise: that inverse is hopeless for
    lengthscales much longer than the time step.

    Parameters
    ----------
    kernels : K names of STATE_ORDER (one state order).
    lengthscales : (K,) s. noise : (D,) m^2. conditional : (K, D, D) m^2, the C_k.
    responsibilities : (N, K), h_k(t_i). times : (N,) s, strictly increasing.
    residuals : (M, N, D) m, demos minus the prior mean.
    with_gradient : also return the gradient in (log l_1..log l_K, log noise_1..log noise_D).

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
    n_params = k_count + d if with_gradient else 0
    diagonal = np.arange(blocks)
    own = np.arange(k_count).repeat(d)  # the component of each block

    transitions = []
    for step in steps[:1] if uniform else steps:
        parts = [discrete_transition(p, ell, step) for ell in lengthscales]
        a, q = (np.array([part[i] for part in parts])[own] for i in (0, 1))
        da, dq = np.zeros((2, k_count, blocks, p, p))
        for k, part in enumerate(parts):
            da[k, own == k], dq[k, own == k] = part[2], part[3]
        transitions.append((a, q, da, dq))
    stationary = [matern_state_space(p, ell) for ell in lengthscales]
    y = residuals.transpose(1, 2, 0)  # (N, D, M)

    value = -0.5 * m * n * d * LOG_2PI
    grad = np.zeros(n_params)
    mean = np.zeros((size, m))
    cov = np.zeros((size, size))
    cov.reshape(blocks, p, blocks, p)[diagonal, :, diagonal, :] = np.array([s[1] for s in stationary])[own]
    dmean = np.zeros((n_params, size, m))
    dcov = np.zeros((n_params, size, size))
    noise_derivative = np.zeros((n_params, d, d))  # d R / d log noise_a = noise_a e_a e_a^T
    if n_params:
        for k in range(k_count):
            dcov[k].reshape(blocks, p, blocks, p)[diagonal, :, diagonal, :] = np.where(
                (own == k)[:, None, None], stationary[k][3], 0.0
            )
        noise_derivative[k_count + np.arange(d), np.arange(d), np.arange(d)] = noise
    for i in range(n):
        if i:
            a, q, da, dq = transitions[step_of[i - 1]]
            if n_params:
                a_cov = _apply_blocks(a, cov)
                dmean = _apply_blocks(a, dmean)
                dmean[:k_count] += np.matmul(da, mean.reshape(blocks, p, m)).reshape(k_count, size, m)
                dcov = _sandwich(a, dcov)
                cross = np.matmul(da, np.swapaxes(a_cov, 0, 1).reshape(blocks, p, size)).reshape(k_count, size, size)
                dcov[:k_count] += cross + np.swapaxes(cross, 1, 2)
                dcov[:k_count].reshape(k_count, blocks, p, blocks, p)[:, diagonal, :, diagonal, :] += np.moveaxis(
                    dq, 0, 1
                )
            mean = _apply_blocks(a, mean)
            cov = _sandwich(a, cov)
            cov.reshape(blocks, p, blocks, p)[diagonal, :, diagonal, :] += q
        obs = observations[i]
        gain_t = obs @ cov  # H P^-, (D, S)
        innovation_cov = gain_t @ obs.T
        innovation_cov.flat[:: d + 1] += noise
        try:
            factor = cho_factor(innovation_cov, lower=True)
        except np.linalg.LinAlgError:
            raise ModelError("innovation covariance is not positive definite", field="noise", value=None) from None
        innovation = y[i] - obs @ mean  # (D, M)
        weighted = cho_solve(factor, innovation)  # S_y^-1 v
        value -= m * np.sum(np.log(np.diag(factor[0]))) + 0.5 * np.sum(innovation * weighted)
        solved = cho_solve(factor, gain_t)  # S_y^-1 H P^-, (D, S)
        if n_params:
            dgain_t = np.matmul(obs, dcov)  # (J, D, S)
            dinnov_cov = np.matmul(dgain_t, obs.T) + noise_derivative
            dinnovation = -np.matmul(obs, dmean)  # (J, D, M)
            inverse = cho_solve(factor, np.eye(d))
            grad += (
                -0.5 * m * np.einsum("ab,jba->j", inverse, dinnov_cov)
                - np.einsum("jam,am->j", dinnovation, weighted)
                + 0.5 * np.einsum("jab,am,bm->j", dinnov_cov, weighted, weighted)
            )
            dsolved = np.matmul(inverse, dgain_t - np.matmul(dinnov_cov, solved))
            dmean = dmean + np.matmul(np.swapaxes(dsolved, 1, 2), innovation) + np.matmul(solved.T, dinnovation)
            correction = np.matmul(np.swapaxes(dgain_t, 1, 2), solved)
            dcov = dcov - correction - np.swapaxes(correction, 1, 2)
            dcov += np.matmul(solved.T, np.matmul(dinnov_cov, solved))
            dcov = 0.5 * (dcov + np.swapaxes(dcov, 1, 2))  # an antisymmetric rounding part would grow
        mean = mean + solved.T @ innovation
        cov = cov - gain_t.T @ solved
        cov = 0.5 * (cov + cov.T)
    return (value, grad) if with_gradient else value
