"""Orientations as unit quaternions (x, y, z, w) and their tangent space at a reference orientation.

A skill learns orientations in the tangent space of SO(3) at one reference orientation q0: an orientation
q maps to the rotation vector r = log_q0(q) = Log(q0^-1 q) (3,) in radians, whose norm is the geodesic
angle between q0 and q, and back with q = exp_q0(r) = q0 Exp(r). The maps are written out on arrays of
quaternions (the formulas of scipy's ``scipy.spatial.transform.Rotation``, which the tests compare them
with: a plan maps every query time, and scipy's per-call overhead is larger than the arithmetic); the mean
orientation is scipy's. This module adds the checks, sign continuity, the reference (mean) orientation and
the Jacobians that move a covariance between tangent spaces.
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
    q = np.asarray(quaternions, dtype=float).reshape(-1, 4)
    inverse = _normalised(np.asarray(reference, dtype=float).reshape(4)) * _CONJUGATE
    return rotation_vectors(quaternion_products(inverse, _normalised(q)))


def exp_map(tangents: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Orientations q0 Exp(r) (N, 4) of tangent vectors (N, 3) rad at the reference q0 (4,), made continuous
    in sign along N and starting in the hemisphere of q0."""
    reference = _normalised(np.asarray(reference, dtype=float).reshape(4))
    q = quaternion_products(reference, quaternions_of(np.asarray(tangents, dtype=float).reshape(-1, 3)))
    if q.shape[0] and float(q[0] @ reference) < 0.0:
        q = -q
    return continuous(q)


#: Multiplies a unit quaternion (x, y, z, w) into its inverse.
_CONJUGATE = np.array([-1.0, -1.0, -1.0, 1.0])
#: Below this angle (rad) the maps use their Taylor series (as scipy's Rotation does): the closed forms divide
#: by sin(angle / 2) or the angle.
_SMALL_ANGLE = 1e-3


def _normalised(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quaternion_products(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products a b of quaternions (x, y, z, w): a (4,) or (N, 4), b (N, 4) or (4,), shape (N, 4)
    (the rotation b first, then a; scipy's ``Rotation(a) * Rotation(b)``). Written out per component: the
    plan maps every query time's orientation and scipy's per-call overhead is larger than the arithmetic."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        (
            aw * bx + bw * ax + (ay * bz - az * by),
            aw * by + bw * ay + (az * bx - ax * bz),
            aw * bz + bw * az + (ax * by - ay * bx),
            aw * bw - ax * bx - ay * by - az * bz,
        ),
        axis=-1,
    ).reshape(-1, 4)


def rotation_vectors(quaternions: np.ndarray) -> np.ndarray:
    """Log of unit quaternions (N, 4): rotation vectors (N, 3) rad of norm <= pi (scipy's ``as_rotvec``; the
    quaternion's sign is chosen with w >= 0, at w = 0 with its first non-zero component positive)."""
    q = np.asarray(quaternions, dtype=float).reshape(-1, 4)
    w = q[:, 3]
    first = q[np.arange(q.shape[0]), np.argmax(q[:, :3] != 0.0, axis=1)]
    q = q * np.where((w < 0.0) | ((w == 0.0) & (first < 0.0)), -1.0, 1.0)[:, None]
    angle = 2.0 * np.arctan2(np.linalg.norm(q[:, :3], axis=1), q[:, 3])
    small = angle <= _SMALL_ANGLE
    angle2 = angle * angle
    scale = np.where(small, 2.0 + angle2 / 12.0 + 7.0 * angle2 * angle2 / 2880.0, angle / (np.sin(angle / 2.0) + small))
    return scale[:, None] * q[:, :3]


def quaternions_of(rotation_vectors: np.ndarray) -> np.ndarray:
    """Exp of rotation vectors (N, 3) rad: unit quaternions (N, 4) (x, y, z, w), w >= 0 for angles <= pi
    (scipy's ``from_rotvec``)."""
    r = np.asarray(rotation_vectors, dtype=float).reshape(-1, 3)
    angle = np.linalg.norm(r, axis=1)
    small = angle <= _SMALL_ANGLE
    angle2 = angle * angle
    scale = np.where(small, 0.5 - angle2 / 48.0 + angle2 * angle2 / 3840.0, np.sin(angle / 2.0) / (angle + small))
    return np.concatenate((r * scale[:, None], np.cos(angle / 2.0)[:, None]), axis=1)


def geodesic_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle (rad, in [0, pi]) between orientations a and b, (N, 4) each (or broadcastable)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    b = b * np.where(np.sum(a * b, axis=-1) < 0.0, -1.0, 1.0)[..., None]
    # The angle between the two 4-vectors is half the rotation angle; atan2 keeps it accurate near 0 and pi.
    return 4.0 * np.arctan2(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1))


def inverse_right_jacobian(r: np.ndarray) -> np.ndarray:
    """J (3, 3) with Log(Exp(r) Exp(d)) = r + J d + O(|d|^2), for a rotation vector r (3,) with |r| < pi.

    It carries a covariance given in the tangent space at q = exp_q0(r) into the tangent space at q0:
    S0 = J S J^T.
    """
    return inverse_right_jacobians(np.reshape(r, (1, 3)))[0]


def skews(r: np.ndarray) -> np.ndarray:
    """The cross-product matrices [r]x (N, 3, 3) of vectors r (N, 3)."""
    k = np.zeros((r.shape[0], 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -r[:, 2], r[:, 1], -r[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = r[:, 2], -r[:, 1], r[:, 0]
    return k


def inverse_right_jacobians(r: np.ndarray) -> np.ndarray:
    """:func:`inverse_right_jacobian` of each rotation vector of r (N, 3), shape (N, 3, 3), in array calls
    (a plan needs one per query time)."""
    r = np.asarray(r, dtype=float)
    angle = np.linalg.norm(r, axis=1)
    k = skews(r)
    small = angle < 1e-6
    safe = np.where(small, 1.0, angle)
    coefficient = np.where(small, 1.0 / 12.0, 1.0 / safe**2 - (1.0 + np.cos(safe)) / (2.0 * safe * np.sin(safe)))
    return np.eye(3) + 0.5 * k + coefficient[:, None, None] * (k @ k)


def right_jacobians(r: np.ndarray) -> np.ndarray:
    """The right Jacobians J_r(r) (N, 3, 3) of rotation vectors r (N, 3) with |r| < pi: the inverses of
    :func:`inverse_right_jacobians`, in closed form, I - (1 - cos a) / a^2 [r]x + (a - sin a) / a^3 [r]x^2
    (a = |r|). They carry a covariance at the reference q0 to the tangent space at q = exp_q0(r)."""
    r = np.asarray(r, dtype=float)
    angle = np.linalg.norm(r, axis=1)
    k = skews(r)
    # Both coefficients by their series below 1e-2 rad (a - sin a cancels); (1 - cos a) as 2 sin^2(a / 2).
    small = angle < 1e-2
    safe = np.where(small, 1.0, angle)
    a2 = angle * angle
    first = np.where(small, 0.5 - a2 / 24.0 + a2 * a2 / 720.0, 2.0 * np.sin(safe / 2.0) ** 2 / safe**2)
    second = np.where(small, 1.0 / 6.0 - a2 / 120.0 + a2 * a2 / 5040.0, (safe - np.sin(safe)) / safe**3)
    return np.eye(3) - first[:, None, None] * k + second[:, None, None] * (k @ k)
