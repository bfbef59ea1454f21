"""MP-GPR: a Gaussian process whose prior mean is the GMR mean and whose kernel is built from the GMM.

Prior (docs/method.md, "MP-GPR"), for outputs y in R^D over time t:

    mu(t)     = sum_k h_k(t) m_k(t)                          (the GMR mean)
    k(t, t')  = sum_k h_k(t) h_k(t') C_k kappa_k(|t - t'|)    (a D x D block per pair of times)

with h_k the GMR responsibilities, C_k the conditional covariances and kappa_k unit-variance stationary
kernels (lfd.kernels) of lengthscale l_k. Block matrices are ordered time-major: row ``i * D + d`` is output d
at time i.

Via-points (t_j, v_j, S_j) condition this prior alone (the demos are already in mean and kernel). Returned
posterior covariances are those of the latent trajectory: they exclude the via-points' observation noise.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from scipy.linalg import cho_solve, solve_triangular
from scipy.linalg.lapack import dpotrf, dpotri, dtrtri, dtrtrs
from scipy.optimize import minimize

from robocell.lfd import statespace
from robocell.lfd.checks import checked_query_times
from robocell.lfd.errors import InputError, ModelError, RobocellError, ViaPointError, describe
from robocell.lfd.gmm import GMM, LOG_2PI, conditional_covariances, gmr_mean, gmr_responsibilities
from robocell.lfd.kernels import KERNEL_NAMES, closed_form, kernel, kernel_and_derivative, parse_kernel
from robocell.lfd.viapoints import DEFAULT_VIA_VARIANCE, TIME_RANGE_TOLERANCE, checked_via_points

#: Kernels whose closed form broadcasts over an array of lengthscales.
CLOSED_FORMS = frozenset(KERNEL_NAMES)


@dataclass(frozen=True)
class MPGPRPrior:
    """The MP-GPR prior.

    Attributes
    ----------
    gmm : the GMM over joint (t, y) whose GMR gives the mean and whose components give the kernel.
    kernels : K kernel names, one per component (lfd.kernels).
    lengthscales : ndarray, shape (K,), seconds.
    noise : ndarray, shape (D,), m^2: per-output noise of the demonstrations (used by the likelihood only).
    duration : float, seconds: the model's time range is [0, duration].
    """

    gmm: GMM
    kernels: tuple[str, ...]
    lengthscales: np.ndarray
    noise: np.ndarray
    duration: float
    conditional: np.ndarray = field(init=False, repr=False, compare=False)
    #: Prior terms at query grids already planned on (see query_terms); a new prior starts empty.
    _query_terms: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "conditional", conditional_covariances(self.gmm))

    @property
    def n_outputs(self) -> int:
        return self.gmm.n_outputs

    @cached_property
    def posterior_terms(self) -> PosteriorTerms:
        """What MPGPRPosterior's additions need of this prior alone, built on first use and kept."""
        return PosteriorTerms.of(self)

    @cached_property
    def plan_terms(self) -> PlanTerms:
        """What a one-shot plan (condition_checked) needs of this prior alone, built on first use and kept."""
        return PlanTerms.of(self)


@dataclass(frozen=True)
class PosteriorTerms:
    """The parts of a via-point addition (MPGPRPosterior) that depend on the prior alone: one time's
    responsibilities and GMR mean (gmr_responsibilities, component_means) without their array handling, and
    the kernel row's constants.

    Attributes
    ----------
    responsibility_terms : per component (log scale, -1 / (2 var_t), mean_t), Python floats: log h_k(t) up to
        the normalisation is log scale + (-1 / (2 var_t)) (t - mean_t)^2.
    mean_base, mean_gain : (K, D), m and m/s: m_k(t) = base + gain t.
    conditional_by_output : (D, K, D), m^2: C_k[a, b] at [a, k, b] (the kernel row in time-major order by one
        product).
    unit_kernel, lag_scales : when every component has the same closed form (kernels.closed_form), f and
        (K, 1) c / l_k in 1/s; else None (each kernel called on its own).
    """

    responsibility_terms: tuple[tuple[float, float, float], ...]
    mean_base: np.ndarray
    mean_gain: np.ndarray
    conditional_by_output: np.ndarray
    unit_kernel: Callable[[np.ndarray], np.ndarray] | None
    lag_scales: np.ndarray | None

    @classmethod
    def of(cls, prior: MPGPRPrior) -> PosteriorTerms:
        gmm = prior.gmm
        time_var, time_mean = gmm.covariances[:, 0, 0], gmm.means[:, 0]
        log_scale = np.log(gmm.weights) - 0.5 * (LOG_2PI + np.log(time_var))
        gain = gmm.covariances[:, 1:, 0] / time_var[:, None]
        forms = [closed_form(name) for name in prior.kernels]
        one_form = all(f is not None and f[1] is forms[0][1] for f in forms)
        return cls(
            tuple(zip(log_scale.tolist(), (-0.5 / time_var).tolist(), time_mean.tolist())),
            gmm.means[:, 1:] - gain * time_mean[:, None],
            gain,
            np.ascontiguousarray(prior.conditional.transpose(1, 0, 2)),
            forms[0][1] if one_form else None,
            np.array([f[0] for f in forms])[:, None] / prior.lengthscales[:, None] if one_form else None,
        )


