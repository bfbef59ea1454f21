"""MP-GPR-PC: MP-GPR plus the cross-time covariance the demonstrations show (their principal components).

MP-GPR's kernel correlates two times only within its lengthscales, around a fixed GMR mean, so a few
via-points move the path only near them; the demos, though, vary as whole motions (went left early, ends
left). This prior adds that variation as a low-rank term learned from the aligned demos:

    mu(t)     = m(t) + rbar(t)                                    (GMR mean + the demos' mean residual)
    k(t, t')  = a k_MP,c(t, t') + b rho(|t - t'|) F(t) F(t')^T o G   (a D x D block per pair of times)

- k_MP,c is the MP-GPR kernel sum_k h_k(t) h_k(t') C_k kappa_k (lfd.mpgpr.prior_kernel) with the MP-GPR
  lengthscales multiplied by c >= 1;
- rbar and F(t) (D, r) are the mean and the r <= M - 1 principal components of the demos' residuals
  r_m = y_m - m about the GMR mean, F scaled so that F F^T over the grid is their unbiased sample
  covariance: the cross-time and cross-output covariance the demos show. Between grid times both are
  interpolated linearly;
- G = lambda 1 1^T + (1 - lambda) I (``coupling`` lambda in [0, 1]) keeps that fraction of the
  covariance between output dimensions;
- rho is a squared-exponential taper of lengthscale ``reach`` (seconds; inf: rho = 1). It is the ONE
  trade-off parameter between global adaptation (inf: a via-point moves the whole motion along the demos'
  modes) and local shape preservation (small: the term only acts near the via-points). rho(0) = 1; the
  Schur products keep the kernel positive semi-definite;
- the shape (a / b, c, lambda) minimises an inner leave-one-out adaptation error over the training demos
  (via-points read off each demo, the components from the others: :func:`adaptation_errors`), and the
  amplitude (a and b scaled together) maximises the demo-level leave-one-out Student-t likelihood of the
  values one time and output at a time (:func:`student_amplitude`); see :func:`fit_pc_term`,
  which also keeps the earlier fit of a, b, c by the joint leave-one-out likelihood (:func:`scale_objective`).

A learned skill's local amplitude is a scale mixture, s a with s in ``local_mixture``: each request
conditions on the member its via-points make most probable (:func:`chosen_local_scale`), so via-points far
outside the demos (an obstacle's) are explained by the local term rather than by moving the whole motion.
Via-points condition this prior exactly like MP-GPR (lfd.mpgpr): posterior covariances exclude the
via-points' observation noise, and :class:`PCPosterior` is lfd.mpgpr.MPGPRPosterior on the local term with
the component term added to each new via-point's kernel row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from scipy.linalg import cho_solve, solve_triangular
from scipy.linalg.lapack import dpotrf, dtrtri
from scipy.optimize import minimize

from robocell.lfd.checks import checked_query_times
from robocell.lfd.errors import InputError, ModelError, RobocellError
from robocell.lfd.gmm import LOG_2PI, gmr_mean, gmr_responsibilities
from robocell.lfd.mpgpr import (
    MPGPRPosterior,
    MPGPRPrior,
    checked_model_via_points,
    kept_per_grid,
    kernel_between,
    prior_kernel,
    prior_marginal_covariances,
    prior_mean,
)
from robocell.lfd.viapoints import DEFAULT_VIA_VARIANCE, block_diagonal

#: ``reach`` (seconds) of the fit and of a PCTerm built without one: global (rho = 1).
DEFAULT_REACH = float("inf")
#: The reach learn_skill gives a skill, as a fraction of its duration (the weights are fitted at that reach).
#: Chosen with `robocell bench reach` knowing its figures: with the local scale mixture, the swept value at
#: which the leave-one-out targets are met; the cell's deviation there stays far below ProMP's but above
#: MP-GPR's (docs/method.md, docs/benchmarks.md).
DEFAULT_REACH_FRACTION = 0.3
# Components whose singular value is below this fraction of the largest one are dropped (rank deficiency).
RANK_TOLERANCE = 1e-8
SCALE_BOUNDS = (1e-3, 1e3)
# The local term is never rougher than MP-GPR's own likelihood fit (c >= 1).
LENGTHSCALE_FACTOR_BOUNDS = (1.0, 50.0)
#: Grid times the scale fit uses at most (see fit_pc_term).
FIT_POINTS = 50
#: Grid times over which the inner leave-one-out adaptation error is averaged at most (the quadrature of a
#: smooth error curve over the duration; a skill's default grid of 100 points is used whole).
ADAPTATION_POINTS = 200
#: The prior shapes the adaptation criterion of fit_pc_term chooses from: a / b, c and lambda.
SHAPE_RATIOS = tuple(float(v) for v in np.logspace(-3, 2, 16))
SHAPE_LENGTHSCALE_FACTORS = (1.0, 2.0, 4.0)
SHAPE_COUPLINGS = (0.0, 0.25, 0.5, 0.75, 1.0)
#: Via-point counts of the inner leave-one-out (evenly spaced fractions k / (n + 1) of the duration).
INNER_VIA_COUNTS = (1, 2, 3, 4, 5)
#: The local term's scale mixture of a learned skill: a request's via-points choose the multiplier s of the
#: local amplitude a by their evidence (:func:`chosen_local_scale`). Log-spaced from 1 (the fitted prior) to
#: 1000 (sd x 31.6) by factors of sqrt(10); set once, before any benchmark figure of it was seen.
LOCAL_SCALE_MIXTURE = tuple(float(v) for v in np.logspace(0.0, 3.0, 7))
#: A PCTerm without a mixture: the Gaussian prior with the fitted weights (s = 1 always).
NO_MIXTURE = (1.0,)
#: nu of the inverse-gamma(nu / 2, nu / 2) prior on the local scale s (the local term a Student-t with nu
#: degrees of freedom, discretised on the mixture's members): 1, Cauchy tails.
LOCAL_SCALE_DOF = 1.0
#: How fit_pc_term sets the prior on the members s (see there): "fixed", the inverse-gamma with nu =
#: LOCAL_SCALE_DOF; "dof", that family with nu by empirical Bayes on the inner leave-one-out via-points;
#: "weights", free categorical weights by EM on the same evidences.
SCALE_PRIORS = ("fixed", "dof", "weights")
DEFAULT_SCALE_PRIOR = "fixed"
#: The least prior probability a fitted prior gives each member: an obstacle's via-points (which gain 90-360
#: nats over s = 1 in the cell) must still be able to move s, whatever the demos' via-points showed.
SCALE_PRIOR_FLOOR = 1e-3
#: The range of nu the "dof" prior searches (log-spaced; nu -> 0 is the uniform prior, nu -> inf all on s = 1).
SCALE_PRIOR_DOF_BOUNDS = (1e-2, 1e3)


@dataclass(frozen=True, eq=False)
class PCTerm:
    """The demos' principal components and the weights of the two kernel terms.

    Attributes
    ----------
    grid : ndarray, shape (N,), seconds: where the components are tabulated (increasing).
    offset : ndarray, shape (N, D), metres: the demos' mean residual about the GMR mean (prior mean m + offset).
    factors : ndarray, shape (r, N, D), metres: F(t_i)[:, j] = factors[j, i].
    local_scale : a, the weight of the MP-GPR kernel (dimensionless).
    pc_scale : b, the weight of the component term (dimensionless).
    reach : seconds, the taper's lengthscale (inf: no taper).
    lengthscale_factor : c, multiplies the MP-GPR lengthscales in the local term.
    coupling : lambda in [0, 1], how much of the components' covariance BETWEEN output dimensions is kept
        (1: all of it; 0: none, each output varies on its own along the components).
    local_mixture : the multipliers s of the local amplitude a among which each request's via-points choose
        by their evidence (dimensionless, >= 1; NO_MIXTURE: always the fitted a).
    local_prior : the prior probabilities of the members (same order as ``local_mixture``, summing to 1), as
        fitted by :func:`fit_local_scale_prior`; None: the inverse-gamma prior with nu = LOCAL_SCALE_DOF
        (:func:`member_log_prior`).
    """

    grid: np.ndarray
    offset: np.ndarray
    factors: np.ndarray
    local_scale: float = 1.0
    pc_scale: float = 1.0
    reach: float = DEFAULT_REACH
    lengthscale_factor: float = 1.0
    coupling: float = 1.0
    local_mixture: tuple = NO_MIXTURE
    local_prior: tuple | None = None

    @property
    def rank(self) -> int:
        return self.factors.shape[0]

    def to_dict(self) -> dict:
        """Plain JSON types only (an infinite reach is written as None)."""
        return {
            "grid": self.grid.tolist(),
            "offset": self.offset.tolist(),
            "factors": self.factors.tolist(),
            "local_scale": float(self.local_scale),
            "pc_scale": float(self.pc_scale),
            "reach": None if not np.isfinite(self.reach) else float(self.reach),
            "lengthscale_factor": float(self.lengthscale_factor),
            "coupling": float(self.coupling),
            "local_mixture": [float(v) for v in self.local_mixture],
            "local_prior": None if self.local_prior is None else [float(v) for v in self.local_prior],
        }

    @classmethod
    def from_dict(cls, data: dict) -> PCTerm:
        fields = ("grid", "offset", "factors", "local_scale", "pc_scale", "reach", "lengthscale_factor")
        missing = [k for k in fields if k not in data]
        if missing:
            raise InputError(f"PC term record lacks field {missing[0]!r}", field=f"pc.{missing[0]}", value=None)
        reach = np.inf if data["reach"] is None else float(data["reach"])
        grid, offset, factors = (np.asarray(data[k], float) for k in ("grid", "offset", "factors"))
        if factors.size == 0 and offset.ndim == 2:  # rank 0 (demos that never differ) is written as []
            factors = factors.reshape(0, *offset.shape)
        return checked_pc_term(
            grid,
            offset,
            factors,
            float(data["local_scale"]),
            float(data["pc_scale"]),
            reach,
            float(data["lengthscale_factor"]),
            float(data.get("coupling", 1.0)),  # skills stored before the coupling existed: fully coupled
            tuple(data.get("local_mixture", NO_MIXTURE)),  # stored before the mixture existed: the Gaussian prior
            data.get("local_prior"),  # stored before the prior was fitted: the inverse-gamma with nu = 1
        )


def checked_pc_term(
    grid,
    offset,
    factors,
    local_scale: float,
    pc_scale: float,
    reach: float,
    lengthscale_factor: float = 1.0,
    coupling: float = 1.0,
    local_mixture=NO_MIXTURE,
    local_prior=None,
) -> PCTerm:
    """Validate the fields of a :class:`PCTerm` (shapes, finiteness, positive scales and reach, coupling in
    [0, 1], mixture multipliers finite and >= 1, the members' prior (None or one positive probability per
    member; normalised here) sorted with them)."""
    grid, offset, factors = np.asarray(grid, float), np.asarray(offset, float), np.asarray(factors, float)
    if grid.ndim != 1 or grid.size < 2 or np.any(np.diff(grid) <= 0) or not np.all(np.isfinite(grid)):
        raise InputError("pc.grid must be at least 2 increasing finite times", field="pc.grid", value=grid.shape)
    if factors.ndim != 3 or factors.shape[1] != grid.size or not np.all(np.isfinite(factors)):
        raise InputError(
            f"pc.factors must be finite with shape (r, {grid.size}, D), got {factors.shape}",
            field="pc.factors",
            value=factors.shape,
        )
    if offset.shape != (grid.size, factors.shape[2]) or not np.all(np.isfinite(offset)):
        raise InputError(
            f"pc.offset must be finite with shape ({grid.size}, {factors.shape[2]}), got {offset.shape}",
            field="pc.offset",
            value=offset.shape,
        )
    scales = (("local_scale", local_scale), ("pc_scale", pc_scale), ("lengthscale_factor", lengthscale_factor))
    for name, value in scales:
        if not np.isfinite(value) or value <= 0:
            raise InputError(f"pc.{name} must be a positive number, got {value!r}", field=f"pc.{name}", value=value)
    if np.isnan(reach) or reach <= 0:
        raise InputError(f"pc.reach must be positive seconds (or inf), got {reach!r}", field="pc.reach", value=reach)
    if not 0.0 <= coupling <= 1.0:
        raise InputError(f"pc.coupling must be in [0, 1], got {coupling!r}", field="pc.coupling", value=coupling)
    try:
        members = [float(v) for v in local_mixture]
    except (TypeError, ValueError):
        members = []
    if not members or not all(np.isfinite(v) and v >= 1.0 for v in members):
        raise InputError(
            f"pc.local_mixture must be a non-empty list of numbers >= 1, got {local_mixture!r}",
            field="pc.local_mixture",
            value=local_mixture,
        )
    order = np.argsort(members, kind="stable")
    mixture = tuple(members[i] for i in order)
    weights = None
    if local_prior is not None:
        try:
            weights = np.asarray(local_prior, float)
        except (TypeError, ValueError):
            weights = np.zeros(0)
        if weights.shape != (len(members),) or not np.all(np.isfinite(weights)) or np.any(weights <= 0):
            raise InputError(
                f"pc.local_prior must be one positive probability per member of pc.local_mixture, got {local_prior!r}",
                field="pc.local_prior",
                value=local_prior,
            )
        weights = tuple(float(v) for v in weights[order] / weights.sum())
    return PCTerm(
        grid,
        offset,
        factors,
        float(local_scale),
        float(pc_scale),
        float(reach),
        float(lengthscale_factor),
        float(coupling),
        mixture,
        weights,
    )


@dataclass(frozen=True, eq=False)
class PCPrior:
    """The MP-GPR-PC prior: an MP-GPR prior (its GMM gives the mean) and the component term.

    ``local`` is ``base`` with its lengthscales multiplied by the term's factor c (the local kernel)."""

    base: MPGPRPrior
    pc: PCTerm
    local: MPGPRPrior = field(init=False, repr=False)
    #: Prior mean and marginal covariances at query grids already planned on (see pc_query_terms).
    _query_terms: dict = field(default_factory=dict, init=False, repr=False, compare=False)
    #: The responsibilities and components at those grids (see times_terms), for the via-points' rows.
    _grid_terms: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "local", stretched(self.base, self.pc.lengthscale_factor))

    @property
    def n_outputs(self) -> int:
        return self.base.n_outputs

    @property
    def duration(self) -> float:
        return self.base.duration

    @cached_property
    def incremental(self) -> IncrementalTerms:
        """What :class:`PCPosterior` needs of this prior that no request changes, built on first use and kept."""
        return IncrementalTerms.of(self)


