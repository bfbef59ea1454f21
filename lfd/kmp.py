"""KMP baseline (kernelized movement primitives, Huang et al., IJRR 2019) with via-points (docs/method.md).

The reference database is a probabilistic trajectory {t_i, mu_i, Sigma_i}, i = 1..N: the GMR mean and
covariance sampled on the time grid (the caller computes GMR and passes arrays). With the kernel
k(t, t') = sigma^2 exp(-(s - s')^2 / l) I_D on scaled time s = t / time_scale (block-diagonal over outputs),
K the (N D x N D) Gram matrix of the database and Sigma = blockdiag(Sigma_i):

    mean(t)       = k*(t) (K + lambda_mean Sigma)^-1 mu
    covariance(t) = (N / lambda_cov) (k(t, t) - k*(t) (K + lambda_cov Sigma)^-1 k*(t)^T)

with N the CURRENT database size (it grows when a via-point is appended). The returned covariance is
KMP's predictive covariance as defined above (there is no separate observation noise in KMP).

Note the kernel's exponent is -(s - s')^2 / l as written in Wu et al. (2021), not the usual
-(s - s')^2 / (2 l^2): with l = 0.1 the correlation length is sqrt(l / 2) ~ 0.22 scaled-time units.

Time scaling (a choice the paper leaves open). The kernel acts on s = t / time_scale. The default,
``time_scale=1.0``, applies it to raw seconds, as the reference implementation does. Measured on the
vendored RAIL participant 1 data (first 5 demos, linear resampling onto 100 points, the per-time demo mean
and covariance standing in for GMR), raw seconds give a variability of 0.79 / 0.54 / 0.27 / 0.37 m for
reaching / pushing / writing / pressing, the magnitudes of the paper's KMP column (1.07 / 0.65 / 0.20 /
0.41), while a phase on [0, 1] gives 0.43 / 0.21 / 0.03 / 0.12: we keep the reading that reproduces the
paper (with the project's DTW + GMR pipeline, ``robocell bench table1``: 0.64 / 0.51 / 0.21 / 0.37).
Caveat: with raw seconds the correlation length is ~0.22 s, so on a grid coarser than ~0.2 s
(100 points over > 20 s) the mean sags towards zero BETWEEN database points (measured: 1.3 mm at 5 s,
14 mm at 18 s); query on the database grid, or pass ``time_scale=None`` to use the database span
(s = phase on [0, 1], the same smoothness for every duration). The via-point replacement threshold
(0.0005) is applied in the same scaled units as the kernel (seconds by default).

Via-points. :func:`insert_kmp_via_point` is the FAITHFUL reference procedure and the timing baseline: a
via-point replaces the first database point whose scaled time is within 0.0005 of it (else it is
appended), then BOTH matrices are rebuilt from scratch and inverted explicitly. :func:`condition_kmp`
inserts via-points one at a time that way. :func:`condition_kmp_batch` is a faster variant (same
database edits, one rebuild and Cholesky solves at the end); it gives the same result.

Units: times in seconds, positions in metres, covariances in m^2.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from robocell.lfd.checks import checked_array, checked_increasing, checked_positive
from robocell.lfd.errors import ModelError
from robocell.lfd.viapoints import checked_via_points

__all__ = [
    "REPLACE_THRESHOLD",
    "KMPModel",
    "kmp_kernel",
    "fit_kmp",
    "insert_kmp_via_point",
    "condition_kmp",
    "condition_kmp_batch",
    "predict_kmp",
]

#: A via-point replaces a database point closer than this in scaled time (reference implementation).
REPLACE_THRESHOLD = 0.0005


@dataclass(frozen=True, eq=False)
class KMPModel:
    """KMP reference database plus the two inverted matrices of the faithful procedure.

    Attributes
    ----------
    times : (N,) array, seconds
        Database times (grid points, then appended via-points in insertion order).
    means : (N, D) array, metres
    covariances : (N, D, D) array, m^2
    kernel_sigma : float
        Kernel amplitude sigma (k(t, t) = sigma^2), m.
    lengthscale : float
        l in exp(-(s - s')^2 / l), scaled-time units squared.
    lambda_mean, lambda_cov : float
        Regularisers of the mean and the covariance (dimensionless).
    time_scale : float, seconds
        s = t / time_scale.
    mean_inverse : (N D, N D) array
        (K + lambda_mean Sigma)^-1.
    cov_inverse : (N D, N D) array
        (K + lambda_cov Sigma)^-1.
    """

    times: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    kernel_sigma: float
    lengthscale: float
    lambda_mean: float
    lambda_cov: float
    time_scale: float
    mean_inverse: np.ndarray
    cov_inverse: np.ndarray

    @property
    def n_dims(self) -> int:
        return int(self.means.shape[1])

    @property
    def size(self) -> int:
        """N, the database size."""
        return int(self.times.size)


def kmp_kernel(
    times_a: np.ndarray, times_b: np.ndarray, *, kernel_sigma: float, lengthscale: float, time_scale: float
) -> np.ndarray:
    """Scalar KMP kernel sigma^2 exp(-((t - t') / time_scale)^2 / lengthscale).

    Parameters
    ----------
    times_a : (A,) array, seconds
    times_b : (B,) array, seconds

    Returns
    -------
    (A, B) array, m^2 (the D x D block for a pair is this value times I_D).
    """
    scaled = (times_a[:, None] - times_b[None, :]) / time_scale
    return kernel_sigma**2 * np.exp(-(scaled**2) / lengthscale)


def _regularised_gram(model_like: KMPModel, regulariser: float) -> np.ndarray:
    """K + regulariser * blockdiag(Sigma_i), (N D, N D), point-major ordering (i * D + d)."""
    gram = kmp_kernel(
        model_like.times,
        model_like.times,
        kernel_sigma=model_like.kernel_sigma,
        lengthscale=model_like.lengthscale,
        time_scale=model_like.time_scale,
    )
    n_points, n_dims = model_like.means.shape
    matrix = np.kron(gram, np.eye(n_dims))
    blocks = matrix.reshape(n_points, n_dims, n_points, n_dims)
    index = np.arange(n_points)
    blocks[index, :, index, :] += regulariser * model_like.covariances
    return matrix


def _rebuild_inverted(model: KMPModel) -> KMPModel:
    """The faithful step: rebuild both regularised Gram matrices and invert them explicitly."""
    mean_inverse = np.linalg.inv(_regularised_gram(model, model.lambda_mean))
    cov_inverse = np.linalg.inv(_regularised_gram(model, model.lambda_cov))
    if not (np.all(np.isfinite(mean_inverse)) and np.all(np.isfinite(cov_inverse))):
        raise ModelError(
            f"KMP matrices are singular for a database of {model.size} points", field="covariances", value=model.size
        )
    return replace(model, mean_inverse=mean_inverse, cov_inverse=cov_inverse)


def fit_kmp(
    times: np.ndarray,
    means: np.ndarray,
    covariances: np.ndarray,
    *,
    kernel_sigma: float = 0.05,
    lengthscale: float = 0.1,
    lambda_mean: float = 0.1,
    lambda_cov: float = 0.1,
    time_scale: float | None = 1.0,
) -> KMPModel:
    """Build a KMP from a reference trajectory (typically GMR sampled on the time grid).

    Parameters
    ----------
    times : (N,) array, seconds, strictly increasing
    means : (N, D) array, metres
    covariances : (N, D, D) array, m^2, symmetric
    kernel_sigma : float
        Kernel amplitude (paper: 0.05).
    lengthscale : float
        l of exp(-(s - s')^2 / l) (paper: 0.1).
    lambda_mean, lambda_cov : float
        Paper: 0.1 and 0.1.
    time_scale : float or None, seconds
        s = t / time_scale; default 1.0 (raw seconds, the reference implementation); None = the span
        times[-1] - times[0] (a phase on [0, 1]).

    Returns
    -------
    KMPModel with both matrices inverted.
    """
    times = checked_array("times", times, (None,), min_sizes=(2,))
    means = checked_array("means", means, (times.size, None))
    n_dims = means.shape[1]
    covariances = checked_array("covariances", covariances, (times.size, n_dims, n_dims))
    checked_increasing("times", times)
    span = float(times[-1] - times[0])
    model = KMPModel(
        times=times,
        means=means,
        covariances=0.5 * (covariances + covariances.transpose(0, 2, 1)),
        kernel_sigma=checked_positive("kernel_sigma", kernel_sigma),
        lengthscale=checked_positive("lengthscale", lengthscale),
        lambda_mean=checked_positive("lambda_mean", lambda_mean),
        lambda_cov=checked_positive("lambda_cov", lambda_cov),
        time_scale=checked_positive("time_scale", span if time_scale is None else time_scale),
        mean_inverse=np.empty((0, 0)),
        cov_inverse=np.empty((0, 0)),
    )
    return _rebuild_inverted(model)


def _with_via_point(model: KMPModel, time: float, position: np.ndarray, covariance: np.ndarray) -> KMPModel:
    """Database edit of the reference procedure (no rebuild): replace the first point within the threshold
    of ``time`` (scaled units), else append."""
    close = np.flatnonzero(np.abs(model.times - time) / model.time_scale < REPLACE_THRESHOLD)
    if close.size:
        index = int(close[0])
        times = model.times.copy()
        means = model.means.copy()
        covariances = model.covariances.copy()
        times[index] = time
        means[index] = position
        covariances[index] = covariance
    else:
        times = np.append(model.times, time)
        means = np.vstack([model.means, position[None]])
        covariances = np.concatenate([model.covariances, covariance[None]], axis=0)
    return replace(model, times=times, means=means, covariances=covariances)


def insert_kmp_via_point(
    model: KMPModel, time: float, position: np.ndarray, covariance: np.ndarray | None = None
) -> KMPModel:
    """Insert one via-point the faithful way: replace or append, then rebuild and invert both matrices.

    Parameters
    ----------
    model : KMPModel
    time : float, seconds
    position : (D,) array, metres
    covariance : (D, D) array, m^2, optional (default ``DEFAULT_VIA_VARIANCE`` * I)

    Returns
    -------
    New KMPModel (``model`` is unchanged).
    """
    times, positions, covariances = checked_via_points(
        np.atleast_1d(np.asarray(time, dtype=np.float64)),
        np.asarray(position, dtype=np.float64)[None],
        None if covariance is None else np.asarray(covariance, dtype=np.float64)[None],
        n_dims=model.n_dims,
    )
    return _rebuild_inverted(_with_via_point(model, float(times[0]), positions[0], covariances[0]))


def condition_kmp(
    model: KMPModel,
    via_times: np.ndarray,
    via_positions: np.ndarray,
    via_covariances: np.ndarray | None = None,
) -> KMPModel:
    """Insert via-points one at a time with :func:`insert_kmp_via_point` (faithful, O(N^3) per via-point).

    Parameters
    ----------
    via_times : (n,) array, seconds (n = 0 returns ``model``)
    via_positions : (n, D) array, metres
    via_covariances : (n, D, D) array, m^2, optional (default ``DEFAULT_VIA_VARIANCE`` * I each)
    """
    via_times, via_positions, via_covariances = checked_via_points(
        via_times, via_positions, via_covariances, n_dims=model.n_dims
    )
    for time, position, covariance in zip(via_times, via_positions, via_covariances):
        # insert_kmp_via_point without checking each point again.
        model = _rebuild_inverted(_with_via_point(model, float(time), position, covariance))
    return model


def condition_kmp_batch(
    model: KMPModel,
    via_times: np.ndarray,
    via_positions: np.ndarray,
    via_covariances: np.ndarray | None = None,
) -> KMPModel:
    """Faster variant of :func:`condition_kmp`: the same database edits, then a single rebuild.

    The returned model holds the same inverses (computed once, from Cholesky factors), so predictions
    equal those of :func:`condition_kmp` up to round-off. NOT the timing baseline.
    """
    via_times, via_positions, via_covariances = checked_via_points(
        via_times, via_positions, via_covariances, n_dims=model.n_dims
    )
    if via_times.size == 0:
        return model
    for time, position, covariance in zip(via_times, via_positions, via_covariances):
        model = _with_via_point(model, float(time), position, covariance)
    inverses = []
    for regulariser in (model.lambda_mean, model.lambda_cov):
        matrix = _regularised_gram(model, regulariser)
        try:
            inverses.append(cho_solve(cho_factor(matrix), np.eye(matrix.shape[0])))
        except np.linalg.LinAlgError as exc:
            raise ModelError(
                f"KMP matrix is not positive definite for a database of {model.size} points",
                field="covariances",
                value=model.size,
            ) from exc
    return replace(model, mean_inverse=inverses[0], cov_inverse=inverses[1])


def predict_kmp(model: KMPModel, query_times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """KMP mean and covariance at ``query_times``.

    Parameters
    ----------
    model : KMPModel
    query_times : (Q,) array, seconds

    Returns
    -------
    mean : (Q, D) array, metres
    covariance : (Q, D, D) array, m^2, symmetric: (N / lambda_cov)(k(t, t) I - k* A k*^T).
    """
    query_times = checked_array("query_times", query_times, (None,))
    n_points, n_dims = model.means.shape
    cross = kmp_kernel(
        query_times,
        model.times,
        kernel_sigma=model.kernel_sigma,
        lengthscale=model.lengthscale,
        time_scale=model.time_scale,
    )  # (Q, N): the D x D blocks of k* are cross[q, i] * I_D
    weights = (model.mean_inverse @ model.means.reshape(-1)).reshape(n_points, n_dims)
    mean = cross @ weights
    blocks = model.cov_inverse.reshape(n_points, n_dims, n_points, n_dims)
    left = np.tensordot(cross, blocks, axes=([1], [0]))  # (Q, D, N, D)
    explained = np.einsum("qdje,qj->qde", left, cross)
    covariance = (n_points / model.lambda_cov) * (model.kernel_sigma**2 * np.eye(n_dims)[None] - explained)
    covariance = 0.5 * (covariance + covariance.transpose(0, 2, 1))
    return mean, covariance