@dataclass(frozen=True)
class PlanTerms:
    """What a one-shot plan (:func:`condition_checked`) needs of the prior alone beyond MPGPRPosterior's terms,
    as arrays.

    Attributes
    ----------
    shared : the prior's PosteriorTerms (mean_base, mean_gain, unit_kernel are read from there).
    log_scale, rate, time_mean : (K,) each: log h_k(t) up to the normalisation is log_scale + rate (t - time_mean)^2.
    conditional_flat : (K, D D), m^2: C_k row by row (the via-point block matrix by one product).
    conditional_by_output : (D, K D), m^2: C_k[a, b] at [a, k D + b] (the per-time rows by one product).
    lag_scales : (K,) c / l_k in 1/s when every component has the same closed form, else None.
    """

    shared: PosteriorTerms
    log_scale: np.ndarray
    rate: np.ndarray
    time_mean: np.ndarray
    conditional_flat: np.ndarray
    conditional_by_output: np.ndarray
    lag_scales: np.ndarray | None
    #: Per via-point count n: (arange(n), the lag scaling's block-diagonal factor or None); see :meth:`of_count`.
    _by_count: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def of(cls, prior: MPGPRPrior) -> PlanTerms:
        shared = prior.posterior_terms
        log_scale, rate, time_mean = np.array(shared.responsibility_terms).T.copy()
        k, d = prior.gmm.n_components, prior.n_outputs
        by_output = shared.conditional_by_output.reshape(d, k * d)
        lag_scales = None if shared.lag_scales is None else shared.lag_scales.reshape(-1).copy()
        return cls(
            shared, log_scale, rate, time_mean, prior.conditional.reshape(k, d * d).copy(), by_output, lag_scales
        )

    def responsibilities(self, times: np.ndarray) -> np.ndarray:
        """gmr_responsibilities at ``times`` (n,), shape (n, K), from the kept constants (in place in one
        temporary, the ufuncs' reductions called directly: the same operations as rate (t - mean)^2 + log_scale,
        max-shifted, exponentiated and normalised)."""
        p = times[:, None] - self.time_mean
        p *= p
        p *= self.rate
        p += self.log_scale
        p -= np.maximum.reduce(p, axis=1, keepdims=True)
        np.exp(p, out=p)
        p /= np.add.reduce(p, axis=1, keepdims=True)
        return p

    def of_count(self, n: int) -> tuple[np.ndarray, np.ndarray | None]:
        """For n via-points: arange(n) and, with lag_scales, the (n, K n) factor whose entry [j, (k, j)] is
        c / l_k (the lags times it scale each via-point's lags per component); built once per count and kept
        (read-only, at most VIA_COUNTS_KEPT counts)."""
        kept = self._by_count.get(n)  # single dict operations: safe from concurrent request threads
        if kept is None:
            index = np.arange(n)
            scale = None
            if self.lag_scales is not None:
                k = self.lag_scales.size
                scale = np.zeros((n, k, n))
                scale[index, :, index] = self.lag_scales
                scale = scale.reshape(n, k * n)
                scale.flags.writeable = False
            index.flags.writeable = False
            if len(self._by_count) >= VIA_COUNTS_KEPT:
                self._by_count.clear()
            kept = self._by_count[n] = (index, scale)
        return kept


#: Via-point counts whose constant factors one prior's PlanTerms keep (a client sends a few counts, over and over).
VIA_COUNTS_KEPT = 16


def make_prior(
    gmm: GMM, duration: float, kernels: str | list[str] | tuple[str, ...] = "matern52", lengthscales=None, noise=None
) -> MPGPRPrior:
    """Build an MP-GPR prior with checked kernel choices; default lengthscale duration / (2 K), noise 1e-6 m^2."""
    k = gmm.n_components
    kernels = (kernels,) * k if isinstance(kernels, str) else tuple(kernels)
    if len(kernels) != k:
        raise InputError(
            f"need one kernel per GMM component ({k}), got {len(kernels)}: {list(kernels)}",
            field="kernels",
            value=list(kernels),
        )
    for name in kernels:
        parse_kernel(name)
    lengthscales = np.full(k, duration / (2.0 * k)) if lengthscales is None else np.asarray(lengthscales, float)
    noise = np.full(gmm.n_outputs, 1e-6) if noise is None else np.asarray(noise, float)
    if lengthscales.shape != (k,) or np.any(~np.isfinite(lengthscales)) or np.any(lengthscales <= 0):
        raise InputError(
            f"lengthscales must be {k} positive numbers, got {describe(lengthscales.tolist())}",
            field="lengthscales",
            value=lengthscales.tolist(),
        )
    if noise.shape != (gmm.n_outputs,) or np.any(~np.isfinite(noise)) or np.any(noise <= 0):
        raise InputError(
            f"noise must be {gmm.n_outputs} positive variances, got {describe(noise.tolist())}",
            field="noise",
            value=noise.tolist(),
        )
    return MPGPRPrior(gmm, kernels, lengthscales, noise, float(duration))


def prior_mean(prior: MPGPRPrior, times: np.ndarray) -> np.ndarray:
    """GMR mean at ``times`` (N,), shape (N, D), metres."""
    return gmr_mean(prior.gmm, times)


def _component_scalars(prior: MPGPRPrior, h_a, t_a, h_b, t_b) -> np.ndarray:
    """S_k[i, j] = h_k(t_i) h_k(t_j) kappa_k(|t_i - t_j|), shape (K, Na, Nb)."""
    lag = np.abs(t_a[:, None] - t_b[None, :])
    outer = h_a.T[:, :, None] * h_b.T[:, None, :]  # (K, Na, Nb)
    if len(set(prior.kernels)) == 1 and prior.kernels[0] in CLOSED_FORMS:  # one call for all K lengthscales
        return outer * kernel(prior.kernels[0], lag[None], prior.lengthscales[:, None, None])
    return outer * np.array([kernel(name, lag, ell) for name, ell in zip(prior.kernels, prior.lengthscales)])


def _blocks(scalars: np.ndarray, conditional: np.ndarray) -> np.ndarray:
    """sum_k S_k (x) C_k as a (Na * D, Nb * D) matrix, time-major."""
    na, nb = scalars.shape[1:]
    d = conditional.shape[1]
    # One GEMM (Na Nb x K) @ (K x D^2), then the time-major interleave: much faster than a 4-index einsum.
    blocks = np.tensordot(scalars, conditional, axes=([0], [0]))  # (Na, Nb, D, D)
    return blocks.transpose(0, 2, 1, 3).reshape(na * d, nb * d)


def prior_kernel(prior: MPGPRPrior, times_a: np.ndarray, times_b: np.ndarray | None = None) -> np.ndarray:
    """Prior covariance between ``times_a`` (Na,) and ``times_b`` (Nb,), shape (Na * D, Nb * D), m^2."""
    t_a = np.asarray(times_a, float).reshape(-1)
    t_b = t_a if times_b is None else np.asarray(times_b, float).reshape(-1)
    h_a = gmr_responsibilities(prior.gmm, t_a)
    h_b = h_a if times_b is None else gmr_responsibilities(prior.gmm, t_b)
    return kernel_between(prior, h_a, t_a, h_b, t_b)