@dataclass(frozen=True, eq=False)
class IncrementalTerms:
    """The parts of :class:`PCPosterior` that depend on the prior alone (one per PCPrior, see PCPrior.incremental).

    A new via-point's row of the component term is rho(t - t') E(t)^T E(t') = b (F(t)^T F(t')) o G rho, (D, D)
    per earlier time t': one product of the q rows of E (:func:`weighted_factors`, which carry the coupling G),
    then the taper as one factor per time. (The r rows of F with G and rho as one factor per (D, D) block are
    fewer flops but cost more: a broadcast product over D-long inner loops costs more than the q / r times
    larger matrix product.)

    Attributes
    ----------
    low_rank : E, (q, N_grid, D), m: :func:`weighted_factors` (for predictions at any times).
    table : (N_grid, q D + D): E and the mean residual side by side on the term's grid, m;
        ``table_step`` its differences to the next grid time (one interpolation per via-point).
    taper_rate : -1 / (2 reach^2), 1/s^2 (0 for an infinite reach).
    even : (first time, spacing) s of an evenly spaced grid (the interval of a time by arithmetic), else None.
    query_factors : per query grid, E at its times as (q, N D), time-major (kept like query_terms).
    local_priors : per member s of the local scale mixture, the local term s a K_MP,c (:func:`weighted_local`).
    """

    low_rank: np.ndarray
    table: np.ndarray
    table_step: np.ndarray
    taper_rate: float
    even: tuple[float, float] | None
    query_factors: dict = field(default_factory=dict, repr=False)
    local_priors: dict = field(default_factory=dict, repr=False)

    @classmethod
    def of(cls, prior: PCPrior) -> IncrementalTerms:
        pc = prior.pc
        low_rank = weighted_factors(pc)
        table = np.concatenate([low_rank.transpose(1, 0, 2).reshape(pc.grid.size, -1), pc.offset], axis=1)
        spacing = np.diff(pc.grid)
        even = (float(pc.grid[0]), float(spacing.mean())) if np.allclose(spacing, spacing[0]) else None
        return cls(
            low_rank,
            table,
            np.diff(table, axis=0),
            -0.5 / pc.reach**2 if np.isfinite(pc.reach) else 0.0,
            even,
        )


