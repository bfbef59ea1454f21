"""Metrics of a reproduced trajectory against its demonstrations (reference.md, "Metrics").

Pure functions over numpy arrays. Positions are in metres, times in seconds; every function states the
units of what it returns. Bad input raises :class:`lfd.errors.InputError` naming the field and the value.

Also home of :func:`checked_array` and :func:`check_via_points`, the input checks the baselines
(``lfd.promp``, ``lfd.kmp``) and the metrics share.
"""
from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from lfd.errors import InputError, ViaPointError, describe

__all__ = [
    "DEFAULT_VIA_VARIANCE",
    "checked_array",
    "check_via_points",
    "rmse",
    "variability",
    "ViaPointMisses",
    "via_point_error",
    "band_deviation",
    "mean_squared_jerk",
    "integrated_squared_jerk",
]


def checked_array(
    field: str,
    value: object,
    shape: Sequence[int | None],
    *,
    min_sizes: Sequence[int] | None = None,
) -> np.ndarray:
    """Convert ``value`` to a finite float64 array of the expected shape, or raise InputError.

    Parameters
    ----------
    field : str
        Name of the argument, used in the error message and in ``InputError.field``.
    value : array_like
        The input.
    shape : sequence of int or None
        Expected shape; ``None`` leaves an axis free. ``len(shape)`` fixes the number of axes.
    min_sizes : sequence of int, optional
        Smallest allowed length of each axis (default 1 on every axis).

    Returns
    -------
    ndarray, float64, of the checked shape.
    """
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{field} must be numeric, got {describe(value)}", field=field, value=describe(value)) from exc
    if array.ndim != len(shape):
        raise InputError(
            f"{field} must have {len(shape)} axes (shape {_shape_text(shape)}), got shape {array.shape}",
            field=field,
            value=describe(value),
        )
    for axis, (expected, actual) in enumerate(zip(shape, array.shape)):
        if expected is not None and actual != expected:
            raise InputError(
                f"{field} must have shape {_shape_text(shape)}, got {array.shape} (axis {axis})",
                field=field,
                value=describe(value),
            )
    sizes = min_sizes if min_sizes is not None else [1] * len(shape)
    for axis, (smallest, actual) in enumerate(zip(sizes, array.shape)):
        if actual < smallest:
            raise InputError(
                f"{field} needs at least {smallest} entries on axis {axis}, got shape {array.shape}",
                field=field,
                value=describe(value),
            )
    if not np.all(np.isfinite(array)):
        bad = np.argwhere(~np.isfinite(array))[0]
        raise InputError(
            f"{field} must be finite, got {array[tuple(bad)]} at index {tuple(int(i) for i in bad)}",
            field=field,
            value=describe(value),
        )
    return array


#: Default via-point observation variance of the baselines, m^2 (1 mm standard deviation).
DEFAULT_VIA_VARIANCE = 1e-6


