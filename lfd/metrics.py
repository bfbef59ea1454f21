"""Metrics of a reproduced trajectory against its demonstrations (docs/method.md, "Metrics").

Pure functions over numpy arrays. Positions are in metres, times in seconds; every function states the
units of what it returns. Bad input raises :class:`lfd.errors.InputError` naming the field and the value.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from robocell.lfd.checks import checked_array, checked_positive
from robocell.lfd.errors import InputError

__all__ = [
    "rmse",
    "variability",
    "ViaPointMisses",
    "via_point_error",
    "band_deviation",
    "mean_squared_jerk",
    "integrated_squared_jerk",
]


def rmse(demos: np.ndarray, reproduction: np.ndarray) -> float:
    """Root-mean-square error of a reproduction against M aligned demos (paper eq. 9).

    RMSE = sqrt( (1/M) * sum_m sum_i || y_m(t_i) - y_repro(t_i) ||^2 ): the squared errors are summed over
    the N time points and the D dimensions and averaged over the demos only (the reading of eq. 9 that
    reproduces the paper's magnitudes).

    Parameters
    ----------
    demos : (M, N, D) array, metres
        Demonstrations aligned on the reproduction's time grid.
    reproduction : (N, D) array, metres

    Returns
    -------
    float, metres times sqrt(N): a sum over the grid, not a per-point distance (it grows with the grid as
    sqrt(N); the paper's Table 1 is in these units; ``robocell bench adapt``'s error is the per-point
    root mean square, in cm).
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
    dt = checked_positive("dt", dt)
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