def demo_components(residuals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and principal components of the demos' residuals (M, N, D) about the GMR mean.

    Returns the mean residual (N, D) and the components (r, N, D), metres, scaled so that
    sum_j f_j f_j^T = 1/(M - 1) sum_m (r_m - rbar)(r_m - rbar)^T, the unbiased sample covariance (over time
    AND output dimensions; :func:`coupling_matrix` keeps part of the latter)."""
    residuals = np.asarray(residuals, float)
    m, n, d = residuals.shape
    offset = residuals.mean(axis=0)
    centred = (residuals - offset[None]) / np.sqrt(max(m - 1, 1))
    _, s, vt = np.linalg.svd(centred.reshape(m, n * d), full_matrices=False)
    keep = s > RANK_TOLERANCE * max(float(s[0]), 1e-300)
    return offset, (s[keep, None] * vt[keep]).reshape(-1, n, d)


def held_out_components(base: MPGPRPrior, grid: np.ndarray, positions: np.ndarray) -> list[tuple[np.ndarray, ...]]:
    """Per demo m of ``positions`` (M, N, D) on ``grid`` (N,), the mean residual (N, D) and the components
    (r, N, D) of the OTHER demos' residuals about the GMR mean (:func:`demo_components`), metres: what every
    leave-one-out of the fit reads, computed once."""
    residuals = positions - prior_mean(base, grid)[None]
    return [demo_components(np.delete(residuals, held, axis=0)) for held in range(positions.shape[0])]


def coupling_matrix(coupling: float, n_outputs: int) -> np.ndarray:
    """G = lambda 1 1^T + (1 - lambda) I, (D, D): the Schur factor on the component term's D x D blocks.

    lambda = 1 keeps the demos' covariance between output dimensions, lambda = 0 keeps only each output's own
    (the block diagonal of the sample covariance). G is PSD for lambda in [0, 1], so the term stays PSD."""
    return coupling + (1.0 - coupling) * np.eye(n_outputs)


def interpolate(grid: np.ndarray, table: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``table`` (N, ...) tabulated on ``grid`` (N,) at ``times`` (n,) (held constant
    outside the grid), shape (n, ...)."""
    t = np.asarray(times, float).reshape(-1)
    n = grid.size
    if t.size == 1:  # one via-point at a time: scalar arithmetic instead of array machinery
        i = min(max(int(np.searchsorted(grid, t[0], side="right")) - 1, 0), n - 2)
        w = min(max((float(t[0]) - grid[i]) / (grid[i + 1] - grid[i]), 0.0), 1.0)
        return ((1.0 - w) * table[i] + w * table[i + 1])[None]
    idx = np.clip(np.searchsorted(grid, t, side="right") - 1, 0, n - 2)
    w = np.clip((t - grid[idx]) / (grid[idx + 1] - grid[idx]), 0.0, 1.0).reshape(-1, *([1] * (table.ndim - 1)))
    return (1.0 - w) * table[idx] + w * table[idx + 1]


def factors_at(pc: PCTerm, times: np.ndarray) -> np.ndarray:
    """The components at ``times`` (n,), shape (r, n, D), metres."""
    return interpolate(pc.grid, pc.factors.transpose(1, 0, 2), times).transpose(1, 0, 2)


def pc_mean(prior: PCPrior, times: np.ndarray, responsibilities: np.ndarray | None = None) -> np.ndarray:
    """Prior mean m(t) + offset(t) at ``times`` (n,), shape (n, D), metres; pass the GMM's responsibilities
    (n, K) at the times when they are at hand."""
    return gmr_mean(prior.base.gmm, times, responsibilities) + interpolate(prior.pc.grid, prior.pc.offset, times)


def taper(reach: float, times_a: np.ndarray, times_b: np.ndarray) -> np.ndarray:
    """rho(|t_a - t_b|) = exp(-(t_a - t_b)^2 / (2 reach^2)), shape (Na, Nb); ones for an infinite reach."""
    if not np.isfinite(reach):
        return np.ones((times_a.size, times_b.size))
    lag = times_a[:, None] - times_b[None, :]
    return np.exp(-0.5 * (lag / reach) ** 2)


def pc_kernel(pc: PCTerm, times_a: np.ndarray, times_b: np.ndarray) -> np.ndarray:
    """The component term rho(|t - t'|) F(t) F(t')^T o G (unweighted), shape (Na D, Nb D), time-major, m^2."""
    t_a, t_b = np.asarray(times_a, float).reshape(-1), np.asarray(times_b, float).reshape(-1)
    return pc_kernel_between(pc, t_a, factors_at(pc, t_a), t_b, factors_at(pc, t_b))


def pc_kernel_between(pc: PCTerm, t_a: np.ndarray, f_a: np.ndarray, t_b: np.ndarray, f_b: np.ndarray) -> np.ndarray:
    """:func:`pc_kernel` between t_a (Na,) and t_b (Nb,) from the components at them, f_a (r, Na, D) and f_b
    (r, Nb, D) (:func:`factors_at`), for callers that have them: (Na D, Nb D), m^2."""
    d = f_a.shape[2]
    blocks = np.tensordot(f_a, f_b, axes=([0], [0]))  # (Na, D, Nb, D)
    blocks = blocks * taper(pc.reach, t_a, t_b)[:, None, :, None] * coupling_matrix(pc.coupling, d)[None, :, None]
    return blocks.reshape(t_a.size * d, t_b.size * d)


def kernel_matrix(prior: PCPrior, times_a: np.ndarray, times_b: np.ndarray | None = None) -> np.ndarray:
    """Prior covariance a k_MP + b rho F F^T between ``times_a`` (Na,) and ``times_b`` (Nb,), (Na D, Nb D), m^2."""
    t_a = np.asarray(times_a, float).reshape(-1)
    t_b = t_a if times_b is None else np.asarray(times_b, float).reshape(-1)
    pc = prior.pc
    return pc.local_scale * prior_kernel(prior.local, t_a, t_b) + pc.pc_scale * pc_kernel(pc, t_a, t_b)


def marginal_covariances(prior: PCPrior, times: np.ndarray) -> np.ndarray:
    """k(t, t) = a sum_k h_k^2 C_k + b F(t) F(t)^T o G, shape (N, D, D), m^2."""
    t = np.asarray(times, float).reshape(-1)
    f = factors_at(prior.pc, t)
    low_rank = np.einsum("rna,rnb->nab", f, f) * coupling_matrix(prior.pc.coupling, prior.n_outputs)
    return prior.pc.local_scale * prior_marginal_covariances(prior.local, t) + prior.pc.pc_scale * low_rank


def stretched(base: MPGPRPrior, factor: float) -> MPGPRPrior:
    """``base`` with its lengthscales multiplied by ``factor``."""
    return base if factor == 1.0 else replace(base, lengthscales=base.lengthscales * factor)


def _folds(base: MPGPRPrior, grid: np.ndarray, positions: np.ndarray, reach: float, coupling: float, leave_out: bool):
    """Per fold, the component term on the grid (from the demos other than the held-out one if ``leave_out``,
    else from all of them) and the residuals it must explain, (N D, n_held) time-major."""
    m, n, d = positions.shape
    residuals = positions - prior_mean(base, grid)[None]
    folds = []
    for held in range(m) if leave_out else [None]:
        train = residuals if held is None else np.delete(residuals, held, axis=0)
        offset, factors = demo_components(train)
        term = PCTerm(grid, offset, factors, reach=reach, coupling=coupling)
        target = residuals - offset[None] if held is None else (residuals[held] - offset)[None]
        folds.append((pc_kernel(term, grid, grid), target.reshape(-1, n * d).T))
    return folds


def scale_objective(
    base: MPGPRPrior,
    grid: np.ndarray,
    positions: np.ndarray,
    reach: float = DEFAULT_REACH,
    coupling: float = 1.0,
    leave_out: bool = True,
):
    """The log likelihood (nats) of (a, b, c) as a function of (log a, log b, log c), with its gradient.

    ``leave_out=True``: sum over demos m of log N(r_m - rbar_{-m} | 0, a K_MP,c + b L_{-m} + noise), with
    rbar_{-m} and L_{-m} the mean residual and component term of the demos other than m (the demo-level
    leave-one-out predictive likelihood). ``leave_out=False``: the in-sample marginal likelihood of all
    demos with rbar and L from all of them. ``noise`` is the MP-GPR per-output noise of ``base``.

    Returns ``value(log_params, with_gradient=False)``: the log likelihood, and with ``with_gradient`` also
    its gradient (3,), from dL/dtheta = 1/2 tr((alpha alpha^T - A^-1) dA/dtheta); dK_MP,c / dlog c by a
    central difference of the kernel matrix (step 1e-4: error ~1e-8 relative)."""
    folds = _folds(base, grid, positions, reach, coupling, leave_out)
    noise = np.kron(np.eye(grid.size), np.diag(base.noise))
    step = 1e-4

    def value(log_params, with_gradient: bool = False):
        a, b, c = np.exp(log_params)
        local = prior_kernel(stretched(base, c), grid)
        total, grad = 0.0, np.zeros(3)
        if with_gradient:
            d_local = (
                prior_kernel(stretched(base, c * np.exp(step)), grid)
                - prior_kernel(stretched(base, c * np.exp(-step)), grid)
            ) / (2.0 * step)
        for low_rank, target in folds:
            cov = a * local + b * low_rank + noise
            try:
                chol = np.linalg.cholesky(cov)
            except np.linalg.LinAlgError:
                return (-np.inf, grad) if with_gradient else -np.inf
            alpha = cho_solve((chol, True), target)
            n_cols = target.shape[1]
            total += float(
                -0.5 * np.sum(target * alpha)
                - n_cols * np.sum(np.log(np.diag(chol)))
                - 0.5 * n_cols * target.shape[0] * LOG_2PI
            )
            if with_gradient:
                weights = alpha @ alpha.T - n_cols * cho_solve((chol, True), np.eye(cov.shape[0]))
                grad += 0.5 * np.array(
                    [np.sum(weights * local) * a, np.sum(weights * low_rank) * b, np.sum(weights * d_local) * a]
                )
        return (total, grad) if with_gradient else total

    return value


def _checked_demos(base: MPGPRPrior, grid: np.ndarray, positions, reach: float) -> tuple[np.ndarray, np.ndarray]:
    grid = checked_query_times(grid)
    positions = np.asarray(positions, float)
    if positions.ndim != 3 or positions.shape[1:] != (grid.size, base.n_outputs) or positions.shape[0] < 2:
        raise InputError(
            f"need at least 2 demos of shape ({grid.size}, {base.n_outputs}), got {positions.shape}",
            field="positions",
            value=positions.shape,
        )
    if np.isnan(reach) or reach <= 0:
        raise InputError(f"reach must be positive seconds (or inf), got {reach!r}", field="reach", value=reach)
    return grid, positions


def evenly_spaced(n_points: int, at_most: int) -> np.ndarray:
    """At most ``at_most`` evenly spaced indices of ``n_points`` grid points, the first and last included
    (all of them when there are no more)."""
    return np.unique(np.round(np.linspace(0, n_points - 1, min(n_points, at_most))).astype(int))


def adaptation_points(grid: np.ndarray) -> np.ndarray:
    """The grid indices (at most ADAPTATION_POINTS, evenly spaced) at which the inner leave-one-out compares a
    posterior mean with the held-out demo: its error is a time average of a smooth curve, and 200 points
    estimate it to within 1 % of 1,000 in about a quarter of the time (the via-points are still read off the
    whole grid)."""
    return evenly_spaced(grid.size, ADAPTATION_POINTS)


def _fit_points(grid: np.ndarray) -> np.ndarray:
    """At most FIT_POINTS evenly spaced grid indices: the likelihood's Cholesky factors are N D x N D, and 50 of
    100 points give the same model at an eighth of the cost."""
    return evenly_spaced(grid.size, FIT_POINTS)


def fit_scales_by_likelihood(base: MPGPRPrior, grid: np.ndarray, positions: np.ndarray, reach: float, coupling: float):
    """(a, b, c) maximising :func:`scale_objective` (L-BFGS-B in log space; a, b in SCALE_BOUNDS, c in
    LENGTHSCALE_FACTOR_BOUNDS) and the objective there, nats."""
    keep = _fit_points(grid)
    objective = scale_objective(base, grid[keep], positions[:, keep], reach, coupling)
    bounds = [tuple(np.log(SCALE_BOUNDS))] * 2 + [tuple(np.log(LENGTHSCALE_FACTOR_BOUNDS))]

    def loss(x):
        value, grad = objective(x, with_gradient=True)
        if not np.isfinite(value):
            return 1e10, np.zeros(3)
        return -value / positions.size, -grad / positions.size

    result = minimize(loss, np.zeros(3), jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": 100})
    return (*np.exp(result.x), float(-result.fun * positions.size))


def adaptation_errors(
    base: MPGPRPrior,
    grid: np.ndarray,
    positions: np.ndarray,
    ratios,
    lengthscale_factors,
    couplings,
    reach: float = DEFAULT_REACH,
    via_counts=INNER_VIA_COUNTS,
    per_fold: bool = False,
    amplitudes: np.ndarray | None = None,
    local_mixture=NO_MIXTURE,
    folds=None,
) -> np.ndarray:
    """Inner leave-one-out adaptation error of the prior shapes (c, a / b, lambda), m^2.

    For every demo j of ``positions`` (M, N, D) on ``grid`` (N,): the mean residual and the components are
    taken from the OTHER demos, the prior of each shape, b = s_amp and a = s_amp ratio (``amplitudes``
    (len(lengthscale_factors), len(ratios), len(couplings)) gives s_amp per shape; None: s_amp = 1), is
    conditioned on via-points read off demo j at the fractions k / (n + 1) of the duration (linear
    interpolation, default via-point covariance, n in ``via_counts``) as a plan conditions them: under the
    member of the local scale mixture ``local_mixture`` those via-points choose (the mode of
    p(s | via-points), as :func:`chosen_local_scale`; NO_MIXTURE: s = 1), and the squared distance between
    the posterior mean and demo j is averaged over the grid (at most ADAPTATION_POINTS of its times,
    :func:`adaptation_points`). Returns the average over demos and via-point counts, shape
    (len(lengthscale_factors), len(ratios), len(couplings)), or with ``per_fold`` every demo's and count's
    error, shape (M, len(via_counts), len(lengthscale_factors), len(ratios), len(couplings)).
    Needs M >= 3 (a single training demo has no components). ``folds``: :func:`inner_folds` of the same
    arguments, if already computed."""
    m, n, d = positions.shape
    t_v, subsets, folds = inner_folds(base, grid, positions, reach, via_counts) if folds is None else folds
    errors = np.zeros((m, len(via_counts), len(lengthscale_factors), len(ratios), len(couplings)))
    noise = DEFAULT_VIA_VARIANCE * np.eye(t_v.size * d)
    ratios, lams = np.asarray(ratios, float), np.asarray(couplings, float)
    members = np.asarray(local_mixture, float)
    log_prior = local_scale_log_prior(members)
    shapes = (len(lengthscale_factors), ratios.size, lams.size)
    amplitudes = np.ones(shapes) if amplitudes is None else np.asarray(amplitudes, float).reshape(shapes)
    for i, factor in enumerate(lengthscale_factors):
        local = stretched(base, factor)
        k_vv, k_qv = prior_kernel(local, t_v), prior_kernel(local, grid[adaptation_points(grid)], t_v)
        amp = amplitudes[i]  # (R, L)
        for j, (target, via_r, ((c_vv, c_qv), (u_vv, u_qv))) in enumerate(folds):
            for v, subset in enumerate(subsets):
                idx = (subset[:, None] * d + np.arange(d)).reshape(-1)
                sub, k = np.ix_(idx, idx), idx.size
                # Every (ratio, lambda, member) at once: (R, L, K, n D, n D) systems, batched.
                rest = amp[:, :, None, None] * (
                    lams[None, :, None, None] * c_vv[sub] + (1.0 - lams)[None, :, None, None] * u_vv[sub]
                )
                local_weight = amp * ratios[:, None]  # a of each shape, (R, L)
                a_vv = (
                    (local_weight[:, :, None] * members)[..., None, None] * k_vv[sub] + rest[:, :, None] + noise[:k, :k]
                )
                y = np.broadcast_to(via_r[idx], a_vv.shape[:-1])[..., None]
                if members.size > 1:  # the member the via-points choose: the mode of p(s | via-points)
                    quad = np.sum(y[..., 0] * np.linalg.solve(a_vv, y)[..., 0], axis=-1)
                    log_evidence = -0.5 * quad - 0.5 * np.linalg.slogdet(a_vv)[1]
                    best = np.argmax(log_evidence + log_prior, axis=-1)  # (R, L)
                else:
                    best = np.zeros(amp.shape, int)
                chosen = np.take_along_axis(a_vv, best[:, :, None, None, None], axis=2)[:, :, 0]
                gain = np.linalg.solve(chosen, y[:, :, 0])[..., 0]  # (R, L, n D)
                # The three kernels' corrections as one matrix product (BLAS; an einsum per term was the
                # fit's largest cost at N D = 6,000 query values).
                weights = np.concatenate(
                    [
                        gain * (local_weight * members[best])[:, :, None],
                        gain * (amp * lams[None, :])[:, :, None],
                        gain * (amp * (1.0 - lams)[None, :])[:, :, None],
                    ],
                    axis=-1,
                )
                kernels = np.concatenate([k_qv[:, idx], c_qv[:, idx], u_qv[:, idx]], axis=1)
                correction = weights @ kernels.T
                errors[j, v, i] = np.mean((correction - target) ** 2, axis=-1) * d
    return errors if per_fold else errors.mean(axis=(0, 1))


def inner_folds(
    base: MPGPRPrior,
    grid: np.ndarray,
    positions: np.ndarray,
    reach: float,
    via_counts=INNER_VIA_COUNTS,
    held_out: list | None = None,
):
    """What the inner leave-one-out needs of each held-out demo j of ``positions`` (M, N, D) on ``grid`` (N,),
    whatever the shape: the via-point times t_v (all counts of ``via_counts`` concatenated, s), the index sets of
    each count in t_v, and per demo (its target residual (N' D,) about the other demos' mean residual, its
    via-points' residual y_v - m(t_v) - rbar_-j(t_v) (n D,), and the other demos' component term at t_v and
    between the compared grid times and t_v, fully coupled and uncoupled: ((K_F(t_v, t_v), K_F(grid', t_v)) for
    lambda = 1, the same for lambda = 0), b = 1). The component term is linear in lambda, so these serve every
    coupling. The compared times grid' are the N' grid points of :func:`adaptation_points`. ``held_out``:
    :func:`held_out_components` of the same demos, if already computed."""
    d = positions.shape[2]
    via_sets = [np.arange(1, k + 1) / (k + 1) * grid[-1] for k in via_counts]
    t_v = np.concatenate(via_sets)
    subsets = np.split(np.arange(t_v.size), np.cumsum([v.size for v in via_sets])[:-1])
    residuals = positions - prior_mean(base, grid)[None]
    mean_v = prior_mean(base, t_v)
    keep = adaptation_points(grid)
    held_out = held_out_components(base, grid, positions) if held_out is None else held_out
    folds = []
    for held, (offset, factors) in enumerate(held_out):
        term = PCTerm(grid, offset, factors, reach=reach)
        uncoupled = replace(term, coupling=0.0)
        target = (residuals[held] - offset)[keep]  # (N', D): what the posterior correction should reach
        via_y = np.column_stack([np.interp(t_v, grid, positions[held, :, e]) for e in range(d)])
        via_r = (via_y - mean_v - interpolate(grid, offset, t_v)).reshape(-1)
        low = [(pc_kernel(t, t_v, t_v), pc_kernel(t, grid[keep], t_v)) for t in (term, uncoupled)]
        folds.append((target.reshape(-1), via_r, low))
    return t_v, subsets, folds


def inner_log_evidences(
    base: MPGPRPrior,
    grid: np.ndarray,
    positions: np.ndarray,
    local_scale: float,
    pc_scale: float,
    lengthscale_factor: float,
    coupling: float,
    local_mixture,
    reach: float = DEFAULT_REACH,
    via_counts=INNER_VIA_COUNTS,
    folds=None,
) -> np.ndarray:
    """log p(y_v | s) of the inner leave-one-out via-points under each member s of ``local_mixture``, nats,
    shape (M len(via_counts), len(local_mixture)), demo-major: for every demo j of ``positions`` (M, N, D)
    and count n, the via-points read off demo j at k / (n + 1) of the duration (default via-point
    covariance), their residual about m + rbar_-j, under the prior s a K_MP,c + b K_F,-j + S_v of the weights
    given (a = ``local_scale``, b = ``pc_scale``, c, lambda) with the components of the OTHER demos: the
    evidences :func:`fit_local_scale_prior` learns the prior on s from. ``folds``: :func:`inner_folds` of the
    same arguments, if already computed (the fit's own). n D x n D factors only."""
    d = positions.shape[2]
    t_v, subsets, folds = inner_folds(base, grid, positions, reach, via_counts) if folds is None else folds
    members = np.asarray(local_mixture, float)
    k_vv = local_scale * prior_kernel(stretched(base, lengthscale_factor), t_v)
    out = []
    for _, via_r, ((c_vv, _), (u_vv, _)) in folds:
        rest = pc_scale * (coupling * c_vv + (1.0 - coupling) * u_vv)
        for subset in subsets:
            idx = (subset[:, None] * d + np.arange(d)).reshape(-1)
            sub = np.ix_(idx, idx)
            covariance = rest[sub] + DEFAULT_VIA_VARIANCE * np.eye(idx.size)
            out.append(gaussian_log_evidences(members[:, None, None] * k_vv[sub][None] + covariance, via_r[idx])[0])
    return np.array(out)


def _floored(weights: np.ndarray, floor: float) -> np.ndarray:
    """(1 - K floor) w + floor: every member keeps at least ``floor`` of the prior."""
    return (1.0 - weights.size * floor) * weights + floor


def scale_prior_log_marginal(evidences: np.ndarray, weights: np.ndarray) -> float:
    """sum_f log sum_s p(s) p(y_f | s), nats: the log marginal evidence of the folds' via-points ``evidences``
    (F, K) under the members' prior ``weights`` (K,)."""
    with np.errstate(divide="ignore"):
        joint = np.asarray(evidences, float) + np.log(np.asarray(weights, float))[None]
    top = np.max(joint, axis=1, keepdims=True)
    return float(np.sum(top[:, 0] + np.log(np.sum(np.exp(joint - top), axis=1))))


def dof_prior(local_mixture, dof: float, floor: float = SCALE_PRIOR_FLOOR) -> np.ndarray:
    """The inverse-gamma(nu / 2, nu / 2) prior on the members (:func:`local_scale_log_prior`), normalised over
    them and floored (each member at least ``floor``), (K,)."""
    log_p = local_scale_log_prior(local_mixture, dof)
    p = np.exp(log_p - log_p.max())
    return _floored(p / p.sum(), floor)


def fit_local_scale_prior(
    evidences: np.ndarray, local_mixture, kind: str = "weights", floor: float = SCALE_PRIOR_FLOOR
) -> tuple[np.ndarray, dict]:
    """The prior on the members of ``local_mixture`` (K,) that maximises the log marginal evidence of the
    folds' via-points (:func:`scale_prior_log_marginal`; ``evidences`` (F, K) nats, :func:`inner_log_evidences`),
    every member at least ``floor``: empirical Bayes.

    ``kind="weights"``: free weights p = (1 - K floor) q + floor, q by EM (responsibilities of each fold's
    members under p, q the share of the non-floor part; each step raises the marginal). ``kind="dof"``: the
    inverse-gamma family, nu in SCALE_PRIOR_DOF_BOUNDS by a bounded search in log nu (:func:`dof_prior`).
    Returns the probabilities (K,) and {"kind", "dof" (nu, or None), "log_marginal" (nats), "folds" (F)}."""
    e = np.asarray(evidences, float)
    e = e[np.all(np.isfinite(e), axis=1)]
    k = len(local_mixture)
    if e.shape[0] == 0 or k == 1:
        p = np.full(k, 1.0 / k)
        return p, {"kind": kind, "dof": None, "log_marginal": 0.0, "folds": 0}
    if kind == "dof":
        from scipy.optimize import minimize_scalar

        def loss(log_nu):
            return -scale_prior_log_marginal(e, dof_prior(local_mixture, np.exp(log_nu), floor))

        bounds = np.log(SCALE_PRIOR_DOF_BOUNDS)
        result = minimize_scalar(loss, bounds=tuple(bounds), method="bounded", options={"xatol": 1e-4})
        # The bounded search does not evaluate the bounds themselves: a marginal that keeps rising takes one.
        best = min((float(result.x), *bounds), key=loss)
        dof = float(np.exp(best))
        p = dof_prior(local_mixture, dof, floor)
        return p, {"kind": kind, "dof": dof, "log_marginal": -float(loss(best)), "folds": int(e.shape[0])}
    if kind != "weights":
        raise InputError(f"kind must be 'weights' or 'dof', got {kind!r}", field="kind", value=kind)
    likelihood = np.exp(e - e.max(axis=1, keepdims=True))  # per fold, up to a factor that EM does not see
    q = np.full(k, 1.0 / k)
    previous = -np.inf
    for _ in range(10000):
        p = _floored(q, floor)
        joint = likelihood * p[None]
        share = (1.0 - k * floor) * likelihood * q[None] / joint.sum(axis=1, keepdims=True)
        q = share.sum(axis=0) / share.sum()
        value = scale_prior_log_marginal(e, _floored(q, floor))
        if value - previous <= 1e-12 * max(1.0, abs(value)):
            break
        previous = value
    p = _floored(q, floor)
    return p, {"kind": kind, "dof": None, "log_marginal": scale_prior_log_marginal(e, p), "folds": int(e.shape[0])}


def _held_out_terms(
    base: MPGPRPrior,
    grid: np.ndarray,
    positions: np.ndarray,
    ratio: float,
    lengthscale_factor: float,
    coupling: float,
    held_out: list | None = None,
):
    """Per demo m, its residual about the other demos' mean residual e_m (N, D) and the shape's prior blocks
    B_m (N, D, D) with the components of the demos other than m (m^2; b = 1, a = ratio). ``held_out``:
    :func:`held_out_components`, if already computed."""
    d = positions.shape[2]
    residuals = positions - prior_mean(base, grid)[None]
    local = ratio * prior_marginal_covariances(stretched(base, lengthscale_factor), grid)
    g = coupling_matrix(coupling, d)
    held_out = held_out_components(base, grid, positions) if held_out is None else held_out
    for held, (offset, factors) in enumerate(held_out):
        yield residuals[held] - offset, local + np.einsum("rna,rnb->nab", factors, factors) * g


def pointwise_amplitude(
    base: MPGPRPrior,
    grid: np.ndarray,
    positions: np.ndarray,
    ratio: float,
    lengthscale_factor: float,
    coupling: float,
    *,
    held_out: list | None = None,
) -> float:
    """The amplitude s of the prior s (ratio K_MP,c + F F^T o G) that maximises the demo-level leave-one-out
    GAUSSIAN likelihood of the demos' values one time at a time, closed form (dimensionless):

        s = 1 / (M N D) sum_m sum_i e_mi^T B_mi^-1 e_mi,   e_mi = r_m(t_i) - rbar_{-m}(t_i),

    B_mi the shape's D x D prior covariance at t_i with the components of the demos other than m. The joint
    likelihood over all times is dominated by the directions the smoothest shapes leave nearly empty and grows
    without bound there. B_mi's component part is a sample covariance of M - 1 demos: 1 / B_mi is biased up
    (Jensen), so this s is larger than the scale of the demos' spread (:func:`student_amplitude`)."""
    m, n, d = positions.shape
    total = 0.0
    for e, blocks in _held_out_terms(base, grid, positions, ratio, lengthscale_factor, coupling, held_out):
        total += float(np.sum(e * np.linalg.solve(blocks, e[:, :, None])[:, :, 0]))
    return max(total / (m * n * d), SCALE_BOUNDS[0] ** 2)  # demos without spread still give a valid term


def student_amplitude(
    base: MPGPRPrior,
    grid: np.ndarray,
    positions: np.ndarray,
    ratio: float,
    lengthscale_factor: float,
    coupling: float,
    tolerance: float = 1e-10,
    *,
    held_out: list | None = None,
) -> float:
    """The amplitude s of the prior s (ratio K_MP,c + F F^T o G) that maximises the demo-level leave-one-out
    STUDENT-t likelihood of the demos' values, one time and one output at a time (dimensionless):

        s = argmax sum_m sum_i sum_d log t_nu(e_mid | 0, s B_mi,dd),   nu = M - 2,

    e_mi and B_mi as in :func:`pointwise_amplitude`. A new value's residual about the mean of n Gaussian
    samples, scaled by their sample variance (n - 1 degrees of freedom), is Student-t with n - 1 degrees of
    freedom: here n = M - 1 other demos give the components. So the t, unlike the Gaussian, does not read the
    spread of the estimated variance as spread of the demos (the local term in B makes it approximate: it is
    exact where the component term dominates). Fixed point of the EM iteration s <- mean(w q), w = (nu + 1) /
    (nu + q / s), q = e^2 / B_dd, from the Gaussian s (each step raises the likelihood); M >= 3."""
    m = positions.shape[0]
    if m < 3:
        raise InputError(f"the Student-t amplitude needs at least 3 demos, got {m}", field="positions", value=m)
    squared = np.concatenate(
        [
            (e * e / np.diagonal(blocks, axis1=1, axis2=2)).reshape(-1)
            for e, blocks in _held_out_terms(base, grid, positions, ratio, lengthscale_factor, coupling, held_out)
        ]
    )
    return _student_scale(squared, m - 2.0, tolerance)


def _student_scale(squared: np.ndarray, dof: float, tolerance: float = 1e-10) -> float:
    """The EM fixed point of :func:`student_amplitude` for standardised squares ``squared`` (any shape)."""
    scale = max(float(np.mean(squared)), SCALE_BOUNDS[0] ** 2)
    for _ in range(1000):
        new = max(float(np.mean((dof + 1.0) / (dof + squared / scale) * squared)), SCALE_BOUNDS[0] ** 2)
        if abs(new - scale) <= tolerance * scale:
            return new
        scale = new
    return scale


def shape_amplitudes(
    base: MPGPRPrior,
    grid: np.ndarray,
    positions: np.ndarray,
    ratios,
    lengthscale_factors,
    couplings,
    amplitude: str,
    held_out: list | None = None,
) -> np.ndarray:
    """The amplitude ``amplitude`` (AMPLITUDES) fits to every shape, (len(lengthscale_factors), len(ratios),
    len(couplings)), dimensionless. The Student-t one reads only the diagonal of each D x D block, where the
    coupling G has ones, so it is computed once per (c, a / b) from one set of held-out components per demo.
    ``held_out``: :func:`held_out_components`, if already computed."""
    shapes = (len(lengthscale_factors), len(ratios), len(couplings))
    held_out = held_out_components(base, grid, positions) if held_out is None else held_out
    if amplitude != "student":
        return np.array(
            [
                AMPLITUDES[amplitude](base, grid, positions, r, c, lam, held_out=held_out)
                for c in lengthscale_factors
                for r in ratios
                for lam in couplings
            ]
        ).reshape(shapes)
    m = positions.shape[0]
    if m < 3:
        raise InputError(f"the Student-t amplitude needs at least 3 demos, got {m}", field="positions", value=m)
    residuals = positions - prior_mean(base, grid)[None]
    # Per demo: its squared residual about the other demos' mean, and their components' variance.
    e2 = np.stack([(residuals[held] - offset) ** 2 for held, (offset, _) in enumerate(held_out)])  # (M, N, D)
    components = np.stack([np.sum(factors**2, axis=0) for _, factors in held_out])
    out = np.zeros(shapes[:2])
    for i, c in enumerate(lengthscale_factors):
        local = np.diagonal(prior_marginal_covariances(stretched(base, c), grid), axis1=1, axis2=2)  # (N, D)
        for j, ratio in enumerate(ratios):
            out[i, j] = _student_scale(e2 / (ratio * local[None] + components), m - 2.0)
    return np.repeat(out[:, :, None], shapes[2], axis=2)


#: How fit_pc_term scales the fitted shape (a and b together): the demo-level leave-one-out likelihood of one
#: value at a time under a Student-t (default) or a Gaussian predictive.
AMPLITUDES = {"student": student_amplitude, "gaussian": pointwise_amplitude}
DEFAULT_AMPLITUDE = "student"


#: How fit_pc_term chooses the weights (see there).
CRITERIA = ("adaptation", "adaptation_mixture", "likelihood")


def best_shape(errors: np.ndarray, kernels: tuple[str, ...]) -> tuple[int, ...]:
    """The index of the least finite entry of the inner leave-one-out ``errors`` (any shape, m^2): a shape
    whose error is not finite (a failed fold) is never chosen, where argmin alone would pick a NaN. Raises
    ModelError naming ``kernels`` when no entry is finite."""
    finite = np.isfinite(errors)
    if not finite.any():
        raise ModelError(
            "no prior shape gave a finite leave-one-out adaptation error; the demos or the kernels are degenerate",
            field="kernels",
            value=list(kernels),
        )
    return tuple(int(v) for v in np.unravel_index(int(np.argmin(np.where(finite, errors, np.inf))), errors.shape))


def fit_pc_term(
    base: MPGPRPrior,
    grid: np.ndarray,
    positions: np.ndarray,
    reach: float = DEFAULT_REACH,
    criterion: str = "adaptation",
    amplitude: str = DEFAULT_AMPLITUDE,
    local_mixture=NO_MIXTURE,
    scale_prior: str = DEFAULT_SCALE_PRIOR,
) -> tuple[PCTerm, dict]:
    """Learn the component term from demos (M, N, D) aligned on ``grid`` (N,) and fit its weights.

    ``criterion="adaptation"`` (M >= 3): the shape of the prior, a / b, c and lambda, minimises the inner
    leave-one-out adaptation error of the Gaussian prior b = 1, a = a / b (:func:`adaptation_errors` over
    SHAPE_RATIOS, SHAPE_LENGTHSCALE_FACTORS, SHAPE_COUPLINGS); its amplitude (a and b scaled together) then
    maximises the demo-level leave-one-out likelihood of one value at a time under the predictive
    ``amplitude`` names (AMPLITUDES: "student", :func:`student_amplitude`, or "gaussian",
    :func:`pointwise_amplitude`). ``criterion="adaptation_mixture"``: every shape gets that amplitude first
    (:func:`shape_amplitudes`), and the shape minimises the inner leave-one-out error of the plan a request
    gets: that amplitude and the member of ``local_mixture`` the via-points choose (not the default: it
    leaves the cell's obstacles less to the local term; docs/method.md, fifth round). The term carries
    ``local_mixture``. ``criterion="likelihood"`` (and any
    M = 2): a, b and c all by the joint leave-one-out likelihood (:func:`scale_objective`), lambda = 1.
    ``scale_prior`` (SCALE_PRIORS) sets the prior on the members of ``local_mixture``: "fixed" keeps the
    inverse-gamma with nu = LOCAL_SCALE_DOF (the term's ``local_prior`` None); "dof" and "weights" learn it by
    :func:`fit_local_scale_prior` from the evidences of the inner leave-one-out via-points under the fitted
    weights (:func:`inner_log_evidences`, the same folds as the shape's; M >= 3 and an adaptation criterion,
    else fixed). Returns the term and the fit's figures: {"criterion", "amplitude" (None for the likelihood
    criterion), "log_likelihood" (nats), "adaptation_rmse" (m, or None), "scale_prior" (what was used),
    "scale_prior_dof" (nu, or None)}."""
    grid, positions = _checked_demos(base, grid, positions, reach)
    if criterion not in CRITERIA:
        raise InputError(f"criterion must be one of {CRITERIA}, got {criterion!r}", field="criterion", value=criterion)
    if scale_prior not in SCALE_PRIORS:
        raise InputError(
            f"scale_prior must be one of {SCALE_PRIORS}, got {scale_prior!r}", field="scale_prior", value=scale_prior
        )
    if amplitude not in AMPLITUDES:
        raise InputError(
            f"amplitude must be one of {sorted(AMPLITUDES)}, got {amplitude!r}", field="amplitude", value=amplitude
        )
    if criterion == "likelihood" or positions.shape[0] < 3:
        a, b, c, log_likelihood = fit_scales_by_likelihood(base, grid, positions, reach, 1.0)
        term = with_local_mixture(demo_pc_term(base, grid, positions, a, b, reach, c), local_mixture)
        figures = {"criterion": "likelihood", "amplitude": None, "log_likelihood": log_likelihood}
        return term, {**figures, "adaptation_rmse": None, "scale_prior": "fixed", "scale_prior_dof": None}
    shapes = (SHAPE_RATIOS, SHAPE_LENGTHSCALE_FACTORS, SHAPE_COUPLINGS)
    held_out = held_out_components(base, grid, positions)  # every leave-one-out below reads these
    folds = inner_folds(base, grid, positions, reach, held_out=held_out)
    if criterion == "adaptation_mixture":
        amplitudes = shape_amplitudes(base, grid, positions, *shapes, amplitude, held_out)
        errors = adaptation_errors(
            base, grid, positions, *shapes, reach, amplitudes=amplitudes, local_mixture=local_mixture, folds=folds
        )
    else:
        errors = adaptation_errors(base, grid, positions, *shapes, reach, folds=folds)
    i, j, k = best_shape(errors, base.kernels)
    c, ratio, lam = SHAPE_LENGTHSCALE_FACTORS[i], SHAPE_RATIOS[j], SHAPE_COUPLINGS[k]
    keep = _fit_points(grid)
    if criterion == "adaptation_mixture":
        scale = float(amplitudes[i, j, k])
    else:
        scale = AMPLITUDES[amplitude](base, grid, positions, ratio, c, lam, held_out=held_out)
    term = with_local_mixture(demo_pc_term(base, grid, positions, ratio * scale, scale, reach, c, lam), local_mixture)
    dof = None
    if scale_prior != "fixed" and len(term.local_mixture) > 1:
        evidences = inner_log_evidences(
            base, grid, positions, ratio * scale, scale, c, lam, term.local_mixture, reach, folds=folds
        )
        weights, prior_fit = fit_local_scale_prior(evidences, term.local_mixture, scale_prior)
        term, dof = _rechecked(term, local_prior=weights), prior_fit["dof"]
    figures = {
        "criterion": criterion,
        "amplitude": amplitude,
        "log_likelihood": float(
            scale_objective(base, grid[keep], positions[:, keep], reach, lam)(np.log([ratio * scale, scale, c]))
        ),
        "adaptation_rmse": float(np.sqrt(errors[i, j, k])),
        "scale_prior": scale_prior if term.local_prior is not None else "fixed",
        "scale_prior_dof": dof,
    }
    return term, figures


def demo_pc_term(
    base: MPGPRPrior,
    grid: np.ndarray,
    positions: np.ndarray,
    local_scale: float = 1.0,
    pc_scale: float = 1.0,
    reach: float = DEFAULT_REACH,
    lengthscale_factor: float = 1.0,
    coupling: float = 1.0,
) -> PCTerm:
    """The component term of demos (M, N, D) aligned on ``grid`` (N,) with given weights (no fit)."""
    offset, factors = demo_components(np.asarray(positions, float) - prior_mean(base, grid)[None])
    return checked_pc_term(grid, offset, factors, local_scale, pc_scale, reach, lengthscale_factor, coupling)


def with_reach(pc: PCTerm, reach: float) -> PCTerm:
    """The same component term with another taper lengthscale ``reach`` (s); the fitted weights are kept."""
    return _rechecked(pc, reach=reach)


def with_local_mixture(pc: PCTerm, local_mixture) -> PCTerm:
    """The same component term whose requests choose the local amplitude among ``local_mixture`` x a (a fitted
    prior on the members is kept for the same members, else dropped: the inverse-gamma with nu = 1)."""
    try:
        same = tuple(sorted(float(v) for v in local_mixture)) == pc.local_mixture
    except (TypeError, ValueError):
        same = False  # checked_pc_term names what is wrong with it
    return _rechecked(pc, local_mixture=local_mixture, local_prior=pc.local_prior if same else None)


def _rechecked(pc: PCTerm, **changes) -> PCTerm:
    fields = ("grid", "offset", "factors", "local_scale", "pc_scale", "reach", "lengthscale_factor", "coupling")
    values = {name: getattr(pc, name) for name in (*fields, "local_mixture", "local_prior")}
    return checked_pc_term(**{**values, **changes})


def gaussian_log_evidences(kernels: np.ndarray, residual: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """log N(residual | 0, A_k) for a stack of covariances ``kernels`` (K, n, n) and one ``residual`` (n,):
    the log densities (K,), nats (-inf where A_k is not positive definite), and the Cholesky factors
    (K, n, n) (NaN where it is not). One batched factorisation."""
    try:
        chol = np.linalg.cholesky(kernels)
    except np.linalg.LinAlgError:  # one member at a time, to find which
        chol = np.full_like(kernels, np.nan)
        for k, a in enumerate(kernels):
            try:
                chol[k] = np.linalg.cholesky(a)
            except np.linalg.LinAlgError:
                continue
    good = np.all(np.isfinite(chol), axis=(1, 2))
    out = np.full(kernels.shape[0], -np.inf)
    if np.any(good):
        z = np.linalg.solve(chol[good], np.broadcast_to(residual, (int(good.sum()), residual.size))[..., None])
        log_det = np.sum(np.log(np.diagonal(chol[good], axis1=1, axis2=2)), axis=1)
        out[good] = -0.5 * np.sum(z[..., 0] ** 2, axis=1) - log_det - 0.5 * residual.size * LOG_2PI
    return out, chol


def times_terms(prior: PCPrior, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What both kernel terms read of times (n,): the GMM's responsibilities (n, K) and the components
    (r, n, D) there (:func:`factors_at`)."""
    return gmr_responsibilities(prior.base.gmm, times), factors_at(prior.pc, times)


def _via_terms(prior: PCPrior, t_v: np.ndarray, y_v: np.ndarray, s_v: np.ndarray, at=None):
    """The via-points' local covariance a K_MP,c, the rest b K_F + S_v (both (n D, n D)) and their residual
    y_v - mu(t_v) (n D,); ``at``: :func:`times_terms` at t_v, if already computed."""
    pc = prior.pc
    h_v, f_v = times_terms(prior, t_v) if at is None else at
    local = pc.local_scale * kernel_between(prior.local, h_v, t_v, h_v, t_v)
    rest = pc.pc_scale * pc_kernel_between(pc, t_v, f_v, t_v, f_v) + block_diagonal(s_v)
    return local, rest, (y_v - pc_mean(prior, t_v, h_v)).reshape(-1)


def via_log_evidences(prior: PCPrior, t_v: np.ndarray, y_v: np.ndarray, s_v: np.ndarray, scales=None) -> np.ndarray:
    """The evidence of the via-points under each member of the local scale mixture, (len(scales),), nats:

        log p(y_v | s) = log N(y_v - mu(t_v) | 0, s a K_MP,c(t_v, t_v) + b K_F(t_v, t_v) + S_v)

    for the multipliers s of ``scales`` (default the term's ``local_mixture``); t_v (n,), y_v (n, D),
    s_v (n, D, D) already checked. n D x n D Cholesky factors only: no query-grid work."""
    scales = np.asarray(prior.pc.local_mixture if scales is None else scales, float)
    local, rest, residual = _via_terms(prior, t_v, y_v, s_v)
    return gaussian_log_evidences(scales[:, None, None] * local[None] + rest[None], residual)[0]


def local_scale_log_prior(scales, dof: float = LOCAL_SCALE_DOF) -> np.ndarray:
    """log p(s) + const of the inverse-gamma(nu / 2, nu / 2) prior on members s of a log-spaced mixture,
    (len(scales),), nats: the density times s (the log grid's spacing), -(nu / 2) log s - nu / (2 s)."""
    s = np.asarray(scales, float)
    return -0.5 * dof * np.log(s) - 0.5 * dof / s


def member_log_prior(pc: PCTerm) -> np.ndarray:
    """log p(s) (+ const) of the members of ``pc.local_mixture``, (K,), nats: the fitted ``pc.local_prior``, or
    for a term without one the inverse-gamma with nu = LOCAL_SCALE_DOF (:func:`local_scale_log_prior`)."""
    if pc.local_prior is None:
        return local_scale_log_prior(pc.local_mixture)
    return np.log(np.asarray(pc.local_prior, float))


def _mode(
    mixture, local: np.ndarray, rest: np.ndarray, residual: np.ndarray, log_prior: np.ndarray | None = None
) -> tuple[float, np.ndarray | None]:
    """The posterior mode of s over ``mixture`` given the via-points' terms (see :func:`_via_terms`) and the
    Cholesky factor of its covariance (None when no member's covariance is positive definite). ``log_prior``:
    the members' log prior (default the inverse-gamma with nu = LOCAL_SCALE_DOF)."""
    scales = np.asarray(mixture, float)
    if scales.size == 1:  # no choice to make: the factor alone
        try:
            return float(scales[0]), np.linalg.cholesky(scales[0] * local + rest)
        except np.linalg.LinAlgError:
            return float(scales[0]), None
    evidences, chol = gaussian_log_evidences(scales[:, None, None] * local[None] + rest[None], residual)
    posterior = evidences + (local_scale_log_prior(scales) if log_prior is None else log_prior)
    if not np.any(np.isfinite(posterior)):
        return float(scales[-1]), None
    best = int(np.argmax(posterior))
    return float(scales[best]), chol[best]


def chosen_local_scale(prior: PCPrior, t_v: np.ndarray, y_v: np.ndarray, s_v: np.ndarray) -> float:
    """The multiplier s of the local amplitude that the via-points make most probable: the mode of the
    posterior p(s | via-points) ~ p(via-points | s) p(s) over the term's ``local_mixture``
    (:func:`via_log_evidences`, :func:`member_log_prior`; 1 for no via-points or no mixture). Via-points
    the demos' components explain keep s = 1; via-points far outside the demos (an obstacle's) raise it, so
    the local term, not the whole-motion components, explains them. With no member positive definite, the
    widest (the best conditioned; the solve then reports what fails)."""
    mixture = prior.pc.local_mixture
    if len(mixture) == 1 or t_v.size == 0:
        return float(mixture[0]) if t_v.size else 1.0
    return _mode(mixture, *_via_terms(prior, t_v, y_v, s_v), member_log_prior(prior.pc))[0]


def pc_query_terms(prior: PCPrior, t_q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Prior mean (N, D), marginal covariances (N, D, D) and the local term's part a sum_k h_k^2 C_k of them
    (N, D, D) at query times t_q (N,), kept per grid like lfd.mpgpr.query_terms (read-only arrays: every plan
    on the same grid reuses them)."""

    def compute():
        local = prior.pc.local_scale * prior_marginal_covariances(prior.local, t_q)
        return pc_mean(prior, t_q), marginal_covariances(prior, t_q), local

    return kept_per_grid(prior._query_terms, t_q, compute)


def singular_via_covariance(times: np.ndarray) -> ModelError:
    """The error of via-points at ``times`` (n,) s whose joint covariance is not positive definite."""
    return ModelError(
        "the via-point covariance is singular; give the via-points larger covariances",
        field="via_points.covariance",
        value=np.asarray(times).tolist(),
    )


def condition_dense(prior: PCPrior, t_q: np.ndarray, t_v: np.ndarray, y_v: np.ndarray, s_v: np.ndarray):
    """Posterior mean (N, D) and per-time covariance (N, D, D) by one dense solve, on via-points already
    checked (t_v (n,), y_v (n, D), s_v (n, D, D)), under the member s of the local scale mixture the
    via-points choose (:func:`chosen_local_scale`): prior covariance s a K_MP,c + b K_F."""
    d = prior.n_outputs
    mean_q, cov_q, local_q = pc_query_terms(prior, t_q)
    if t_v.size == 0:
        return mean_q.copy(), cov_q.copy()
    pc = prior.pc
    h_v, f_v = at_v = times_terms(prior, t_v)
    local, rest, residual = _via_terms(prior, t_v, y_v, s_v, at_v)
    scale, chol = _mode(pc.local_mixture, local, rest, residual, member_log_prior(pc))  # one factor per member
    if chol is None:
        raise singular_via_covariance(t_v)
    h_q, f_q = kept_per_grid(prior._grid_terms, t_q, lambda: times_terms(prior, t_q))
    k_vq = scale * pc.local_scale * kernel_between(prior.local, h_v, t_v, h_q, t_q)
    k_vq += pc.pc_scale * pc_kernel_between(pc, t_v, f_v, t_q, f_q)
    v = solve_triangular(chol, k_vq, lower=True)
    mean = mean_q + (v.T @ solve_triangular(chol, residual, lower=True)).reshape(-1, d)
    vv = v.reshape(v.shape[0], t_q.size, d)
    prior_blocks = cov_q if scale == 1.0 else cov_q + (scale - 1.0) * local_q
    return mean, prior_blocks - np.einsum("sna,snb->nab", vv, vv)


def weighted_factors(pc: PCTerm) -> np.ndarray:
    """E (q, N, D) on the term's grid with sum_j e_j(t) e_j(t')^T = b F(t) F(t')^T o G, metres: the components
    scaled by sqrt(b lambda), then for each output d the components kept on d alone scaled by
    sqrt(b (1 - lambda)) (each part only when its weight is not 0)."""
    d = pc.factors.shape[2]
    parts = [np.sqrt(pc.pc_scale * pc.coupling) * pc.factors] if pc.coupling > 0 else []
    if pc.coupling < 1:
        for out in range(d):
            own = np.zeros_like(pc.factors)
            own[:, :, out] = pc.factors[:, :, out]
            parts.append(np.sqrt(pc.pc_scale * (1.0 - pc.coupling)) * own)
    return np.concatenate(parts)


def weighted_local(prior: PCPrior, scale: float = 1.0) -> MPGPRPrior:
    """The local term s a K_MP,c as an MPGPRPrior: lengthscales c l_k and conditional covariances s a C_k (the
    GMM, so the GMR mean and responsibilities, unchanged); ``scale`` is the mixture member s."""
    local = replace(prior.local)
    object.__setattr__(local, "conditional", scale * prior.pc.local_scale * prior.local.conditional)
    return local


class PCPosterior(MPGPRPosterior):
    """MP-GPR-PC conditioned on via-points on a fixed query grid, one via-point at a time, under one member
    ``local_scale`` = s of the local scale mixture (default 1, the fitted prior; :class:`MixturePosterior`
    follows the member the via-points choose).

    lfd.mpgpr.MPGPRPosterior on the local term a K_MP,c (:func:`weighted_local`), whose block Cholesky update
    it keeps as it is; each new via-point's kernel row, its diagonal block and its residual get the component
    term and the mean residual (:meth:`_new_row`): one (q x D)^T (q x (N + n) D) product, the taper and one
    interpolation more than MP-GPR per via-point. ``prior`` is the local MPGPRPrior, ``pc_prior`` the
    PCPrior.
    """

    def __init__(self, prior: PCPrior, query_times: np.ndarray, local_scale: float = 1.0):
        terms = prior.incremental
        local = terms.local_priors.get(local_scale)
        if local is None:  # each member's local prior kept too: it keeps its own query-grid terms
            local = terms.local_priors.setdefault(local_scale, weighted_local(prior, local_scale))
        super().__init__(local, query_times)
        self.pc_prior = prior
        pc = prior.pc
        # The whole prior's mean and marginal covariances at the grid, kept per grid by the prior.
        mean_q, cov_q, local_q = pc_query_terms(prior, self.query_times)
        self._mean = mean_q.reshape(-1).copy()
        blocks = cov_q if local_scale == 1.0 else cov_q + (local_scale - 1.0) * local_q
        self._blocks_t = blocks.transpose(1, 2, 0).copy()
        self._low_rank = terms.low_rank
        self._table, self._table_step = terms.table, terms.table_step
        self._even, self._grid, self._taper_rate = terms.even, pc.grid, terms.taper_rate
        self._q = terms.low_rank.shape[0]

        def query_factors():
            e_q = interpolate(pc.grid, terms.low_rank.transpose(1, 0, 2), self.query_times)  # (N, q, D)
            return (np.ascontiguousarray(e_q.transpose(1, 0, 2).reshape(self._q, -1)),)

        # E at the query times then at the via-points, (q, (N + capacity) D).
        self._e_all = kept_per_grid(terms.query_factors, self.query_times, query_factors)[0].copy()

    def _new_row(self, t: float, h_new: np.ndarray, lag: np.ndarray, y: np.ndarray):
        row, term, residual = self._row_terms(t, h_new, lag, y)
        return row + term, residual

    def _row_terms(self, t: float, h_new: np.ndarray, lag: np.ndarray, y: np.ndarray):
        """:meth:`_new_row`'s two terms apart: the local term's row and the component term's row, both
        (D, (N + n + 1) D) time-major (new arrays), and the residual y - mu(t) (D,)."""
        row, residual = super()._new_row(t, h_new, lag, y)
        d, q, grid = self._d, self._q, self._grid
        seen = self.query_times.size + self._n_via
        if self._even is not None:
            x = (t - self._even[0]) / self._even[1]
            i = min(max(int(x), 0), grid.size - 2)
            w = min(max(x - i, 0.0), 1.0)
        else:
            i = min(max(int(np.searchsorted(grid, t, side="right")) - 1, 0), grid.size - 2)
            w = min(max((t - grid[i]) / (grid[i + 1] - grid[i]), 0.0), 1.0)
        at = self._table[i] + w * self._table_step[i]
        e_new = at[: q * d].reshape(q, d)
        if self._e_all.shape[1] < (seen + 1) * d:  # geometric growth; the columns past N + n + 1 are never read
            grown = np.zeros((q, 2 * self._e_all.shape[1]))
            grown[:, : self._e_all.shape[1]] = self._e_all
            self._e_all = grown
        self._e_all[:, seen * d : (seen + 1) * d] = e_new
        term = e_new.T @ self._e_all[:, : (seen + 1) * d]  # itself last
        if self._taper_rate:
            rho = lag * lag
            rho *= self._taper_rate
            np.exp(rho, out=rho)
            term.reshape(d, seen + 1, d)[...] *= rho[:, None]
        return row, term, residual - at[q * d :]

    def _cross(self, h_new, t_new, h_other, t_other) -> np.ndarray:
        local = super()._cross(h_new, t_new, h_other, t_other)
        return local + self.pc_prior.pc.pc_scale * pc_kernel(self.pc_prior.pc, t_new, t_other)

    def predict(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean (N, D) and per-time covariance (N, D, D) at any ``times`` (N,)."""
        t = np.asarray(times, float).reshape(-1)
        mean, cov = super().predict(t)  # the correction through _cross includes the component term
        e = interpolate(self.pc_prior.pc.grid, self._low_rank.transpose(1, 0, 2), t)  # (N, q, D)
        return mean + interpolate(self.pc_prior.pc.grid, self.pc_prior.pc.offset, t), cov + np.einsum(
            "nqa,nqb->nab", e, e
        )


class MemberEvidence:
    """log p(via-points | s) for every member s of a local scale mixture, kept up to date one via-point at a
    time by the block Cholesky update of each member's n D x n D factor, batched over the members (stacked
    arrays: one product serves all of them; no query-grid work).

    Keeps, per member, the inverse factor L^-1 of A_s = s a K_MP,c + b K_F + S_v and z = L^-1 (y - mu) side by
    side (row i: z_i, then row i of L^-1), so that a new block row costs products only:
    l21 = k_new L^-T, l22 = chol(k_new,new + S - l21 l21^T), and the new rows
    [z | L^-1]_new = l22^-1 ([residual | 0] - l21 [z | L^-1]), with [l22^-1] on the new diagonal block.
    Evidence log N(y - mu | 0, A_s) = -|z|^2 / 2 - sum log diag L - n D log(2 pi) / 2.

    The members' D x D Schur complements sit on the diagonal of one (K D, K D) Fortran-ordered array, so that
    one LAPACK call factors all of them and one inverts the factors, in place (the zero blocks between members
    stay exact zeros: the factor and its inverse of a block-diagonal matrix are its blocks'), instead of
    numpy's batched Cholesky and inverse (several times the wrapper cost on (K, D, D) arrays). The inverse
    factors are kept rather than the factors: l21 by one batched product for all members, where triangular
    solves with the factors take one LAPACK call per member (docs/method.md, "Where an MP-GPR-PC addition's
    time goes")."""

    def __init__(self, scales, n_outputs: int):
        self.scales = np.asarray(scales, float)
        self._scales3 = self.scales[:, None, None]
        self._d = d = n_outputs
        k = self.scales.size
        self._buffer = np.zeros((k, 0, 1))  # (K, capacity, 1 + capacity): [z | L^-1], grown geometrically
        self._half = np.zeros(k)  # -(|z|^2 + log det A) / 2 so far
        self._failed = np.zeros(k, bool)  # members whose covariance stopped being positive definite
        self._any_failed = False
        self._size = 0
        # Scratch of every addition: the Schur complements, then their factors l22, then l22^-1, in place.
        self._blocks = np.zeros((k * d, k * d), order="F")
        rows, cols = self._blocks.strides
        self._diagonal = np.lib.stride_tricks.as_strided(self._blocks, (k, d, d), (d * (rows + cols), rows, cols))

    @property
    def log_evidences(self) -> np.ndarray:
        """(K,) nats; -inf for a member whose covariance stopped being positive definite."""
        return np.where(self._failed, -np.inf, self._half - 0.5 * self._size * LOG_2PI)

    def mode(self, log_prior: np.ndarray) -> int | None:
        """The member of largest evidence + ``log_prior`` (K,), None when no member is positive definite."""
        score = self._half + log_prior
        if self._any_failed:  # rare: their (meaningless) sums must not be chosen
            score[self._failed] = -np.inf
        best = int(score.argmax())
        return best if math.isfinite(score[best]) else None

    def inverse_factor(self, member: int) -> np.ndarray:
        """L^-1 of member ``member``, (n D, n D) (a view)."""
        return self._buffer[member, : self._size, 1 : self._size + 1]

    def whitened(self, member: int) -> np.ndarray:
        """z = L^-1 (y - mu) of member ``member``, (n D,) (a view)."""
        return self._buffer[member, : self._size, 0]

    def state(self) -> tuple:
        """What :meth:`restore` needs to undo later additions (the rows past the size are never read)."""
        return self._size, self._half.copy(), self._failed.copy()

    def restore(self, state: tuple) -> None:
        self._size, self._half, self._failed = state[0], state[1].copy(), state[2].copy()
        self._any_failed = bool(self._failed.any())

    def add(self, local_rows, pc_rows, cov, residual, required: int | None):
        """Add one via-point: its local (weighted by a, not by s) and component covariances with the earlier
        via-points and itself, (D, n D + D) each (itself last), its covariance (D, D) and its residual
        y - mu(t) (D,).

        Returns the new block row's l21 (K, D, n D) and l22^-1 (K, D, D) of every member (the mode's posterior
        reuses its own; l22^-1 is a view of scratch that the next addition overwrites), or None, changing
        nothing, when member ``required`` (every member, if None) stops being positive definite; other members
        that do are marked failed and carry on with l22 = I."""
        s, n, d = self._scales3, self._size, self._d
        k = s.size
        buffer = self._buffer
        rows = s * local_rows
        rows += pc_rows  # (K, D, n + D): each member's s a k_MP,c + b k_F
        l21 = rows[:, :, :n] @ buffer[:, :n, 1 : n + 1].transpose(0, 2, 1)  # rows L^-T
        schur = self._diagonal
        np.add(rows[:, :, n:], cov, out=schur)
        schur -= l21 @ l21.transpose(0, 2, 1)
        failed = None
        if dpotrf(self._blocks, lower=1, clean=1, overwrite_a=1)[1] != 0:  # one member at a time, to find which
            failed = np.zeros(k, bool)
            schur[...] = rows[:, :, n:] + cov - l21 @ l21.transpose(0, 2, 1)  # the factorisation overwrote some
            for j in range(k):
                try:
                    schur[j] = np.linalg.cholesky(schur[j])
                except np.linalg.LinAlgError:
                    schur[j], failed[j] = np.eye(d), True
            if failed.all() if required is None else failed[required]:
                return None
        log_det = np.log(np.diagonal(self._blocks)).reshape(k, d).sum(axis=1)  # of l22
        dtrtri(self._blocks, lower=1, overwrite_c=1)
        l22_inverse = schur
        if buffer.shape[1] < n + d:
            capacity = 2 * (n + d)
            grown = np.zeros((k, capacity, capacity + 1))
            grown[:, :n, : n + 1] = buffer[:, :n, : n + 1]
            self._buffer = buffer = grown
        product = l21 @ buffer[:, :n, : n + 1]  # [l21 z | l21 L^-1]
        product[:, :, 0] -= residual
        np.matmul(-l22_inverse, product, out=buffer[:, n : n + d, : n + 1])
        buffer[:, n : n + d, n + 1 : n + d + 1] = l22_inverse
        z_new = buffer[:, n : n + d, 0]
        self._half -= 0.5 * np.einsum("kd,kd->k", z_new, z_new) + log_det
        if failed is not None:
            self._failed |= failed
            self._any_failed = bool(self._failed.any())
        self._size = n + d
        return l21, l22_inverse


class MixturePosterior(PCPosterior):
    """MP-GPR-PC with its local scale mixture conditioned one via-point at a time on a fixed query grid: the
    evidence of every member is kept up to date (:class:`MemberEvidence`), and the mean and covariance are
    those under the posterior mode of s (:func:`chosen_local_scale`), the same answer as
    :func:`condition_dense` after every addition.

    One kernel row per via-point serves every member (the members differ by s on the local term only:
    s local_row + component_row), and the mode's posterior takes its factor's new block row from the
    members' batched update instead of a factorisation of its own. When the mode moves to another member,
    its [W | alpha] = L_s^-1 [K_s,vq | y - mu] is formed in one product from that member's inverse factor
    (kept by the evidence) and the via-points' covariances with the query grid (the local term's rows kept, the
    component term's formed again from the components at both), and the mean and per-time blocks are formed
    again from it: no member ever falls behind on via-points.
    """

    #: The mode's factor is its member's in the evidence: MPGPRPosterior's own factor buffer is not kept.
    _keeps_factor = False

    def __init__(self, prior: PCPrior, query_times: np.ndarray):
        super().__init__(prior, query_times, 1.0)
        mixture = prior.pc.local_mixture
        self._evidence = MemberEvidence(mixture, prior.n_outputs)
        self._log_prior = member_log_prior(prior.pc)
        self._scale = 1.0  # no via-points: the fitted prior
        self._member = mixture.index(1.0) if 1.0 in mixture else None
        self._prior_terms = pc_query_terms(prior, self.query_times)
        # The via-points' rows with the query grid of the local term (weighted by a, not by s), (capacity D, N D):
        # with the component term's (:meth:`_component_cross`), what a change of mode multiplies by the new
        # member's inverse factor.
        self._local_q = np.empty((0, self._mean.size))

    @property
    def local_scale(self) -> float:
        """The member s the via-points so far choose."""
        return self._scale

    def _reserve(self, n_via: int) -> None:
        super()._reserve(n_via)
        rows = self._via_y.shape[0] * self._d
        if self._local_q.shape[0] < rows:
            kept = self._n_via * self._d
            grown = np.empty((rows, self._mean.size))
            grown[:kept] = self._local_q[:kept]
            self._local_q = grown

    def _new_row(self, t: float, h_new: np.ndarray, lag: np.ndarray, y: np.ndarray):
        row, term, residual = self._row_terms(t, h_new, lag, y)
        return (row, term), residual

    def _extend_factor(self, t: float, row, residual: np.ndarray, cov: np.ndarray) -> np.ndarray | None:
        """Every member's evidence by one batched block row (:meth:`MemberEvidence.add`), then the mode's new
        rows [W_new | alpha_new] = l22^-1 ([k_new_q | residual] - l21 [W | alpha]) from its l21 and l22 (None
        before the first via-point when the fitted s = 1 is not a member). Raises ModelError, changing nothing
        read, when the mode's covariance stops being positive definite."""
        local, term = row
        d, n, size = self._d, self._n_via * self._d, self._mean.size
        added = self._evidence.add(local[:, size:], term[:, size:], cov, residual, self._member)
        if added is None:
            raise ModelError(
                f"via-point at t = {t!r} s makes the via-point covariance singular; give it a larger covariance",
                field="via_points.covariance",
                value=cov.tolist(),
            )
        self._local_q[n : n + d] = local[:, :size]
        m = self._member
        if m is None:
            return None
        l21, l22_inverse = added
        rhs = np.empty((d, size + 1))
        if self._scale == 1.0:
            np.add(local[:, :size], term[:, :size], out=rhs[:, :size])
        else:
            np.multiply(local[:, :size], self._scale, out=rhs[:, :size])
            rhs[:, :size] += term[:, :size]
        rhs[:, size] = residual
        if n:
            rhs -= l21[m] @ self._w[:n]
        w_new = self._w[n : n + d]
        np.matmul(l22_inverse[m], rhs, out=w_new)
        return w_new

    def _downdate(self, w_new: np.ndarray | None) -> None:
        if w_new is not None:
            super()._downdate(w_new)

    def _add_checked(self, t: float, y: np.ndarray, cov: np.ndarray) -> MixturePosterior:
        super()._add_checked(t, y, cov)
        best = self._evidence.mode(self._log_prior)
        if best is not None and best != self._member:
            self._move_mode(best)
        return self

    def _move_mode(self, member: int) -> None:
        """Make ``member`` the mode: [W | alpha] = L_s^-1 [s K_local,vq + K_F,vq | y - mu] in one product, then
        the mean mu_q + W^T alpha and the per-time blocks k_s(t, t) - sum of W's columns' outer products."""
        scale = float(self._evidence.scales[member])
        d, n, size = self._d, self._n_via * self._d, self._mean.size
        kernels = scale * self._local_q[:n]
        kernels += self._component_cross()
        w = self._w[:n]
        np.matmul(self._evidence.inverse_factor(member), kernels, out=w[:, :size])
        w[:, size] = self._evidence.whitened(member)
        mean_q, cov_q, local_q = self._prior_terms
        self._mean = mean_q.reshape(-1) + w[:, :size].T @ w[:, size]
        per_time = w[:, :size].reshape(n, -1, d).transpose(1, 2, 0)  # (N, D, n D)
        blocks = cov_q + (scale - 1.0) * local_q - per_time @ per_time.transpose(0, 2, 1)
        self._blocks_t = blocks.transpose(1, 2, 0).copy()
        self._scale, self._member = scale, member
        self._prior_cov = None  # full_covariance's prior is the member's

    def _component_cross(self) -> np.ndarray:
        """b K_F between the via-points so far and the query grid, (n D, N D), m^2, from E at both (kept for the
        kernel rows): the component rows :meth:`_row_terms` gave, formed again at a change of mode instead of
        copied into a buffer at every addition."""
        n_q, n_via, d = self.query_times.size, self._n_via, self._d
        e_q, e_v = self._e_all[:, : n_q * d], self._e_all[:, n_q * d : (n_q + n_via) * d]
        term = e_v.T @ e_q
        if self._taper_rate:
            rho = taper(self.pc_prior.pc.reach, self._t_all[n_q : n_q + n_via], self.query_times)  # (n, N)
            term.reshape(n_via, d, n_q * d)[...] *= np.repeat(rho, d, axis=1)[:, None, :]  # long inner loops
        return term

    def _cross(self, h_new, t_new, h_other, t_other) -> np.ndarray:
        local = MPGPRPosterior._cross(self, h_new, t_new, h_other, t_other)  # a K_MP,c
        return self._scale * local + self.pc_prior.pc.pc_scale * pc_kernel(self.pc_prior.pc, t_new, t_other)

    def predict(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean (N, D) and per-time covariance (N, D, D) of the mode at any ``times`` (N,)."""
        t = np.asarray(times, float).reshape(-1)
        prior = self.pc_prior
        mean = pc_mean(prior, t)
        cov = marginal_covariances(prior, t)
        if self._scale != 1.0:
            cov = cov + (self._scale - 1.0) * prior.pc.local_scale * prior_marginal_covariances(prior.local, t)
        if self.n_via:
            n_q = self.query_times.size
            h_v = self._h_all_t[:, n_q : n_q + self.n_via].T
            k_vt = self._cross(h_v, self.via_times, gmr_responsibilities(prior.base.gmm, t), t)  # (n D, N D)
            v = self._evidence.inverse_factor(self._member) @ k_vt
            mean = mean + (self._evidence.whitened(self._member) @ v).reshape(-1, self._d)
            vv = v.reshape(v.shape[0], t.size, self._d)
            cov = cov - np.einsum("sna,snb->nab", vv, vv)
        return mean, cov

    def add_via_points(self, times, positions, covariances=None) -> MixturePosterior:
        """Add several via-points one after the other (validated together, once). Returns self. All or
        nothing, as PCPosterior.add_via_points: when one is refused, the posterior is left as it was."""
        times, positions, covs = checked_model_via_points(
            self.pc_prior.base, times, positions, covariances, require=False
        )
        n = self._n_via * self._d
        # The buffers past n_via are never read; a change of mode rewrites [W | alpha] up to n_via.
        before = (self._mean.copy(), self._blocks_t.copy(), self._n_via, self._w[:n].copy(), self._scale, self._member)
        evidence = self._evidence.state()
        try:
            for j in range(times.size):
                self._add_checked(float(times[j]), positions[j], covs[j])
        except RobocellError:
            self._mean, self._blocks_t, self._n_via, w, self._scale, self._member = before
            self._w[:n] = w
            self._evidence.restore(evidence)
            self._prior_cov = None
            raise
        return self