def check_via_points(
    via_times: np.ndarray,
    via_positions: np.ndarray,
    via_covariances: np.ndarray | None,
    n_dims: int,
    default_variance: float = DEFAULT_VIA_VARIANCE,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validate via-points; return times (n,), positions (n, D), covariances (n, D, D).

    Raises ViaPointError for bad shapes, non-finite values, duplicate times, or covariances that are not
    symmetric positive semi-definite. ``None`` covariances become ``default_variance`` * I.
    """
    try:
        via_times = checked_array("via_times", via_times, (None,), min_sizes=(0,))
        via_positions = checked_array("via_positions", via_positions, (via_times.size, n_dims), min_sizes=(0, 1))
        if via_covariances is None:
            via_covariances = np.broadcast_to(default_variance * np.eye(n_dims), (via_times.size, n_dims, n_dims)).copy()
        else:
            via_covariances = checked_array(
                "via_covariances", via_covariances, (via_times.size, n_dims, n_dims), min_sizes=(0, 1, 1)
            )
    except InputError as exc:
        raise ViaPointError(exc.message, field=exc.field, value=exc.value) from exc
    order = np.sort(via_times)
    if via_times.size > 1 and np.any(np.diff(order) == 0.0):
        duplicate = float(order[np.argmax(np.diff(order) == 0.0)])
        raise ViaPointError(f"two via-points share the time {duplicate} s", field="via_times", value=duplicate)
    for index, covariance in enumerate(via_covariances):
        scale = max(1.0, float(np.max(np.abs(covariance))))
        if not np.allclose(covariance, covariance.T, rtol=0.0, atol=1e-12 * scale):
            raise ViaPointError(
                f"via_covariances[{index}] is not symmetric", field="via_covariances", value=describe(covariance.tolist())
            )
        smallest = float(np.linalg.eigvalsh(covariance)[0])
        if smallest < -1e-12 * scale:
            raise ViaPointError(
                f"via_covariances[{index}] is not positive semi-definite (eigenvalue {smallest})",
                field="via_covariances",
                value=smallest,
            )
    return via_times, via_positions, via_covariances


def _shape_text(shape: Sequence[int | None]) -> str:
    return "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"


def _checked_positive(field: str, value: float) -> float:
    number = float(value)
    if not np.isfinite(number) or number <= 0.0:
        raise InputError(f"{field} must be a finite positive number, got {value!r}", field=field, value=describe(value))
    return number


def rmse(demos: np.ndarray, reproduction: np.ndarray) -> float:
    """Root-mean-square error of a reproduction against M aligned demos (paper eq. 9, reference.md reading).

    RMSE = sqrt( (1/M) * sum_m sum_i || y_m(t_i) - y_repro(t_i) ||^2 ): the squared errors are summed over
    the N time points and the D dimensions and averaged over the demos only.

    Parameters
    ----------
    demos : (M, N, D) array, metres
        Demonstrations aligned on the reproduction's time grid.
    reproduction : (N, D) array, metres

    Returns
    -------
    float, metres.
    """
    demos = checked_array("demos", demos, (None, None, None))
    n_points, n_dims = demos.shape[1:]
    reproduction = checked_array("reproduction", reproduction, (n_points, n_dims))
    squared = np.sum((demos - reproduction[None]) ** 2)
    return float(np.sqrt(squared / demos.shape[0]))


def variability(covariance: np.ndarray) -> float:
    """Mean predictive standard deviation (paper eq. 10): V = (1/N) sum_i sqrt(trace Sigma_i).

    Parameters
    ----------
    covariance : (N, D, D) array, m^2
        Positional predictive covariance at each time (pass only the positional block if the model
        has more outputs).

    Returns
    -------
    float, metres.
    """
    covariance = checked_array("covariance", covariance, (None, None, None))
    if covariance.shape[1] != covariance.shape[2]:
        raise InputError(
            f"covariance must be (N, D, D), got shape {covariance.shape}", field="covariance", value=covariance.shape
        )
    traces = np.trace(covariance, axis1=1, axis2=2)
    # Round-off may leave a trace a hair below zero; a clearly negative one is a bad covariance.
    tolerance = 1e-12 * max(1.0, float(np.max(np.abs(traces))))
    if np.any(traces < -tolerance):
        index = int(np.argmin(traces))
        raise InputError(
            f"covariance has a negative trace {traces[index]} at index {index}",
            field="covariance",
            value=float(traces[index]),
        )
    return float(np.mean(np.sqrt(np.maximum(traces, 0.0))))


class ViaPointMisses(NamedTuple):
    """Euclidean distance between via-points and the reproduction at the via times, metres."""

    max: float
    mean: float


def via_point_error(via_positions: np.ndarray, reproduction_at_via: np.ndarray) -> ViaPointMisses:
    """How far the reproduction passes from each via-point.

    Evaluate the method's mean exactly at the via times (not on a grid and interpolated), then pass it here.

    Parameters
    ----------
    via_positions : (n, D) array, metres
    reproduction_at_via : (n, D) array, metres
        The reproduction's mean at the via times.

    Returns
    -------
    ViaPointMisses(max, mean), metres.
    """
    via_positions = checked_array("via_positions", via_positions, (None, None))
    reproduction_at_via = checked_array("reproduction_at_via", reproduction_at_via, via_positions.shape)
    distances = np.linalg.norm(reproduction_at_via - via_positions, axis=1)
    return ViaPointMisses(max=float(np.max(distances)), mean=float(np.mean(distances)))


def band_deviation(demos: np.ndarray, reproduction: np.ndarray) -> float:
    """Largest distance by which the reproduction leaves the demos' per-time band.

    Per time i and dimension d the band is [min_m y_m(t_i)_d, max_m y_m(t_i)_d]; the excess is the
    distance to the band (0 inside it). Returns max_i || excess_i || (Euclidean over dimensions).

    Parameters
    ----------
    demos : (M, N, D) array, metres
        Aligned on the reproduction's time grid.
    reproduction : (N, D) array, metres

    Returns
    -------
    float, metres (0 when the reproduction stays inside the band everywhere).
    """
    demos = checked_array("demos", demos, (None, None, None))
    reproduction = checked_array("reproduction", reproduction, demos.shape[1:])
    lower = demos.min(axis=0)
    upper = demos.max(axis=0)
    excess = np.maximum(lower - reproduction, 0.0) + np.maximum(reproduction - upper, 0.0)
    return float(np.max(np.linalg.norm(excess, axis=1)))


def _third_differences(positions: np.ndarray, dt: float) -> np.ndarray:
    positions = checked_array("positions", positions, (None, None), min_sizes=(4, 1))
    dt = _checked_positive("dt", dt)
    # Forward third difference: exact for cubic polynomials on a uniform grid.
    return np.diff(positions, n=3, axis=0) / dt**3


def mean_squared_jerk(positions: np.ndarray, dt: float) -> float:
    """Mean over time of the squared jerk norm, by third finite differences on a uniform grid.

    Parameters
    ----------
    positions : (N, D) array, metres, N >= 4
        Trajectory sampled every ``dt`` seconds.
    dt : float, seconds

    Returns
    -------
    float, m^2/s^6: mean_i || d^3 y / dt^3 (t_i) ||^2 over the N - 3 difference points.
    """
    jerk = _third_differences(positions, dt)
    return float(np.mean(np.sum(jerk**2, axis=1)))


def integrated_squared_jerk(positions: np.ndarray, dt: float) -> float:
    """Time integral of the squared jerk norm (rectangle rule over the N - 3 difference points).

    Parameters
    ----------
    positions : (N, D) array, metres, N >= 4
    dt : float, seconds

    Returns
    -------
    float, m^2/s^5: sum_i || d^3 y / dt^3 (t_i) ||^2 * dt.
    """
    jerk = _third_differences(positions, dt)
    return float(np.sum(jerk**2) * float(dt))
