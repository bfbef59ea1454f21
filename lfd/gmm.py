"""Gaussian mixture models fitted by EM, with time-bin initialisation, and Gaussian mixture regression.

Joint data rows are ``(t, y_1, ..., y_D)``: column 0 is the input (time, seconds), the rest the outputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robocell.lfd.checks import checked_query_times
from robocell.lfd.errors import DegenerateGMMError, InputError

#: log(2 pi), of every Gaussian log density in lfd.
LOG_2PI = np.log(2.0 * np.pi)


@dataclass(frozen=True)
class GMM:
    """A Gaussian mixture over joint (t, y).

    Attributes
    ----------
    weights : ndarray, shape (K,)
        Mixing proportions pi_k, summing to one.
    means : ndarray, shape (K, 1 + D)
    covariances : ndarray, shape (K, 1 + D, 1 + D)
    """

    weights: np.ndarray
    means: np.ndarray
    covariances: np.ndarray

    @property
    def n_components(self) -> int:
        return self.weights.shape[0]

    @property
    def n_outputs(self) -> int:
        return self.means.shape[1] - 1

    def to_dict(self) -> dict:
        return {
            "weights": self.weights.tolist(),
            "means": self.means.tolist(),
            "covariances": self.covariances.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> GMM:
        return checked_gmm(
            np.asarray(data["weights"], float), np.asarray(data["means"], float), np.asarray(data["covariances"], float)
        )


def checked_gmm(weights, means, covariances) -> GMM:
    """Validate GMM parameters (shapes, finiteness, weights, positive definite covariances)."""
    weights, means, covariances = (np.asarray(a, dtype=float) for a in (weights, means, covariances))
    k = weights.shape[0] if weights.ndim == 1 else -1
    if (
        k < 1
        or means.ndim != 2
        or means.shape[0] != k
        or means.shape[1] < 2
        or covariances.shape != (k, means.shape[1], means.shape[1])
    ):
        raise InputError(
            f"GMM shapes do not fit: weights {weights.shape}, means {means.shape}, covariances {covariances.shape}",
            field="gmm",
            value=[weights.shape, means.shape],
        )
    for name, array in (("weights", weights), ("means", means), ("covariances", covariances)):
        if not np.all(np.isfinite(array)):
            raise InputError(f"GMM {name} contain non-finite values", field=f"gmm.{name}", value=name)
    if np.any(weights <= 0) or abs(weights.sum() - 1.0) > 1e-6:
        raise DegenerateGMMError(
            f"GMM weights must be positive and sum to 1, got {weights.tolist()}",
            field="gmm.weights",
            value=weights.tolist(),
        )
    for i, cov in enumerate(covariances):
        try:
            np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            raise DegenerateGMMError(
                f"GMM component {i} covariance is not positive definite",
                field=f"gmm.covariances[{i}]",
                value=np.linalg.eigvalsh(cov).tolist(),
            ) from None
    return GMM(weights, means, covariances)


def component_log_densities(gmm: GMM, data: np.ndarray) -> np.ndarray:
    """log(pi_k N(x_n | mu_k, S_k)), shape (N, K): all components in batched calls (K small Cholesky factors,
    one triangular inverse each, one batched product; a matmul, which is many times faster here than the
    equivalent einsum)."""
    chol = np.linalg.cholesky(gmm.covariances)  # (K, E, E)
    inverse = np.linalg.inv(chol)
    z = np.matmul(data[None] - gmm.means[:, None, :], inverse.transpose(0, 2, 1))  # (K, N, E): L_k^-1 (x - mu_k)
    log_det = np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
    return np.log(gmm.weights) - log_det - 0.5 * data.shape[1] * LOG_2PI - 0.5 * (z * z).sum(axis=2).T


def _log_normaliser(log_joint: np.ndarray) -> np.ndarray:
    """log sum_k exp(log_joint[:, k]), shape (N,), by a max shift (scipy's logsumexp costs more here)."""
    top = log_joint.max(axis=1)
    return top + np.log(np.exp(log_joint - top[:, None]).sum(axis=1))


def init_time_bins(data: np.ndarray, n_components: int) -> np.ndarray:
    """Hard assignment of rows to ``n_components`` equal bins of the input column, shape (N,) of ints."""
    t = data[:, 0]
    edges = np.linspace(t.min(), t.max(), n_components + 1)
    return np.clip(np.searchsorted(edges, t, side="right") - 1, 0, n_components - 1)


def init_kmeans_pp(data: np.ndarray, n_components: int, rng: np.random.Generator, n_iter: int = 20) -> np.ndarray:
    """Hard assignment by k-means with k-means++ seeding on standardised data, shape (N,) of ints."""
    z = (data - data.mean(0)) / np.maximum(data.std(0), 1e-12)
    centres = [z[rng.integers(len(z))]]
    for _ in range(1, n_components):
        d2 = np.min([np.sum((z - c) ** 2, axis=1) for c in centres], axis=0)
        centres.append(z[rng.choice(len(z), p=d2 / d2.sum())] if d2.sum() > 0 else z[rng.integers(len(z))])
    centres = np.array(centres)
    for _ in range(n_iter):
        labels = np.argmin(((z[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
        centres = np.array([z[labels == k].mean(0) if np.any(labels == k) else centres[k] for k in range(n_components)])
    return labels


def _m_step(data: np.ndarray, resp: np.ndarray, regulariser: np.ndarray) -> GMM:
    counts = resp.sum(axis=0)
    if np.any(counts < 1e-8 * data.shape[0]) or np.any(counts < 1.0):
        k = int(np.argmin(counts))
        raise DegenerateGMMError(
            f"GMM component {k} is empty (responsibility mass {counts[k]:.3g} of "
            f"{data.shape[0]} points); use fewer components",
            field="n_components",
            value=int(resp.shape[1]),
        )
    weights = counts / counts.sum()
    means = (resp.T @ data) / counts[:, None]
    covariances = np.empty((resp.shape[1], data.shape[1], data.shape[1]))
    for k in range(resp.shape[1]):
        diff = data - means[k]
        covariances[k] = (resp[:, k, None] * diff).T @ diff / counts[k] + regulariser
    return GMM(weights, means, covariances)


def fit_gmm(
    data: np.ndarray,
    n_components: int = 4,
    regularisation: float = 1e-4,
    max_iter: int = 200,
    tol: float = 1e-7,
    init: str = "time_bins",
    rng: np.random.Generator | None = None,
) -> GMM:
    """Fit a GMM on joint rows ``(t, y)`` by expectation-maximisation.

    Parameters
    ----------
    data : ndarray, shape (N, 1 + D)
        Column 0 is time in seconds, the others positions in metres.
    n_components : K.
    regularisation : added to each covariance's diagonal as this fraction of the data's per-column variance,
        which keeps the components well conditioned whatever the units.
    max_iter, tol : EM stops when the mean log-likelihood per point improves by less than ``tol``.
    init : "time_bins" (equal bins of the input column, the usual LfD initialisation) or "kmeans++".
    rng : generator for the k-means++ initialisation.

    Raises
    ------
    DegenerateGMMError
        When a component loses all its points or a covariance becomes singular.
    """
    data = np.asarray(data, dtype=float)
    if data.ndim != 2 or data.shape[1] < 2:
        raise InputError(f"GMM data must have shape (N, 1 + D), got {data.shape}", field="data", value=data.shape)
    if not np.all(np.isfinite(data)):
        raise InputError("GMM data contain non-finite values", field="data", value="nan/inf")
    if int(n_components) != n_components or n_components < 1:
        raise InputError(
            f"n_components must be a positive integer, got {n_components!r}", field="n_components", value=n_components
        )
    n_components = int(n_components)
    if data.shape[0] < n_components * data.shape[1]:
        raise DegenerateGMMError(
            f"{data.shape[0]} points are too few for {n_components} components in {data.shape[1]} dimensions",
            field="n_components",
            value=n_components,
        )
    regulariser = np.diag(regularisation * np.var(data, axis=0) + 1e-12)
    if init == "time_bins":
        labels = init_time_bins(data, n_components)
    elif init == "kmeans++":
        labels = init_kmeans_pp(data, n_components, rng if rng is not None else np.random.default_rng(0))
    else:
        raise InputError(f"init must be 'time_bins' or 'kmeans++', got {init!r}", field="init", value=init)
    resp = np.eye(n_components)[labels]
    gmm = _m_step(data, resp, regulariser)
    previous = -np.inf
    for _ in range(max_iter):
        try:
            log_joint = component_log_densities(gmm, data)
        except np.linalg.LinAlgError:
            raise DegenerateGMMError(
                "a GMM covariance became singular during EM", field="n_components", value=n_components
            ) from None
        log_norm = _log_normaliser(log_joint)
        resp = np.exp(log_joint - log_norm[:, None])
        gmm = _m_step(data, resp, regulariser)
        mean_ll = float(log_norm.mean())
        if mean_ll - previous < tol:
            break
        previous = mean_ll
    return checked_gmm(gmm.weights, gmm.means, gmm.covariances)


def gmm_log_likelihood(gmm: GMM, data: np.ndarray) -> float:
    """Mean log-likelihood per row of ``data`` (N, 1 + D)."""
    return float(_log_normaliser(component_log_densities(gmm, np.asarray(data, float))).mean())


def sample_gmm(gmm: GMM, n: int, rng: np.random.Generator) -> np.ndarray:
    """Draw ``n`` joint samples, shape (n, 1 + D)."""
    labels = rng.choice(gmm.n_components, size=n, p=gmm.weights)
    out = np.empty((n, gmm.means.shape[1]))
    for k in range(gmm.n_components):
        idx = np.flatnonzero(labels == k)
        out[idx] = rng.multivariate_normal(gmm.means[k], gmm.covariances[k], size=idx.size)
    return out


@dataclass(frozen=True)
class GMRResult:
    """Gaussian mixture regression at query times.

    Attributes
    ----------
    responsibilities : ndarray, shape (N, K)
        h_k(t), rows sum to one.
    component_means : ndarray, shape (N, K, D)
        m_k(t) = mu_k^y + S_k^yt (S_k^tt)^-1 (t - mu_k^t), metres.
    component_covariances : ndarray, shape (K, D, D)
        C_k = S_k^yy - S_k^yt (S_k^tt)^-1 S_k^ty (independent of t), m^2.
    mean : ndarray, shape (N, D)
        sum_k h_k m_k.
    covariance : ndarray, shape (N, D, D)
        Law of total covariance: sum_k h_k (C_k + m_k m_k^T) - m m^T.
    """

    responsibilities: np.ndarray
    component_means: np.ndarray
    component_covariances: np.ndarray
    mean: np.ndarray
    covariance: np.ndarray


def gmr_responsibilities(gmm: GMM, times: np.ndarray) -> np.ndarray:
    """h_k(t) computed in log space, shape (N, K)."""
    t = np.asarray(times, dtype=float).reshape(-1, 1)
    var_t = gmm.covariances[:, 0, 0]
    log_p = np.log(gmm.weights) - 0.5 * (LOG_2PI + np.log(var_t)) - 0.5 * (t - gmm.means[:, 0]) ** 2 / var_t
    # Plain max-shift normalisation: scipy's logsumexp costs more than the rest on this hot path.
    p = np.exp(log_p - log_p.max(axis=1, keepdims=True))
    return p / p.sum(axis=1, keepdims=True)


def component_means(gmm: GMM, times: np.ndarray) -> np.ndarray:
    """m_k(t) = mu_k^y + S_k^yt (S_k^tt)^-1 (t - mu_k^t) at ``times`` (N,), shape (N, K, D), metres."""
    gain = gmm.covariances[:, 1:, 0] / gmm.covariances[:, 0, 0, None]  # (K, D)
    return gmm.means[None, :, 1:] + gain[None] * (times[:, None, None] - gmm.means[None, :, 0, None])


def gmr_mean(gmm: GMM, times: np.ndarray, responsibilities: np.ndarray | None = None) -> np.ndarray:
    """GMR mean only (no covariance) at ``times`` (N,), shape (N, D), metres; pass the responsibilities
    (N, K) when they are at hand."""
    t = np.asarray(times, dtype=float).reshape(-1)
    h = gmr_responsibilities(gmm, t) if responsibilities is None else responsibilities
    return np.einsum("nk,nkd->nd", h, component_means(gmm, t))


def conditional_covariances(gmm: GMM) -> np.ndarray:
    """C_k = S_k^yy - S_k^yt (S_k^tt)^-1 S_k^ty, shape (K, D, D)."""
    s_yt = gmm.covariances[:, 1:, 0]
    return gmm.covariances[:, 1:, 1:] - np.einsum("ka,kb->kab", s_yt, s_yt) / gmm.covariances[:, 0, 0, None, None]


def gmr(gmm: GMM, times: np.ndarray) -> GMRResult:
    """Condition the joint GMM on time: GMR mean and covariance at ``times`` (N,), vectorised over N (finite
    seconds, else InputError)."""
    t = checked_query_times(times)
    h = gmr_responsibilities(gmm, t)
    comp_means = component_means(gmm, t)
    cond = conditional_covariances(gmm)
    mean = np.einsum("nk,nkd->nd", h, comp_means)
    second = np.einsum("nk,kab->nab", h, cond) + np.einsum("nk,nka,nkb->nab", h, comp_means, comp_means)
    cov = second - np.einsum("na,nb->nab", mean, mean)
    return GMRResult(h, comp_means, cond, mean, 0.5 * (cov + cov.transpose(0, 2, 1)))
