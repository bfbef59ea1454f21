"""Shared input checks: arrays of a given shape with finite values and positive numbers, raising InputError that
names the field.

Names across the project: ``checked_<thing>(...)`` validates and returns the value (converted, e.g. to an
array); ``check_<thing>(...)`` validates and returns nothing; a function that reports a finding instead of
raising is named after the finding (cell_sim.executor.path_fault).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.linalg.lapack import dpotrf

from robocell.lfd.errors import InputError, describe


def all_finite(values: np.ndarray) -> bool:
    """Whether every entry of a float array is finite (no overflow warning on large finite values). True when
    empty.

    The two ufuncs are called directly: ``np.isfinite(values).all()`` or ``min()`` and ``max()`` go through
    numpy's Python wrappers, which cost more than the pass itself on the few hundred values of a request.
    """
    return bool(_all_true(_isfinite(values), None))


_isfinite = np.isfinite
_all_true = np.logical_and.reduce


def cholesky_factorable(matrices: np.ndarray) -> bool:
    """Whether every finite (D, D) matrix of ``matrices`` ((D, D) or (n, D, D); its lower triangle, as
    ``np.linalg.eigvalsh`` reads it) has a Cholesky factor in floating point.

    Such a matrix is positive semi-definite far inside the tolerance the project's checks allow: the factorisation
    succeeds only when the least eigenvalue is above about -D (D + 1) eps max |a_ij| (1e-14 of it for D = 16),
    against -1e-12 max(1, max |a_ij|) there. So a check may skip the eigenvalues when this holds (a quarter of
    their cost) and decide by them otherwise, with the same outcome.
    """
    if matrices.ndim == 2:
        return dpotrf(matrices, lower=1)[1] == 0
    try:
        np.linalg.cholesky(matrices)
    except np.linalg.LinAlgError:
        return False
    return True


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
    if not all_finite(array):
        bad = np.argwhere(~np.isfinite(array))[0]
        raise InputError(  # the value is the first offending number, as the message says
            f"{field} must be finite, got {array[tuple(bad)]} at index {tuple(int(i) for i in bad)}",
            field=field,
            value=float(array[tuple(bad)]),
        )
    return array


def checked_positive(field: str, value: object, *, allow_zero: bool = False) -> float:
    """``value`` as a finite float > 0 (>= 0 with ``allow_zero``), or raise InputError naming the field."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = float("nan")
    if not np.isfinite(number) or number < 0.0 or (number == 0.0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise InputError(f"{field} must be a finite number {bound}, got {value!r}", field=field, value=describe(value))
    return number


def checked_increasing(field: str, times: np.ndarray) -> np.ndarray:
    """``times`` (N,) unchanged if strictly increasing, else InputError naming the first offending index."""
    bad = np.flatnonzero(np.diff(times) <= 0.0)
    if bad.size:
        index = int(bad[0]) + 1
        raise InputError(
            f"{field} must increase strictly, got {times[index - 1]} then {times[index]} at index {index}",
            field=field,
            value=float(times[index]),
        )
    return times


def checked_query_times(value: object) -> np.ndarray:
    """Times to evaluate a trajectory at, as a non-empty (N,) float64 array of finite seconds, or InputError."""
    times = np.asarray(value, dtype=float).reshape(-1)
    if times.size == 0 or not all_finite(times):
        raise InputError(
            "query times must be a non-empty array of finite seconds",
            field="query_times",
            value=describe(times.tolist()),
        )
    return times


def _shape_text(shape: Sequence[int | None]) -> str:
    return "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
