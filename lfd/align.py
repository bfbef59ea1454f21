"""Time alignment of demonstrations: DTW onto a reference demo, then resampling onto one common grid."""

from __future__ import annotations

from dataclasses import dataclass

import dtw  # dtw-python
import numpy as np

from robocell.lfd.demos import Demo, check_demos
from robocell.lfd.errors import InputError


@dataclass(frozen=True)
class AlignedDemos:
    """Demonstrations on one common time grid.

    Attributes
    ----------
    times : ndarray, shape (N,)
        Common grid in seconds, uniform on [0, duration].
    positions : ndarray, shape (M, N, D)
        Demo m's position at ``times[i]`` in metres.
    reference : int
        Index of the demo the others were warped onto (-1 for linear resampling).
    """

    times: np.ndarray
    positions: np.ndarray
    reference: int = -1

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def stacked(self) -> np.ndarray:
        """All points as rows ``(t, y_1, ..., y_D)``, shape (M * N, 1 + D)."""
        m, n, _ = self.positions.shape
        return np.column_stack([np.tile(self.times, m), self.positions.reshape(m * n, -1)])


def time_grid(duration: float, n_points: int) -> np.ndarray:
    """Uniform grid of ``n_points`` times on [0, duration] (seconds), shape (n_points,)."""
    if not np.isfinite(duration) or duration <= 0:
        raise InputError(
            f"duration must be a positive number of seconds, got {duration!r}", field="duration", value=duration
        )
    if int(n_points) != n_points or n_points < 2:
        raise InputError(f"n_points must be an integer >= 2, got {n_points!r}", field="n_points", value=n_points)
    return np.linspace(0.0, float(duration), int(n_points))


def resample_uniform(demo: Demo, n_points: int) -> np.ndarray:
    """Linear interpolation of a demo onto ``n_points`` uniform samples of its own time span, shape (n_points, D)."""
    phase = np.linspace(demo.times[0], demo.times[-1], n_points)
    return np.column_stack([np.interp(phase, demo.times, demo.positions[:, d]) for d in range(demo.positions.shape[1])])


# Sakoe-Chiba symmetric step pattern with slope constraint P = 2. The unconstrained symmetric2 pattern lets one
# sample match arbitrarily many (DTW "singularities"): on RAIL reaching, demos towards the other object
# placement are held flat for most of the motion and jump at the end. Bounding the slope prevents that.
DEFAULT_STEP_PATTERN = "symmetricP2"


def warp_onto(query: np.ndarray, reference: np.ndarray, step_pattern: str = DEFAULT_STEP_PATTERN) -> np.ndarray:
    """Warp ``query`` (Nq, D) onto the samples of ``reference`` (Nr, D) by DTW, shape (Nr, D).

    Each reference sample receives the mean of the query samples the optimal warping path matches to it
    (Euclidean local distance, ``step_pattern`` of dtw-python).
    """
    path = dtw.dtw(query, reference, step_pattern=step_pattern)
    warped = np.zeros_like(reference)
    counts = np.bincount(path.index2, minlength=reference.shape[0]).astype(float)
    for d in range(reference.shape[1]):
        warped[:, d] = np.bincount(path.index2, weights=query[path.index1, d], minlength=reference.shape[0])
    return warped / counts[:, None]


def median_duration_index(demos: list[Demo]) -> int:
    """Index of the demo whose duration is the median one (the default DTW reference)."""
    durations = np.array([d.duration for d in demos])
    return int(np.argsort(durations)[(len(durations) - 1) // 2])


def align_demos(
    demos: list[Demo],
    n_points: int = 100,
    duration: float | None = None,
    reference: int | None = None,
    dtw_samples: int = 300,
    step_pattern: str = DEFAULT_STEP_PATTERN,
) -> AlignedDemos:
    """Align demonstrations by DTW onto a reference demo and resample them onto one grid.

    Parameters
    ----------
    demos : at least two demos with the same dimension D.
    n_points : length N of the common grid.
    duration : length of the common grid in seconds; default the reference demo's duration.
    reference : index of the reference demo; default the demo of median duration.
    dtw_samples : every demo is first resampled to this many uniform samples, which bounds the DTW cost.
    step_pattern : dtw-python step pattern; "symmetric2" is the unconstrained classic.

    Returns
    -------
    AlignedDemos with positions of shape (M, n_points, D).
    """
    demos = check_demos(demos)
    ref = median_duration_index(demos) if reference is None else int(reference)
    if not 0 <= ref < len(demos):
        raise InputError(
            f"reference must index one of the {len(demos)} demos, got {reference!r}", field="reference", value=reference
        )
    duration = demos[ref].duration if duration is None else float(duration)
    grid = time_grid(duration, n_points)
    ref_samples = resample_uniform(demos[ref], dtw_samples)
    phase_ref = np.linspace(0.0, duration, dtw_samples)
    aligned = np.empty((len(demos), grid.size, ref_samples.shape[1]))
    for m, demo in enumerate(demos):
        warped = ref_samples if m == ref else warp_onto(resample_uniform(demo, dtw_samples), ref_samples, step_pattern)
        for d in range(warped.shape[1]):
            aligned[m, :, d] = np.interp(grid, phase_ref, warped[:, d])
    return AlignedDemos(times=grid, positions=aligned, reference=ref)


def resample_demos(demos: list[Demo], n_points: int = 100, duration: float | None = None) -> AlignedDemos:
    """Linear resampling of every demo onto ``n_points`` over its own span (no DTW), for comparison."""
    demos = check_demos(demos)
    duration = float(np.median([d.duration for d in demos])) if duration is None else float(duration)
    grid = time_grid(duration, n_points)
    return AlignedDemos(times=grid, positions=np.stack([resample_uniform(d, n_points) for d in demos]))
