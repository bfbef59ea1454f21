"""ProMP baseline (Paraschos et al., NIPS 2013) with via-points (settings in docs/method.md).

Model: per output dimension d, y_d(t) = phi(z)^T w_d + eps with phase z = t / duration, B normalised
Gaussian basis functions over z in [0, 1] and eps ~ N(0, noise). The weights of all dimensions are
stacked dimension-major, w = [w_0 (B), w_1 (B), ...] (D*B,), and follow N(weight_mean, weight_cov).

Conventions chosen here (the paper leaves them loose):

- ``width`` is the standard deviation of each basis function in phase units:
  b_j(z) = exp(-(z - c_j)^2 / (2 width^2)), c_j evenly spaced on [0, 1], then normalised so that the B
  values sum to 1 at every z. The paper's "sigma = 0.05" is read as in promplib (whose utilities the
  paper says it used), where sigma is the standard deviation.
- Weights are fitted per demo by ridge regression, w = (Phi^T Phi + ridge I)^-1 Phi^T y (``ridge`` is
  dimensionless: the basis values are in [0, 1]).
- The weight covariance is the unbiased sample covariance over demos plus ``cov_regulariser`` times its
  mean diagonal on the diagonal: with 5 demos and 35 weights a dimension it has rank at most 4, and exact
  conditioning on it reaches via-points only through near-empty directions (and with 10 weights a
  dimension, unregularised noise-free conditioning diverges: misses of 1e9 m).
  The default 1e-3 was measured on the vendored RAIL participant 1 data (5 demos, 100 points, 42
  via-points offset 3.5 cm): misses <= 1.6 mm, variability changed by <= 6 % (1e-4: misses up to 7.7 mm;
  1e-2: misses <= 0.5 mm but writing's variability +37 %).
- Via-points condition the weight distribution with an explicit observation covariance per via-point
  (default ``lfd.viapoints.DEFAULT_VIA_VARIANCE`` * I, m^2), in Joseph form so the posterior stays symmetric PSD, and
  the result is checked for finiteness.
- :func:`predict_promp` returns the covariance of the trajectory distribution Phi Sigma_w Phi^T, WITHOUT
  the observation noise unless ``include_noise=True`` (then + noise * I).

Units: times in seconds, positions in metres, ``noise`` and covariances in m^2.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from robocell.lfd.checks import checked_array, checked_increasing, checked_positive
from robocell.lfd.errors import DemonstrationError, InputError, ModelError, describe
from robocell.lfd.viapoints import block_diagonal, checked_via_points

__all__ = [
    "ProMPModel",
    "promp_basis",
    "fit_promp",
    "predict_promp",
    "condition_promp",
]


@dataclass(frozen=True, eq=False)
class ProMPModel:
    """A ProMP: Gaussian weight distribution plus the basis that maps weights to trajectories.

    Attributes
    ----------
    weight_mean : (D*B,) array, metres (dimension-major stacking)
    weight_cov : (D*B, D*B) array, m^2
    n_basis : int
        B, basis functions per output dimension.
    n_dims : int
        D, output dimensions.
    width : float
        Standard deviation of each basis function, phase units.
    duration : float, seconds
        Phase z = t / duration.
    noise : float, m^2
        Observation noise variance of the model.
    """

    weight_mean: np.ndarray
    weight_cov: np.ndarray
    n_basis: int
    n_dims: int
    width: float
    duration: float
    noise: float

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types only."""
        return {
            "weight_mean": self.weight_mean.tolist(),
            "weight_cov": self.weight_cov.tolist(),
            "n_basis": int(self.n_basis),
            "n_dims": int(self.n_dims),
            "width": float(self.width),
            "duration": float(self.duration),
            "noise": float(self.noise),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ProMPModel:
        """Inverse of :meth:`to_dict`; raises InputError on a missing or malformed field."""
        missing = [
            key
            for key in ("weight_mean", "weight_cov", "n_basis", "n_dims", "width", "duration", "noise")
            if key not in data
        ]
        if missing:
            raise InputError(f"ProMP record lacks field {missing[0]!r}", field=missing[0], value=None)
        n_basis = _positive_int("n_basis", data["n_basis"])
        n_dims = _positive_int("n_dims", data["n_dims"])
        size = n_basis * n_dims
        weight_mean = checked_array("weight_mean", data["weight_mean"], (size,))
        weight_cov = checked_array("weight_cov", data["weight_cov"], (size, size))
        return cls(
            weight_mean=weight_mean,
            weight_cov=weight_cov,
            n_basis=n_basis,
            n_dims=n_dims,
            width=checked_positive("width", data["width"]),
            duration=checked_positive("duration", data["duration"]),
            noise=checked_positive("noise", data["noise"], allow_zero=True),
        )


def _positive_int(field: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InputError(f"{field} must be a positive integer, got {value!r}", field=field, value=describe(value))
    return int(value)


def promp_basis(phase: np.ndarray, n_basis: int, width: float) -> np.ndarray:
    """Normalised Gaussian basis functions.

    Parameters
    ----------
    phase : (N,) array, dimensionless (0..1 over the movement; values outside extrapolate)
    n_basis : int, B >= 1
    width : float
        Standard deviation of each Gaussian, phase units.

    Returns
    -------
    (N, B) array; each row sums to 1.
    """
    phase = checked_array("phase", phase, (None,))
    n_basis = _positive_int("n_basis", n_basis)
    width = checked_positive("width", width)
    centres = np.linspace(0.0, 1.0, n_basis)
    exponent = -0.5 * ((phase[:, None] - centres[None, :]) / width) ** 2
    # Normalise in log space so far-out phases do not underflow to 0/0.
    exponent -= exponent.max(axis=1, keepdims=True)
    values = np.exp(exponent)
    return values / values.sum(axis=1, keepdims=True)


def _phase(model: ProMPModel, times: np.ndarray) -> np.ndarray:
    return times / model.duration


def fit_promp(
    times: np.ndarray,
    demos: np.ndarray,
    *,
    n_basis: int = 35,
    width: float = 0.05,
    noise: float = 0.01,
    ridge: float = 1e-6,
    cov_regulariser: float = 1e-3,
    duration: float | None = None,
) -> ProMPModel:
    """Fit a ProMP to demonstrations aligned on one time grid.

    Parameters
    ----------
    times : (N,) array, seconds
        Common time grid of the demos, inside [0, duration].
    demos : (M, N, D) array, metres, M >= 2
    n_basis : int
        Basis functions per dimension (paper: 35).
    width : float
        Basis standard deviation in phase units (paper: 0.05).
    noise : float, m^2
        Observation noise variance of the model (paper: 0.01); used by ``predict_promp(include_noise=True)``.
    ridge : float
        Ridge term added to Phi^T Phi (dimensionless).
    cov_regulariser : float
        Relative diagonal regulariser: weight_cov = S + cov_regulariser * mean(diag S) * I.
    duration : float, optional, seconds
        Phase z = t / duration; default ``times[-1]``.

    Returns
    -------
    ProMPModel
    """
    times = checked_array("times", times, (None,), min_sizes=(2,))
    demos = checked_array("demos", demos, (None, times.size, None))
    if demos.shape[0] < 2:
        raise DemonstrationError(
            f"ProMP needs at least 2 demos to estimate a weight covariance, got {demos.shape[0]}",
            field="demos",
            value=demos.shape[0],
        )
    checked_increasing("times", times)
    duration = checked_positive("duration", times[-1] if duration is None else duration)
    ridge = checked_positive("ridge", ridge, allow_zero=True)
    cov_regulariser = checked_positive("cov_regulariser", cov_regulariser, allow_zero=True)
    noise = checked_positive("noise", noise, allow_zero=True)
    n_demos, _, n_dims = demos.shape

    basis = promp_basis(times / duration, n_basis, width)  # (N, B)
    gram = basis.T @ basis + ridge * np.eye(n_basis)
    # One solve for every demo and dimension: right-hand sides Phi^T y_{m,d}.
    rhs = np.einsum("nb,mnd->bmd", basis, demos).reshape(n_basis, n_demos * n_dims)
    try:
        factor = cho_factor(gram)
    except np.linalg.LinAlgError as exc:
        raise ModelError(
            f"ProMP basis Gram matrix is singular (n_basis={n_basis}, width={width}, {times.size} samples); "
            "raise ridge",
            field="ridge",
            value=ridge,
        ) from exc
    weights = cho_solve(factor, rhs).reshape(n_basis, n_demos, n_dims)
    weights = weights.transpose(1, 2, 0).reshape(n_demos, n_dims * n_basis)  # dimension-major per demo

    weight_mean = weights.mean(axis=0)
    sample_cov = np.cov(weights, rowvar=False, ddof=1)
    scale = max(float(np.mean(np.diag(sample_cov))), 1e-12)
    weight_cov = sample_cov + cov_regulariser * scale * np.eye(sample_cov.shape[0])
    return ProMPModel(
        weight_mean=weight_mean,
        weight_cov=0.5 * (weight_cov + weight_cov.T),
        n_basis=int(n_basis),
        n_dims=int(n_dims),
        width=float(width),
        duration=duration,
        noise=noise,
    )


def predict_promp(
    model: ProMPModel, times: np.ndarray, *, include_noise: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance of the ProMP trajectory distribution at ``times``.

    Parameters
    ----------
    model : ProMPModel
    times : (N,) array, seconds
    include_noise : bool
        Add the observation noise ``model.noise`` * I to each covariance (default: no).

    Returns
    -------
    mean : (N, D) array, metres
    covariance : (N, D, D) array, m^2; Phi Sigma_w Phi^T per time (cross-dimension blocks included).
    """
    times = checked_array("times", times, (None,))
    basis = promp_basis(_phase(model, times), model.n_basis, model.width)  # (N, B)
    n_dims, n_basis = model.n_dims, model.n_basis
    mean = basis @ model.weight_mean.reshape(n_dims, n_basis).T
    blocks = model.weight_cov.reshape(n_dims, n_basis, n_dims, n_basis)
    # Two contractions instead of one four-operand einsum (which loops over all five indices at once).
    per_time = np.tensordot(basis, blocks, axes=([1], [3]))  # (N, D, B, D): sum_c basis[n, c] W[d, b, e, c]
    covariance = np.einsum("nb,ndbe->nde", basis, per_time)
    covariance = 0.5 * (covariance + covariance.transpose(0, 2, 1))
    if include_noise:
        covariance = covariance + model.noise * np.eye(n_dims)[None]
    return mean, covariance


def _observation_matrix(model: ProMPModel, via_times: np.ndarray) -> np.ndarray:
    """(n*D, D*B) matrix mapping stacked weights to the via-point observations (via-major, then dim)."""
    basis = promp_basis(_phase(model, via_times), model.n_basis, model.width)  # (n, B)
    eye = np.eye(model.n_dims)
    # Row (j, d) holds basis[j] in weight block d.
    return np.einsum("jb,de->jdeb", basis, eye).reshape(via_times.size * model.n_dims, model.n_dims * model.n_basis)


def condition_promp(
    model: ProMPModel,
    via_times: np.ndarray,
    via_positions: np.ndarray,
    via_covariances: np.ndarray | None = None,
) -> ProMPModel:
    """Condition the weight distribution on via-points observed with noise; returns a new model.

    p(w | v) for v_j = Psi(t_j) w + e_j, e_j ~ N(0, via_covariances[j]):
    mean' = mean + G (v - Psi mean), cov' = (I - G Psi) cov (I - G Psi)^T + G R G^T,
    G = cov Psi^T (Psi cov Psi^T + R)^-1 (Joseph form: symmetric PSD by construction).

    Parameters
    ----------
    model : ProMPModel
    via_times : (n,) array, seconds (n = 0 returns ``model`` unchanged)
    via_positions : (n, D) array, metres
    via_covariances : (n, D, D) array, m^2, optional
        Default ``DEFAULT_VIA_VARIANCE`` * I for each via-point.

    Returns
    -------
    ProMPModel with the posterior weight distribution.

    Raises
    ------
    ViaPointError on malformed via-points; ModelError if the solve fails or gives non-finite values.
    """
    via_times, via_positions, via_covariances = checked_via_points(
        via_times, via_positions, via_covariances, n_dims=model.n_dims
    )
    if via_times.size == 0:
        return model
    psi = _observation_matrix(model, via_times)  # (n*D, P)
    noise = block_diagonal(via_covariances)
    cov_psi_t = model.weight_cov @ psi.T  # (P, n*D)
    innovation_cov = psi @ cov_psi_t + noise
    try:
        factor = cho_factor(0.5 * (innovation_cov + innovation_cov.T))
    except np.linalg.LinAlgError as exc:
        raise ModelError(
            "ProMP via-point innovation covariance is singular; give the via-points a positive covariance",
            field="via_covariances",
            value=describe(np.diag(noise).tolist()),
        ) from exc
    gain = cho_solve(factor, cov_psi_t.T).T  # (P, n*D)
    residual = via_positions.reshape(-1) - psi @ model.weight_mean
    mean = model.weight_mean + gain @ residual
    reduction = np.eye(psi.shape[1]) - gain @ psi
    cov = reduction @ model.weight_cov @ reduction.T + gain @ noise @ gain.T
    cov = 0.5 * (cov + cov.T)
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
        raise ModelError(
            "ProMP conditioning produced non-finite weights",
            field="via_positions",
            value=describe(via_positions.tolist()),
        )
    return ProMPModel(
        weight_mean=mean,
        weight_cov=cov,
        n_basis=model.n_basis,
        n_dims=model.n_dims,
        width=model.width,
        duration=model.duration,
        noise=model.noise,
    )