def kernel_between(prior: MPGPRPrior, h_a: np.ndarray, t_a: np.ndarray, h_b: np.ndarray, t_b: np.ndarray) -> np.ndarray:
    """:func:`prior_kernel` between t_a (Na,) and t_b (Nb,) from their responsibilities h_a (Na, K) and h_b
    (Nb, K), for callers that have them: (Na * D, Nb * D), m^2."""
    return _blocks(_component_scalars(prior, h_a, t_a, h_b, t_b), prior.conditional)


def prior_marginal_covariances(prior: MPGPRPrior, times: np.ndarray) -> np.ndarray:
    """k(t, t) = sum_k h_k(t)^2 C_k, shape (N, D, D), m^2 (kappa_k(0) = 1)."""
    return _marginal_blocks(prior, gmr_responsibilities(prior.gmm, np.asarray(times, float).reshape(-1)))


def _marginal_blocks(prior: MPGPRPrior, responsibilities: np.ndarray) -> np.ndarray:
    """:func:`prior_marginal_covariances` from the responsibilities (N, K) at the times, shape (N, D, D)."""
    return np.einsum("nk,kab->nab", responsibilities**2, prior.conditional)


def _checked_training(times, positions, n_outputs: int) -> tuple[np.ndarray, np.ndarray]:
    times = np.asarray(times, float).reshape(-1)
    positions = np.asarray(positions, float)
    if positions.ndim != 3 or positions.shape[1:] != (times.size, n_outputs):
        raise InputError(
            f"training positions must have shape (M, {times.size}, {n_outputs}), got {positions.shape}",
            field="positions",
            value=positions.shape,
        )
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(positions))):
        raise InputError("training data contain non-finite values", field="positions", value="nan/inf")
    return times, positions


#: Above this N D the training likelihood of state-space kernels (lfd.statespace) runs as a Kalman filter,
#: O(N), instead of one dense factor, O((N D)^3); below it the dense factor is faster.
STATE_SPACE_SIZE = 700


@dataclass(frozen=True)
class _Training:
    """What the likelihood needs of aligned demos that does not change while the hyperparameters do: the
    responsibilities h (N, K), the residuals about the GMR mean (M, N, D) and, for the dense path, the lags
    and the products h_k(t_i) h_k(t_j) (K, N, N)."""

    times: np.ndarray
    responsibilities: np.ndarray
    residuals: np.ndarray

    @classmethod
    def of(cls, prior: MPGPRPrior, times: np.ndarray, positions: np.ndarray) -> _Training:
        return cls(times, gmr_responsibilities(prior.gmm, times), positions - prior_mean(prior, times)[None])

    @property
    def n_demos(self) -> int:
        return self.residuals.shape[0]

    @cached_property
    def lag(self) -> np.ndarray:
        return np.abs(self.times[:, None] - self.times[None, :])

    @cached_property
    def outer(self) -> np.ndarray:
        h = self.responsibilities.T
        return h[:, :, None] * h[:, None, :]

    @cached_property
    def stacked_residuals(self) -> np.ndarray:
        """(N D, M), time-major rows."""
        m, n, d = self.residuals.shape
        return np.ascontiguousarray(self.residuals.reshape(m, n * d).T)


def _training_covariance(prior: MPGPRPrior, data: _Training, scalars: np.ndarray) -> np.ndarray:
    """sum_k S_k (x) C_k + I (x) diag(noise), (N D, N D), written output pair by output pair into one buffer
    (no (N, N, D, D) intermediate: at N D = 6000 each such array is 288 MB)."""
    n, d = data.times.size, prior.n_outputs
    cov = np.empty((n, d, n, d))
    flat_scalars = scalars.reshape(scalars.shape[0], -1)
    for a in range(d):
        for b in range(a, d):
            block = (prior.conditional[:, a, b] @ flat_scalars).reshape(n, n)
            cov[:, a, :, b] = block
            if b != a:
                cov[:, b, :, a] = block.T
    cov = cov.reshape(n * d, n * d)
    cov.flat[:: n * d + 1] += np.tile(prior.noise, n)
    return cov


def likelihood_method(prior: MPGPRPrior, n_times: int, method: str = "auto") -> str:
    """ "filter" or "dense": how the training likelihood is computed. "auto" takes the Kalman filter for
    state-space kernels when N D exceeds STATE_SPACE_SIZE; "filter" requires such kernels."""
    if method not in ("auto", "dense", "filter"):
        raise InputError(f"method must be auto, dense or filter, got {method!r}", field="method", value=method)
    if method == "filter" and not statespace.supports(prior.kernels):
        raise InputError(
            f"kernels {list(prior.kernels)} have no state-space form; use one of {sorted(statespace.STATE_ORDER)}",
            field="kernels",
            value=list(prior.kernels),
        )
    if method == "auto":
        large = n_times * prior.n_outputs > STATE_SPACE_SIZE
        return "filter" if large and statespace.supports(prior.kernels) else "dense"
    return method


def _likelihood(
    prior: MPGPRPrior, data: _Training, with_gradient: bool, method: str = "dense", workspace: dict | None = None
):
    """:func:`log_marginal_likelihood` on precomputed training data: the Kalman filter of lfd.statespace
    (``method`` "filter", its buffers kept in ``workspace`` between calls) or one dense factor."""
    n, d, m = data.times.size, prior.n_outputs, data.n_demos
    if method == "filter":
        return statespace.log_likelihood(
            prior.kernels,
            prior.lengthscales,
            prior.noise,
            prior.conditional,
            data.responsibilities,
            data.times,
            data.residuals,
            with_gradient,
            workspace,
        )
    kernels = [kernel_and_derivative(name, data.lag, ell) for name, ell in zip(prior.kernels, prior.lengthscales)]
    scalars = data.outer * np.array([value for value, _ in kernels])
    cov = _training_covariance(prior, data, scalars)
    del scalars
    # One factor serves all M demos: they are independent draws of the same covariance.
    chol, info = dpotrf(cov, lower=1, overwrite_a=1, clean=1)
    if info != 0:
        raise ModelError(
            "MP-GPR training covariance is not positive definite",
            field="lengthscales",
            value=prior.lengthscales.tolist(),
        )
    alpha = cho_solve((chol, True), data.stacked_residuals)
    value = (
        -0.5 * np.sum(data.stacked_residuals * alpha) - m * np.sum(np.log(np.diag(chol))) - 0.5 * m * n * d * LOG_2PI
    )
    if not with_gradient:
        return value
    # dL/dtheta = 1/2 tr(W dA/dtheta), W = alpha alpha^T - M A^-1, with dA/dl_k = dS_k (x) C_k:
    # tr(W (dS_k (x) C_k)) = sum_ab C_k[a, b] <dS_k, W[:, a, :, b]>.
    inverse, info = dpotri(chol, lower=1, overwrite_c=1)
    del chol
    if info != 0:
        raise ModelError(
            "MP-GPR training covariance is singular", field="lengthscales", value=prior.lengthscales.tolist()
        )
    weights = np.tril(inverse)
    weights += np.tril(inverse, -1).T
    del inverse
    weights *= -m
    weights += alpha @ alpha.T
    w4 = weights.reshape(n, d, n, d)
    dscalars = (data.outer * np.array([dv for _, dv in kernels])).reshape(len(kernels), -1)
    grad_ell = np.zeros(len(kernels))
    for a in range(d):
        for b in range(d):
            grad_ell += prior.conditional[:, a, b] * (dscalars @ w4[:, a, :, b].reshape(-1))
    grad_ell *= 0.5 * prior.lengthscales
    grad_noise = 0.5 * np.einsum("iaia->a", w4) * prior.noise
    return value, np.concatenate([grad_ell, grad_noise])


