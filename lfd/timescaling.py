"""Time scaling of a joint path: the one place the project turns joint waypoints into a timed trajectory.

``time_scale(waypoints, velocity_limits, acceleration_limits)`` finds the fastest timing of the path through
the waypoints that keeps every joint within its velocity and acceleration limits, with toppra
(time-optimal path parameterisation by reachability analysis, Pham and Pham, IEEE T-RO 2018). The
path is toppra's cubic spline through the waypoints, parameterised by cumulative joint-space distance; it
starts and ends at rest. toppra is in the ``kinematics`` extra (``pip install "robocell[kinematics]"``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from robocell.lfd.checks import checked_array
from robocell.lfd.errors import InputError, ModelError, describe

#: Consecutive waypoints closer than this (rad, max over joints) are one point of the path: same time.
SAME_POINT_RAD = 1e-9


@dataclass(frozen=True)
class TimedTrajectory:
    """A joint trajectory sampled at its waypoints.

    Attributes
    ----------
    times : ndarray, shape (N,), seconds from the start, non-decreasing, ``times[0] == 0``.
    positions : ndarray, shape (N, J), the waypoints (rad, or m for prismatic joints).
    velocities : ndarray, shape (N, J), joint velocities at the waypoints (rad/s); zero at both ends.
    """

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.times[-1])


def missing_extra(package: str, error: ImportError) -> ModelError:
    """The error for a missing optional dependency of the ``kinematics`` extra."""
    return ModelError(
        f"{package} is not installed ({error}); install the kinematics extra: pip install 'robocell[kinematics]'",
        field="extra",
        value="kinematics",
    )


def _checked_limits(field: str, value, n_joints: int) -> np.ndarray:
    limits = np.asarray(value, dtype=float) if np.ndim(value) else np.full(n_joints, float(value))
    limits = checked_array(field, limits, (n_joints,))
    bad = np.flatnonzero(limits <= 0.0)
    if bad.size:
        j = int(bad[0])
        raise InputError(
            f"{field}[{j}] must be > 0, got {float(limits[j])!r}", field=f"{field}[{j}]", value=float(limits[j])
        )
    return limits


@functools.lru_cache(maxsize=32)
def _constraints(velocity_limits: tuple[float, ...], acceleration_limits: tuple[float, ...]) -> list:
    """toppra's joint velocity and acceleration constraints, kept per limits: building them formats their
    arrays into log messages, a quarter of a 100-point time scaling."""
    import toppra.constraint

    vmax, amax = np.array(velocity_limits), np.array(acceleration_limits)
    return [
        toppra.constraint.JointVelocityConstraint(np.column_stack([-vmax, vmax])),
        toppra.constraint.JointAccelerationConstraint(np.column_stack([-amax, amax])),
    ]


def time_scale(waypoints, velocity_limits, acceleration_limits) -> TimedTrajectory:
    """Fastest timing of a joint path within velocity and acceleration limits, from rest to rest.

    Parameters
    ----------
    waypoints : (N, J) joint positions, N >= 2.
    velocity_limits : (J,) or a scalar, largest |velocity| of each joint (rad/s), > 0.
    acceleration_limits : (J,) or a scalar, largest |acceleration| of each joint (rad/s^2), > 0.

    Returns
    -------
    TimedTrajectory at the waypoints.

    Raises
    ------
    InputError on bad shapes, non-finite values or non-positive limits; ModelError when toppra is missing or
    finds no parameterisation.
    """
    try:
        import toppra
        import toppra.algorithm
    except ImportError as exc:
        raise missing_extra("toppra", exc) from None
    points = checked_array("waypoints", waypoints, (None, None), min_sizes=(2, 1))
    n_joints = points.shape[1]
    vmax = _checked_limits("velocity_limits", velocity_limits, n_joints)
    amax = _checked_limits("acceleration_limits", acceleration_limits, n_joints)
    steps = np.abs(np.diff(points, axis=0)).max(axis=1)
    moving = np.concatenate([[True], steps > SAME_POINT_RAD])
    distinct = points[moving]
    if distinct.shape[0] < 2:  # the path stands still
        return TimedTrajectory(np.zeros(points.shape[0]), points, np.zeros_like(points))
    progress = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(distinct, axis=0), axis=1))])
    path = toppra.SplineInterpolator(progress, distinct)
    constraints = _constraints(tuple(vmax), tuple(amax))
    # seidel: toppra's own LP solver (no search among optional solvers on every call).
    solver = toppra.algorithm.TOPPRA(constraints, path, gridpoints=progress, solver_wrapper="seidel")
    _, speed, _ = solver.compute_parameterization(0.0, 0.0)
    if speed is None or not np.all(np.isfinite(speed)):
        raise ModelError(
            f"toppra found no timing of the {distinct.shape[0]}-point joint path within the limits",
            field="waypoints",
            value=describe(points[[0, -1]].tolist()),
        )
    speed = np.maximum(speed, 0.0)
    # Constant path acceleration between grid points: ds / mean speed is the segment's duration.
    mean_speed = 0.5 * (speed[1:] + speed[:-1])
    segment = np.diff(progress) / np.maximum(mean_speed, 1e-12)
    distinct_times = np.concatenate([[0.0], np.cumsum(segment)])
    distinct_velocities = path(progress, 1) * speed[:, None]
    index = np.cumsum(moving) - 1  # each waypoint's distinct point
    return TimedTrajectory(distinct_times[index], points, distinct_velocities[index])
