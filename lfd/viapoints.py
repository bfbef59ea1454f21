"""Via-points: the one validation every method shares.

A via-point is a time t (s), a position v (D,) in metres and a covariance S (D, D) in m^2 that says how
tightly the trajectory must pass through v.
"""

from __future__ import annotations

import functools

import numpy as np

from robocell.lfd.checks import all_finite, checked_array, cholesky_factorable
from robocell.lfd.errors import InputError, ViaPointError, describe

# Via-point variance when a caller gives none: 1e-6 m^2, a 1 mm standard deviation.
DEFAULT_VIA_VARIANCE = 1e-6
# Via-points may lie this fraction of the model's duration outside its time range; farther is an error.
TIME_RANGE_TOLERANCE = 0.05


def checked_via_points(
    via_times,
    via_positions,
    via_covariances=None,
    *,
    n_dims: int,
    time_range: tuple[float, float] | None = None,
    require: bool = False,
    default_variance: float = DEFAULT_VIA_VARIANCE,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate via-points and return times (n,), positions (n, D) and covariances (n, D, D).

    Parameters
    ----------
    via_covariances : None (``default_variance`` I each), a scalar variance, (n,) variances, (n, D) diagonal
        variances or (n, D, D) full covariances, m^2; each must be symmetric positive semi-definite.
    n_dims : D.
    time_range : (start, end) seconds of the model; times farther than TIME_RANGE_TOLERANCE x its length
        outside it are rejected.
    require : reject an empty list.

    Raises
    ------
    ViaPointError naming the offending via-point, its field and its value.
    """
    try:
        times = checked_array("via_points.t", via_times, (None,), min_sizes=(0,))
        positions = np.asarray(via_positions, dtype=float)
        if positions.size == 0 and times.size == 0:
            positions = positions.reshape(0, n_dims)
        positions = checked_array("via_points.position", positions, (times.size, n_dims), min_sizes=(0, 1))
    except InputError as exc:
        raise ViaPointError(exc.message, field=exc.field, value=exc.value) from None
    n = times.size
    if require and n == 0:
        raise ViaPointError("at least one via-point is required, got an empty list", field="via_points", value=[])
    if time_range is not None and n:
        start, end = time_range
        margin = TIME_RANGE_TOLERANCE * (end - start)
        # Two reductions (this runs on every recovery request); which via-point only when one is outside.
        if np.minimum.reduce(times) < start - margin or np.maximum.reduce(times) > end + margin:
            j = int(np.flatnonzero((times < start - margin) | (times > end + margin))[0])
            raise ViaPointError(
                f"via-point {j} at t = {float(times[j])!r} s is outside the model's time range "
                f"[{start:.6g}, {end:.6g}] s (tolerance {margin:.3g} s)",
                field=f"via_points[{j}].t",
                value=float(times[j]),
            )
    scale = 1.0 if time_range is None else max(1.0, time_range[1] - time_range[0])
    tolerance = 1e-9 * scale
    # Times given in increasing order (the usual case) need no sort: their gaps are the sorted times' gaps.
    if n > 1 and not np.logical_and.reduce(times[1:] - times[:-1] > tolerance):
        ordered = np.sort(times)
        if np.logical_or.reduce(ordered[1:] - ordered[:-1] <= tolerance):  # which pair only when there is one
            order = np.argsort(times, kind="stable")
            first = int(np.flatnonzero(np.diff(times[order]) <= tolerance)[0])
            a, b = sorted((int(order[first]), int(order[first + 1])))
            raise ViaPointError(
                f"via-points {a} and {b} are at the same time t = {float(times[a])!r} s",
                field=f"via_points[{b}].t",
                value=float(times[b]),
            )
    return times, positions, via_covariance_blocks(via_covariances, n, n_dims, default_variance)


def block_diagonal(blocks: np.ndarray) -> np.ndarray:
    """The (n D, n D) block-diagonal matrix of (n, D, D) blocks (via-point-major, then dimension)."""
    n, d, _ = blocks.shape
    out = np.zeros((n, d, n, d))
    index = np.arange(n)
    out[index, :, index, :] = blocks
    return out.reshape(n * d, n * d)


def via_covariance_blocks(covariances, n: int, n_dims: int, default_variance: float = DEFAULT_VIA_VARIANCE):
    """Expand any accepted covariance form to (n, D, D) blocks and check each is symmetric PSD."""
    if covariances is None:
        return _default_block(n_dims, default_variance)[None].repeat(n, axis=0)
    eye = np.eye(n_dims)
    try:
        cov = np.asarray(covariances, dtype=float)
    except (TypeError, ValueError):
        raise ViaPointError(
            f"via-point covariances must be numeric, got {describe(covariances)}",
            field="via_points.covariance",
            value=describe(covariances),
        ) from None
    if cov.ndim == 0:
        cov = np.broadcast_to(cov * eye, (n, n_dims, n_dims))
    elif cov.shape == (n,):
        cov = cov[:, None, None] * eye
    elif cov.shape == (n, n_dims):
        cov = cov[:, :, None] * eye
    if cov.shape != (n, n_dims, n_dims):
        raise ViaPointError(
            f"via-point covariances must have shape ({n}, {n_dims}, {n_dims}) (or ({n}, {n_dims}), "
            f"({n},), a scalar), got {np.shape(covariances)}",
            field="via_points.covariance",
            value=list(np.shape(covariances)),
        )
    cov = np.array(cov)
    if n == 0:
        return cov
    # Vectorised over the via-points: this runs on every recovery request. The usual case first, in fewer
    # passes: every block finite, symmetric and Cholesky-factorable (then positive semi-definite, lfd.checks).
    if all_finite(cov):
        scale = np.maximum(1.0, np.maximum.reduce(np.abs(cov), axis=(1, 2)))
        asymmetry = np.maximum.reduce(np.abs(cov - cov.transpose(0, 2, 1)), axis=(1, 2))
        if np.logical_and.reduce(asymmetry <= 1e-12 * scale) and cholesky_factorable(cov):
            return cov
    # Otherwise the full check: semi-definite blocks pass it too, and it names the first bad one.
    finite = np.isfinite(cov).all(axis=(1, 2))
    scale = np.maximum(1.0, np.abs(np.where(np.isfinite(cov), cov, 0.0)).max(axis=(1, 2)))
    symmetric = np.abs(cov - cov.transpose(0, 2, 1)).max(axis=(1, 2), initial=0.0) <= 1e-12 * scale
    smallest = np.full(n, -np.inf)
    ok = finite & symmetric
    if ok.any():
        smallest[ok] = np.linalg.eigvalsh(cov[ok])[:, 0]
    bad = np.flatnonzero(~ok | (smallest < -1e-12 * scale))
    if bad.size:
        j = int(bad[0])
        raise ViaPointError(
            f"via-point {j} covariance must be finite, symmetric and positive semi-definite, "
            f"got {describe(cov[j].tolist())}",
            field=f"via_points[{j}].covariance",
            value=cov[j].tolist(),
        )
    return cov


@functools.lru_cache(maxsize=16)
def _default_block(n_dims: int, variance: float) -> np.ndarray:
    """variance I (D, D), read-only: the covariance of every via-point given none (built once per D)."""
    block = variance * np.eye(n_dims)
    block.flags.writeable = False
    return block