def log_marginal_likelihood(
    prior: MPGPRPrior, times: np.ndarray, positions: np.ndarray, with_gradient: bool = False, method: str = "auto"
):
    """Exact log marginal likelihood of M aligned demos as independent draws of the prior plus noise.

    Parameters
    ----------
    times : ndarray, shape (N,), seconds.
    positions : ndarray, shape (M, N, D), metres.
    with_gradient : also return the gradient in (log l_1..log l_K, log noise_1..log noise_D).
    method : "auto", "dense" or "filter" (:func:`likelihood_method`); the same value either way.

    Returns
    -------
    value : float (nats), and gradient : ndarray, shape (K + D,) if asked.
    """
    times, positions = _checked_training(times, positions, prior.n_outputs)
    how = likelihood_method(prior, times.size, method)
    return _likelihood(prior, _Training.of(prior, times, positions), with_gradient, how)


@dataclass(frozen=True)
class FitResult:
    """Outcome of :func:`fit_hyperparameters`."""

    prior: MPGPRPrior
    log_likelihood: float
    iterations: int
    seconds: float
    converged: bool
    message: str


def hyperparameter_bounds(prior: MPGPRPrior, times: np.ndarray, positions: np.ndarray):
    """Bounds relative to the data: lengthscale in [grid step / 2, 2 duration] seconds, noise per output in
    [1e-6, 1] times that output's residual variance about the GMR mean (so units do not matter)."""
    distinct = np.unique(times)
    step = float(np.min(np.diff(distinct))) if distinct.size > 1 else prior.duration / 100
    scale = np.var(positions - prior_mean(prior, times)[None], axis=(0, 1)) + 1e-12
    ell_bounds = [(step / 2.0, 2.0 * prior.duration)] * prior.gmm.n_components
    noise_bounds = [(1e-6 * s, s) for s in scale]
    return ell_bounds, noise_bounds, scale


def fit_hyperparameters(
    prior: MPGPRPrior,
    times: np.ndarray,
    positions: np.ndarray,
    max_iter: int = 200,
    method: str = "auto",
    check: Callable[[], None] | None = None,
) -> FitResult:
    """Maximise the log marginal likelihood over the K lengthscales and D noise variances (L-BFGS-B in log
    space, analytic gradient). The GMM stays fixed. Starts from l_k = duration / (2K), noise = 1e-2 x scale.
    ``method`` picks how each likelihood is computed (:func:`likelihood_method`): the optimum is the same.
    ``check`` runs before every likelihood evaluation; what it raises ends the search."""
    times, positions = _checked_training(times, positions, prior.n_outputs)
    ell_bounds, noise_bounds, scale = hyperparameter_bounds(prior, times, positions)
    k = prior.gmm.n_components
    start_ell = np.clip(np.full(k, prior.duration / (2.0 * k)), *ell_bounds[0])
    x0 = np.log(np.concatenate([start_ell, 1e-2 * scale]))
    log_bounds = [(np.log(lo), np.log(hi)) for lo, hi in (*ell_bounds, *noise_bounds)]
    n_values = positions.size
    data = _Training.of(prior, times, positions)  # what every evaluation shares
    how = likelihood_method(prior, times.size, method)
    workspace = {}  # the filter's buffers, allocated once for the whole search

    def objective(x):
        if check is not None:
            check()
        candidate = replace(prior, lengthscales=np.exp(x[:k]), noise=np.exp(x[k:]))
        try:
            value, grad = _likelihood(candidate, data, True, how, workspace)
        except ModelError:
            return 1e10, np.zeros_like(x)
        return -value / n_values, -grad / n_values  # per-value scaling keeps L-BFGS-B's tolerances meaningful

    started = time.perf_counter()
    result = minimize(objective, x0, jac=True, method="L-BFGS-B", bounds=log_bounds, options={"maxiter": max_iter})
    fitted = replace(prior, lengthscales=np.exp(result.x[:k]), noise=np.exp(result.x[k:]))
    return FitResult(
        fitted,
        float(-result.fun * n_values),
        int(result.nit),
        time.perf_counter() - started,
        bool(result.success),
        str(result.message),
    )


def checked_model_via_points(prior: MPGPRPrior, times, positions, covariances=None, require: bool = True):
    """Validate via-points against the model's dimension and time range (lfd.viapoints.checked_via_points)."""
    return checked_via_points(
        times, positions, covariances, n_dims=prior.n_outputs, time_range=(0.0, prior.duration), require=require
    )


def tracking_covariances(prior: MPGPRPrior, times: np.ndarray, precision: float) -> np.ndarray:
    """Via-point covariances derived from the prior: k(t_j, t_j) / precision, shape (n, D, D).

    A high ``precision`` asks the robot to track the via-point tightly; where the demonstrations vary a lot the
    required tracking precision is lowered accordingly (the paper's section 3.4)."""
    if not np.isfinite(precision) or precision <= 0:
        raise ViaPointError(
            f"tracking precision must be positive, got {precision!r}", field="precision", value=precision
        )
    cov = prior_marginal_covariances(prior, times) / precision
    return cov + 1e-12 * np.eye(prior.n_outputs)


