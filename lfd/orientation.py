"""Orientations as unit quaternions (x, y, z, w) and their tangent space at a reference orientation.

A skill learns orientations in the tangent space of SO(3) at one reference orientation q0: an orientation
q maps to the rotation vector r = log_q0(q) = Log(q0^-1 q) (3,) in radians, whose norm is the geodesic
angle between q0 and q, and back with q = exp_q0(r) = q0 Exp(r). Rotations are scipy's
(``scipy.spatial.transform.Rotation``); this module adds the checks, sign continuity, the reference
(mean) orientation and the Jacobian that moves a covariance between tangent spaces.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from robocell.lfd.errors import InputError, describe

#: A quaternion is accepted as unit when its norm is within this of 1 (then normalised).
UNIT_TOLERANCE = 1e-3


def checked_quaternions(field: str, value, n: int | None = None) -> np.ndarray:
    """``value`` as an (N, 4) array of unit quaternions (x, y, z, w), normalised, or InputError.

    Parameters
    ----------
    field : name used in the error (``field[i]`` for a bad row).
    value : (N, 4) or (4,) array_like.
    n : required N, if any.
    """
    try:
        q = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(
            f"{field} must be numeric, got {describe(value)}", field=field, value=describe(value)
        ) from None
    if q.ndim == 1:
        q = q[None, :]
    if q.ndim != 2 or q.shape[1] != 4 or (n is not None and q.shape[0] != n):
        expected = f"({'N' if n is None else n}, 4)"
        raise InputError(
            f"{field} must have shape {expected} (quaternions x, y, z, w), got {q.shape}", field=field, value=q.shape
        )
    bad = np.flatnonzero(~np.isfinite(q).all(axis=1))
    if bad.size:
        i = int(bad[0])
        raise InputError(f"{field}[{i}] is not finite: {q[i].tolist()}", field=f"{field}[{i}]", value=q[i].tolist())
    norms = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norms - 1.0) > UNIT_TOLERANCE)
    if bad.size:
        i = int(bad[0])
        raise InputError(
            f"{field}[{i}] is not a unit quaternion: {q[i].tolist()} has norm {norms[i]:.6g} "
            f"(allowed 1 +- {UNIT_TOLERANCE:g})",
            field=f"{field}[{i}]",
            value=q[i].tolist(),
        )
    return q / norms[:, None]


def continuous(quaternions: np.ndarray) -> np.ndarray:
    """The same orientations (N, 4) with signs flipped so that consecutive quaternions have a dot product >= 0.

    q and -q are one rotation; the flips a recording makes (at w = 0 crossings, say) would otherwise be
    jumps of 2 pi in any average or interpolation of the raw numbers.
    """
    q = np.array(quaternions, dtype=float)
    if q.shape[0] < 2:
        return q
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    sign = np.concatenate([[1.0], np.cumprod(np.where(dots < 0.0, -1.0, 1.0))])
    return q * sign[:, None]


def mean_orientation(quaternions: np.ndarray) -> np.ndarray:
    """The (4,) mean of unit quaternions (N, 4), insensitive to their signs (Markley et al.'s eigenvector
    mean, which scipy's Rotation.mean computes); returned with w >= 0."""
    mean = Rotation.from_quat(np.asarray(quaternions, dtype=float).reshape(-1, 4)).mean().as_quat()
    return mean if mean[3] >= 0 else -mean


def log_map(quaternions: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Tangent vectors r = Log(q0^-1 q) (N, 3) rad of orientations (N, 4) at the reference q0 (4,).

    ``|r|`` is the geodesic angle from q0 (at most pi); the sign of each quaternion does not matter.
    """
    relative = Rotation.from_quat(reference).inv() * Rotation.from_quat(np.asarray(quaternions).reshape(-1, 4))
    return relative.as_rotvec()


def exp_map(tangents: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Orientations q0 Exp(r) (N, 4) of tangent vectors (N, 3) rad at the reference q0 (4,), made continuous
    in sign along N and starting in the hemisphere of q0."""
    q = (Rotation.from_quat(reference) * Rotation.from_rotvec(np.asarray(tangents).reshape(-1, 3))).as_quat()
    if q.shape[0] and float(q[0] @ reference) < 0.0:
        q = -q
    return continuous(q)


def geodesic_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (rad, in [0, pi]) between orientations a and b, (N, 4) each (or broadcastable)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    b = b * np.where(np.sum(a * b, axis=-1) < 0.0, -1.0, 1.0)[..., None]
    # The angle between the two 4-vectors is half the rotation angle; atan2 keeps it accurate near 0 and pi.
    return 4.0 * np.arctan2(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1))


def skew(v: np.ndarray) -> np.ndarray:
    """The (3, 3) cross-product matrix of v (3,)."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def inverse_right_jacobian(r: np.ndarray) -> np.ndarray:
    """J (3, 3) with Log(Exp(r) Exp(d)) = r + J d + O(|d|^2), for a rotation vector r (3,) with |r| < pi.

    It carries a covariance given in the tangent space at q = exp_q0(r) into the tangent space at q0:
    S0 = J S J^T.
    """
    return inverse_right_jacobians(np.reshape(r, (1, 3)))[0]


def inverse_right_jacobians(r: np.ndarray) -> np.ndarray:
    """:func:`inverse_right_jacobian` of each rotation vector of r (N, 3), shape (N, 3, 3), in array calls
    (a plan needs one per query time)."""
    r = np.asarray(r, dtype=float)
    angle = np.linalg.norm(r, axis=1)
    k = np.zeros((r.shape[0], 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -r[:, 2], r[:, 1], -r[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = r[:, 2], -r[:, 1], r[:, 0]
    small = angle < 1e-6
    safe = np.where(small, 1.0, angle)
    coefficient = np.where(small, 1.0 / 12.0, 1.0 / safe**2 - (1.0 + np.cos(safe)) / (2.0 * safe * np.sin(safe)))
    return np.eye(3) + 0.5 * k + coefficient[:, None, None] * (k @ k)