class MPGPRPosterior:
    """MP-GPR conditioned on via-points, on a fixed query grid, with O(n^2) incremental additions.

    The factor L of A = K_vv + S_v (the prior covariance between the via-point times plus the via-points' own
    covariances) grows by one block row per via-point (block Cholesky), and so do W = L^-1 K_vq and
    alpha = L^-1 (v - mu_v) (kept as one more column of W); the query mean and the per-time covariance blocks
    are then updated by a rank-D correction, never recomputed. Everything that depends on the prior alone is
    computed once here, so that an addition costs the update itself.

    Parameters
    ----------
    prior : the MP-GPR prior.
    query_times : ndarray, shape (N,), seconds: where mean and covariance are kept up to date.
    """

    #: Whether the factor L is kept in its own buffer (a subclass that takes it from elsewhere says no).
    _keeps_factor = True

    def __init__(self, prior: MPGPRPrior, query_times: np.ndarray):
        self.prior = prior
        self.query_times = checked_query_times(query_times)
        d = prior.n_outputs
        self._d = d
        # The prior's terms at this grid are kept by the prior (query_terms): a posterior per request is cheap.
        self._h_q, mean, marginal = query_terms(prior, self.query_times)
        self._mean = mean.reshape(-1).copy()
        self._prior_cov = None  # the N D x N D prior covariance, formed only if the full posterior is asked for
        # The per-time covariance blocks output pair first, (D, D, N): the downdate then runs along N.
        self._blocks_t = marginal.transpose(1, 2, 0).copy()
        self._n_via = 0
        terms = prior.posterior_terms
        self._responsibility_terms, self._mean_base, self._mean_gain = (
            terms.responsibility_terms,
            terms.mean_base,
            terms.mean_gain,
        )
        self._conditional_by_output, self._unit_kernel, self._lag_scales = (
            terms.conditional_by_output,
            terms.unit_kernel,
            terms.lag_scales,
        )
        self._default_cov = DEFAULT_VIA_VARIANCE * np.eye(d)
        self._default_cov.flags.writeable = False
        self._accepted_cov = b""  # the bytes of the last covariance the quick check passed (often all are one)
        # Buffers that grow with the via-points (see _reserve): times and transposed responsibilities of the
        # query grid then of the via-points, the via-points themselves, the factor, and [W | alpha].
        n_q = self.query_times.size
        self._t_all = self.query_times.copy()
        self._h_all_t = self._h_q.T.copy()  # (K, N + capacity)
        self._via_y = np.empty((0, d))
        self._via_cov = np.empty((0, d, d))
        self._chol = np.empty((0, 0))
        self._w = np.empty((0, n_q * d + 1))

    @property
    def n_via(self) -> int:
        return self._n_via

    @property
    def via_times(self) -> np.ndarray:
        """Times of the via-points so far, shape (n,), seconds."""
        n_q = self.query_times.size
        return self._t_all[n_q : n_q + self._n_via].copy()

    @property
    def via_positions(self) -> np.ndarray:
        """Positions of the via-points so far, shape (n, D), metres."""
        return self._via_y[: self._n_via].copy()

    @property
    def via_covariances(self) -> np.ndarray:
        """Covariances of the via-points so far, shape (n, D, D), m^2."""
        return self._via_cov[: self._n_via].copy()

    @property
    def mean(self) -> np.ndarray:
        """Posterior mean at the query times, shape (N, D), metres (a copy, as every property here: a mean read
        before an addition stays as it was, and writing into it leaves the posterior alone)."""
        return self._mean.reshape(-1, self._d).copy()

    @property
    def full_covariance(self) -> np.ndarray:
        """Posterior covariance of the whole query trajectory, shape (N * D, N * D), m^2, time-major:
        K_qq - W^T W, formed on demand (only sampling needs it)."""
        if self._prior_cov is None:
            self._prior_cov = self._cross(self._h_q, self.query_times, self._h_q, self.query_times)
        w = self._w[: self.n_via * self._d, :-1]
        return self._prior_cov - w.T @ w

    @property
    def covariance(self) -> np.ndarray:
        """Per-time posterior covariance blocks, shape (N, D, D), m^2 (latent, without observation noise)."""
        return self._blocks_t.transpose(2, 0, 1).copy()

    def _cross(self, h_new, t_new, h_other, t_other) -> np.ndarray:
        return _blocks(_component_scalars(self.prior, h_new, t_new, h_other, t_other), self.prior.conditional)

    def add_via_point(self, t: float, position, covariance=None) -> MPGPRPosterior:
        """Condition on one more via-point at time ``t`` (s) with ``position`` (D,) m and ``covariance``
        (D, D) m^2 (None: DEFAULT_VIA_VARIANCE). Costs O(n^2 D^2 + N n D^2). Returns self."""
        checked = self._plainly_valid(t, position, covariance)
        if checked is None:  # anything unusual goes through the one validation, which names the problem
            checked = checked_model_via_points(
                self.prior,
                [t],
                np.reshape(position, (1, -1)),
                None
                if covariance is None
                else np.reshape(covariance, (1, self._d, self._d))
                if np.ndim(covariance) >= 2 and np.size(covariance) == self._d**2
                else covariance,
            )
            return self._add_checked(float(checked[0][0]), checked[1][0], checked[2][0])
        return self._add_checked(*checked)

    def _plainly_valid(self, t, position, covariance):
        """The common via-point as checked_model_via_points would pass it, without its general machinery: a
        number t inside the time range (with its tolerance), D finite coordinates and no covariance or a
        finite, symmetric (D, D) one that is positive semi-definite by the same tolerance (here: a Cholesky
        factor of it plus that tolerance exists). Returns (t, position (D,), covariance (D, D)), or None for
        anything else, which the general check then judges. (It costs more than the rank-D update it guards.)"""
        if not isinstance(t, (int, float, np.integer, np.floating)):
            return None
        t, d, duration = float(t), self._d, self.prior.duration
        margin = TIME_RANGE_TOLERANCE * duration
        if not -margin <= t <= duration + margin:  # also refuses NaN
            return None
        try:
            y = np.asarray(position, dtype=float)  # only read: the buffers and the residual get copies
            cov = self._default_cov if covariance is None else np.asarray(covariance, dtype=float)
        except (TypeError, ValueError):
            return None
        # A sum is finite only if every term is (an overflowing sum of finite values goes to the general check).
        if y.shape != (d,) or cov.shape != (d, d) or not math.isfinite(y.sum()):
            return None
        if covariance is None:
            return t, y, cov
        # Stricter than the general check (exact symmetry, a Cholesky factor without the tolerance's shift): what
        # passes here passes there, and a matrix failing only here is judged there. The same bytes, the same verdict.
        key = cov.tobytes()
        if key != self._accepted_cov:
            if not (math.isfinite(cov.sum()) and (cov == cov.T).all() and dpotrf(cov, lower=1)[1] == 0):
                return None
            self._accepted_cov = key
        return t, y, cov

    def _responsibilities_at(self, t: float) -> np.ndarray:
        """gmr_responsibilities at one time, shape (K,): K Python floats cost less than numpy's calls on them."""
        log_p = [log_scale + rate * (t - mean) ** 2 for log_scale, rate, mean in self._responsibility_terms]
        top = max(log_p)
        p = np.array([math.exp(value - top) for value in log_p])
        p /= p.sum()
        return p

    def _new_row(self, t: float, h_new: np.ndarray, lag: np.ndarray, y: np.ndarray):
        """What a new via-point (t s, responsibilities h_new (K,), y (D,) m) adds: its prior covariance with the
        query grid, the earlier via-points and itself, (D, (N + n + 1) D) (a new array), and its residual
        y - mu(t) (D,). ``lag`` (N + n + 1,) s is |t - t'| to those times, whose responsibilities the buffers
        already hold: one evaluation gives all the blocks. (lfd.mpgpr_pc adds its component term here.)"""
        d, seen = self._d, self.query_times.size + self._n_via
        if self._unit_kernel is not None:
            scalars = self._unit_kernel(lag * self._lag_scales)
        else:
            scalars = np.array(
                [kernel(name, lag, ell) for name, ell in zip(self.prior.kernels, self.prior.lengthscales)]
            )
        scalars *= self._h_all_t[:, : seen + 1]
        scalars *= h_new[:, None]  # (K, N + n + 1)
        # sum_k scalars[k, s] C_k[a, b] at [a, s, b]: the row already time-major, (D, N + n + 1, D).
        row = np.matmul(scalars.T, self._conditional_by_output).reshape(d, -1)
        return row, y - h_new @ (self._mean_base + t * self._mean_gain)

    def _add_checked(self, t: float, y: np.ndarray, cov: np.ndarray) -> MPGPRPosterior:
        """:meth:`add_via_point` on one via-point checked by checked_model_via_points: t (s), y (D,),
        cov (D, D). Only its time against the earlier via-points is checked here. The phases, each a method
        (``robocell bench viapoints`` times them): the kernel row, the factor's new block row, the downdate."""
        n_q, n_via = self.query_times.size, self._n_via
        seen = n_q + n_via
        # The new time and responsibilities go into the buffers first (past n_via they are never read, so a
        # refused via-point leaves nothing behind); the lags to them serve the time check and the kernel row.
        if n_via == self._via_y.shape[0]:
            self._reserve(n_via + 1)
        self._t_all[seen] = t
        lag = np.abs(self._t_all[: seen + 1] - t)
        if n_via and lag[n_q:seen].min() <= 1e-9 * max(1.0, self.prior.duration):
            j = int(np.argmin(lag[n_q:seen]))
            raise ViaPointError(
                f"via-points {j} and {n_via} are at the same time t = {t!r} s",
                field=f"via_points[{n_via}].t",
                value=t,
            )
        h_new = self._responsibilities_at(t)
        self._h_all_t[:, seen] = h_new
        row, residual = self._new_row(t, h_new, lag, y)
        w_new = self._extend_factor(t, row, residual, cov)
        self._via_y[n_via], self._via_cov[n_via] = y, cov
        self._n_via = n_via + 1
        self._downdate(w_new)
        return self

    def _extend_factor(self, t: float, row: np.ndarray, residual: np.ndarray, cov: np.ndarray) -> np.ndarray:
        """The block Cholesky step for a via-point at t (s) whose prior row (D, (N + n + 1) D) and residual (D,)
        :meth:`_new_row` gave, with covariance cov (D, D): the factor's new block row [l21 l22] and the new rows
        [W_new | alpha_new] = l22^-1 ([k_new_q | residual] - l21 [W | alpha]), (D, N D + 1), written into the
        buffers and returned (a view). Raises ModelError, changing nothing read, when the Schur complement is
        not positive definite."""
        d, n, size = self._d, self._n_via * self._d, self._mean.size
        k_new_all, k_new_new = row[:, : size + n], row[:, size + n :] + cov
        if n:
            l21 = _corner_lower_solve(self._chol, n, k_new_all[:, size:].T).T
            schur = k_new_new - l21 @ l21.T
            rhs = l21 @ self._w[:n]  # what the earlier via-points already explain
            np.subtract(k_new_all[:, :size], rhs[:, :size], out=rhs[:, :size])
            np.subtract(residual, rhs[:, size], out=rhs[:, size])
        else:
            l21, schur = None, k_new_new
            rhs = np.empty((d, size + 1))
            rhs[:, :size] = k_new_all
            rhs[:, size] = residual
        l22, info = dpotrf(schur, lower=1, clean=1)  # reads the lower triangle only
        if info != 0:
            raise ModelError(
                f"via-point at t = {t!r} s makes the via-point covariance singular; give it a larger covariance",
                field="via_points.covariance",
                value=cov.tolist(),
            )
        w_new = self._w[n : n + d]
        np.matmul(dtrtri(l22, lower=1)[0], rhs, out=w_new)
        if n:
            self._chol[n : n + d, :n] = l21
        self._chol[n : n + d, n : n + d] = l22
        return w_new

    def _downdate(self, w_new: np.ndarray) -> None:
        """The rank-D correction of the kept mean and per-time covariance blocks by the new rows of [W | alpha]
        (D, N D + 1): mean += W_new^T alpha_new, block_i -= W_new[:, i]^T W_new[:, i]."""
        d, size = self._d, self._mean.size
        self._mean += w_new[:, :size].T @ w_new[:, size]
        # sum_c w[c, i, a] w[c, i, b] with the time i innermost (long loops, no 3 x 3 products).
        w_t = np.ascontiguousarray(w_new[:, :size].reshape(d, -1, d).transpose(0, 2, 1))  # (D, D, N)
        self._blocks_t -= (w_t[:, :, None, :] * w_t[:, None, :, :]).sum(axis=0)

    def _reserve(self, n_via: int) -> None:
        """Room for ``n_via`` via-points in the buffers, grown geometrically so that additions cost amortised
        O(n^2), not a copy each."""
        capacity = self._via_y.shape[0]
        if n_via <= capacity:
            return
        d, n_q = self._d, self.query_times.size
        new = max(n_via, 2 * capacity, 8)
        rows, old_rows = new * d, capacity * d
        if self._keeps_factor:
            chol = np.zeros((rows, rows))
            chol[:old_rows, :old_rows] = self._chol
        else:
            chol = self._chol
        w = np.zeros((rows, self._w.shape[1]))
        w[:old_rows] = self._w
        t_all = np.zeros(n_q + new)
        t_all[: self._t_all.size] = self._t_all
        h_all_t = np.zeros((self._h_all_t.shape[0], n_q + new))
        h_all_t[:, : self._h_all_t.shape[1]] = self._h_all_t
        via_y, via_cov = np.zeros((new, d)), np.zeros((new, d, d))
        via_y[:capacity], via_cov[:capacity] = self._via_y, self._via_cov
        self._chol, self._w, self._t_all, self._h_all_t = chol, w, t_all, h_all_t
        self._via_y, self._via_cov = via_y, via_cov

    def add_via_points(self, times, positions, covariances=None) -> MPGPRPosterior:
        """Add several via-points one after the other (validated together, once). Returns self.

        All or nothing: when one of them is refused (a time already taken, a singular covariance) the
        posterior is left as it was before the call."""
        times, positions, covs = checked_model_via_points(self.prior, times, positions, covariances, require=False)
        # The buffers past n_via are never read, so restoring these undoes the additions.
        before = (self._mean.copy(), self._blocks_t.copy(), self._n_via)
        try:
            for j in range(times.size):
                self._add_checked(float(times[j]), positions[j], covs[j])
        except RobocellError:
            self._mean, self._blocks_t, self._n_via = before
            raise
        return self

    def predict(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean (N, D) and per-time covariance (N, D, D) at any ``times`` (N,), from the current factor."""
        t = np.asarray(times, float).reshape(-1)
        h = gmr_responsibilities(self.prior.gmm, t)
        mean = prior_mean(self.prior, t)
        cov = _marginal_blocks(self.prior, h)
        if self.n_via:
            n, n_q = self.n_via * self._d, self.query_times.size
            h_v = self._h_all_t[:, n_q : n_q + self.n_via].T
            k_vt = self._cross(h_v, self.via_times, h, t)  # (n D, N D)
            v = solve_triangular(self._chol[:n, :n], k_vt, lower=True)
            mean = mean + (v.T @ self._w[:n, -1]).reshape(-1, self._d)
            vv = v.reshape(v.shape[0], t.size, self._d)
            cov = cov - np.einsum("sna,snb->nab", vv, vv)
        return mean, cov

    def sample(self, n_samples: int, rng: np.random.Generator) -> np.ndarray:
        """Draw trajectories from the posterior at the query times, shape (n_samples, N, D)."""
        return sample_gaussian(self._mean, self.full_covariance, n_samples, rng).reshape(n_samples, -1, self._d)


def _corner_lower_solve(buffer: np.ndarray, n: int, rhs: np.ndarray) -> np.ndarray:
    """L^-1 rhs for the lower-triangular corner L = buffer[:n, :n] of a C-ordered buffer. L is handed to LAPACK
    as its transpose (upper triangular, solved transposed): the wrapper then copies it column by column in
    contiguous runs instead of element by element."""
    x, info = dtrtrs(buffer[:n, :n].T, rhs, lower=0, trans=1)
    if info != 0:
        raise ModelError("singular triangular factor in the via-point update", field="via_points", value=int(info))
    return x


def _lower_inverse(lower: np.ndarray) -> np.ndarray:
    """L^-1 of a small lower-triangular L (n D x n D), straight through LAPACK. A one-shot plan multiplies it
    into the (n D, N D) cross-covariance as one GEMM on C-ordered arrays: a quarter of the time of a
    triangular solve, which copies its right-hand side into Fortran order first."""
    inverse, info = dtrtri(lower, lower=1)
    if info != 0:
        raise ModelError("singular triangular factor in the via-point update", field="via_points", value=int(info))
    return inverse


def sample_gaussian(mean: np.ndarray, cov: np.ndarray, n_samples: int, rng: np.random.Generator) -> np.ndarray:
    """Samples of N(mean, cov), shape (n_samples, len(mean)); cov may be only positive semi-definite."""
    values, vectors = np.linalg.eigh(0.5 * (cov + cov.T))
    root = vectors * np.sqrt(np.clip(values, 0.0, None))
    return mean[None] + rng.standard_normal((n_samples, mean.size)) @ root.T


def sample_prior(prior: MPGPRPrior, times: np.ndarray, n_samples: int, rng: np.random.Generator) -> np.ndarray:
    """Draw trajectories from the prior at ``times`` (N,), shape (n_samples, N, D)."""
    mean = prior_mean(prior, times).reshape(-1)
    return sample_gaussian(mean, prior_kernel(prior, times), n_samples, rng).reshape(n_samples, -1, prior.n_outputs)


def condition_batch(prior: MPGPRPrior, query_times, via_times, via_positions, via_covariances=None):
    """Posterior mean (N, D) and per-time covariance (N, D, D) by one dense solve from scratch.

    Only the per-time blocks are formed (never the N D x N D covariance), so a one-shot request costs
    O(n^3 D^3 + N n^2 D^2). The reference against which the incremental update is tested and timed ("refit")."""
    t_v, y_v, s_v = checked_model_via_points(prior, via_times, via_positions, via_covariances)
    return condition_checked(prior, checked_query_times(query_times), t_v, y_v, s_v)


#: Query grids whose prior terms one prior keeps (a recovery service plans on a few grids, over and over).
QUERY_TERMS_KEPT = 8


def kept_per_grid(kept: dict, t_q: np.ndarray, compute) -> tuple[np.ndarray, ...]:
    """``compute()``'s arrays for the query grid t_q (N,), from ``kept`` (grid bytes -> arrays) when planned
    on before, else computed, made read-only and kept (at most QUERY_TERMS_KEPT grids)."""
    key = t_q.tobytes()
    terms = kept.get(key)  # single dict operations: safe from concurrent request threads
    if terms is None:
        terms = compute()
        for array in terms:
            array.flags.writeable = False
        if len(kept) >= QUERY_TERMS_KEPT:
            kept.clear()
        kept[key] = terms
    return terms


def query_terms(prior: MPGPRPrior, t_q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The prior at query times t_q (N,): responsibilities (N, K), GMR mean (N, D) and marginal covariances
    (N, D, D), kept per grid (read-only arrays: every request with the same grid reuses them)."""

    def compute():
        h_q = gmr_responsibilities(prior.gmm, t_q)
        return h_q, gmr_mean(prior.gmm, t_q, h_q), _marginal_blocks(prior, h_q)

    return kept_per_grid(prior._query_terms, t_q, compute)


def condition_checked(prior: MPGPRPrior, t_q: np.ndarray, t_v: np.ndarray, y_v: np.ndarray, s_v: np.ndarray):
    """:func:`condition_batch` on via-points already checked by :func:`checked_model_via_points` (t_v (n,),
    y_v (n, D), s_v (n, D, D)), for callers that validated them once already.

    Computed in the components' basis, never forming the (n D, N D) cross-covariance: with the scalars
    S_k[i, j] = h_k(t_i) h_k(t_j) kappa_k(|t_i - t_j|) of the via-point times and the query times t_i against
    the via-point times t_j, A = sum_k S_k,vv (x) C_k + S_v = L L^T, the rows (L^-1 K_vq)^T at query time i are
    sum_kj S_k[i, j] C_k L^-1[:, j D : (j + 1) D]^T: one GEMM of the query scalars (N, K n) with the factor's
    columns times the C_k (K n, D n D), while K n <= N; with more via-points than that, L^-1 K_vq from the
    cross-covariance (the smaller operand then). The prior at the query grid comes from query_terms (kept per
    grid)."""
    d, n, k = prior.n_outputs, t_v.size, prior.gmm.n_components
    terms = prior.plan_terms
    h_q, mean_q, marginal_q = query_terms(prior, t_q)
    h_v = terms.responsibilities(t_v)  # (n, K)
    scalars = _via_scalars(prior, terms, np.concatenate((t_v, t_q)), t_v, np.concatenate((h_v, h_q)), h_v)
    # A: sum_k S_k[i, j] C_k at [i, :, j, :], (n, D, n, D), then the via-points' own covariances on the diagonal.
    a = np.matmul(scalars[:n].transpose(0, 2, 1), terms.conditional_flat).reshape(n, n, d, d).transpose(0, 2, 1, 3)
    a = a.copy()
    index = terms.of_count(n)[0]
    a[index, :, index, :] += s_v
    chol, info = dpotrf(a.reshape(n * d, n * d), lower=1, clean=1)
    if info != 0:
        raise ModelError(
            "the via-point covariance is singular; give the via-points larger covariances",
            field="via_points.covariance",
            value=t_v.tolist(),
        )
    inverse = _lower_inverse(chol)  # L^-1, (n D, n D): row r, column (j, a)
    residual = (y_v - h_v @ terms.shared.mean_base - (h_v * t_v[:, None]) @ terms.shared.mean_gain).reshape(-1)
    weights = inverse @ residual  # L^-1 (v - mu_v), (n D,)
    query_scalars = scalars[n:]  # (N, K, n)
    if k * n <= t_q.size:
        # The factor's columns times the C_k, sum_a L^-1[r, (j, a)] C_k[a, b] at [(k, j), (b, r)], (K n, D n D),
        # then (L^-1 K_vi)^T for every query time i by one GEMM, (N, D, n D).
        factor = (inverse.reshape(n * d * n, d) @ terms.conditional_by_output).reshape(n * d, n, k, d)
        factor = factor.transpose(2, 1, 3, 0).reshape(k * n, d * n * d)
        per_time = (query_scalars.reshape(-1, k * n) @ factor).reshape(-1, d, n * d)
        correction = per_time.reshape(-1, n * d) @ weights
    else:
        # Many via-points on a short grid: the cross-covariance K_vq (n D, N D) is the smaller operand (the
        # factor above has K n / N times its size).
        cross = np.tensordot(query_scalars, prior.conditional, axes=([1], [0]))  # [i, j, a, b]
        v = inverse @ cross.transpose(1, 2, 0, 3).reshape(n * d, -1)  # L^-1 K_vq
        per_time = v.reshape(n * d, -1, d).transpose(1, 2, 0)
        correction = weights @ v
    mean = mean_q + correction.reshape(-1, d)
    cov = marginal_q - per_time @ per_time.transpose(0, 2, 1)  # batched GEMM: 3x a 3-index einsum
    return mean, cov


def _via_scalars(
    prior: MPGPRPrior, terms: PlanTerms, t_a: np.ndarray, t_v: np.ndarray, h_a: np.ndarray, h_v: np.ndarray
) -> np.ndarray:
    """S_k[i, j] = h_k(t_a_i) h_k(t_v_j) kappa_k(|t_a_i - t_v_j|) at [i, k, j], shape (Na, K, n), from the
    responsibilities h_a (Na, K) and h_v (n, K). Both the lag scaling and the responsibility products are one
    small GEMM each (a block-diagonal right factor): broadcasting over the short via-point axis costs more."""
    n, k = t_v.size, h_v.shape[1]
    lag = t_a[:, None] - t_v  # (Na, n)
    np.abs(lag, out=lag)
    components = np.arange(k)
    spread = np.zeros((k, k, n))  # [k, (k', j)] = h_k(t_j) if k = k'
    spread[components, components] = h_v.T
    weights = h_a @ spread.reshape(k, k * n)
    scale = terms.of_count(n)[1]  # [j, (k, j')] = c / l_k if j = j'
    if scale is not None:
        scalars = terms.shared.unit_kernel((lag @ scale).reshape(-1, k, n))
    else:
        scalars = np.stack([kernel(name, lag, ell) for name, ell in zip(prior.kernels, prior.lengthscales)], axis=1)
    scalars *= weights.reshape(-1, k, n)
    return scalars
