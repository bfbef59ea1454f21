"""Time alignment of demonstrations: DTW onto a reference demo, then resampling onto one common grid."""

from __future__ import annotations

from dataclasses import dataclass

import dtw  # dtw-python
import numpy as np

from robocell.lfd.demos import Demo, checked_demos
from robocell.lfd.errors import InputError
from robocell.lfd.orientation import exp_map, log_map, mean_orientation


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
    orientations : ndarray, shape (M, N, 4), or None
        Demo m's orientation at ``times[i]`` (unit quaternions x, y, z, w), warped with the positions' path.
    """

    times: np.ndarray
    positions: np.ndarray
    reference: int = -1
    orientations: np.ndarray | None = None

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


def resample_uniform(demo: Demo, n_points: int, values: np.ndarray | None = None) -> np.ndarray:
    """Linear interpolation of a demo's positions (or of other per-sample ``values`` (N, C)) onto ``n_points``
    uniform samples of its own time span, shape (n_points, D) (or (n_points, C))."""
    values = demo.positions if values is None else values
    phase = np.linspace(demo.times[0], demo.times[-1], n_points)
    return np.column_stack([np.interp(phase, demo.times, values[:, d]) for d in range(values.shape[1])])


def orientation_tangents(demos: list[Demo]) -> tuple[np.ndarray, list[np.ndarray]] | None:
    """The demos' mean orientation (4,) and each demo's orientations as tangent vectors (N_m, 3) rad there,
    or None when the demos carry no orientations. Interpolating and averaging happen on these vectors."""
    if demos[0].orientations is None:
        return None
    centre = mean_orientation(np.concatenate([d.orientations for d in demos]))
    return centre, [log_map(d.orientations, centre) for d in demos]


# Sakoe-Chiba symmetric step pattern with slope constraint P = 2. The unconstrained symmetric2 pattern lets one
# sample match arbitrarily many (DTW "singularities"): on RAIL reaching, demos towards the other object
# placement are held flat for most of the motion and jump at the end. Bounding the slope prevents that.
DEFAULT_STEP_PATTERN = "symmetricP2"


def warp_onto(query: np.ndarray, reference: np.ndarray, step_pattern: str = DEFAULT_STEP_PATTERN) -> np.ndarray:
    """Warp ``query`` (Nq, D) onto the samples of ``reference`` (Nr, D) by DTW, shape (Nr, D).

    Each reference sample receives the mean of the query samples the optimal warping path matches to it
    (Euclidean local distance, ``step_pattern`` of dtw-python).
    """
    return average_along(warp_path(query, reference, step_pattern), query, reference.shape[0])


def warp_path(query: np.ndarray, reference: np.ndarray, step_pattern: str = DEFAULT_STEP_PATTERN):
    """The optimal DTW warping path of ``query`` (Nq, D) onto ``reference`` (Nr, D): index arrays (query, reference)."""
    path = dtw.dtw(query, reference, step_pattern=step_pattern)
    return path.index1, path.index2


def average_along(path, values: np.ndarray, n_reference: int) -> np.ndarray:
    """Per reference sample, the mean of the query ``values`` (Nq, C) the warping ``path`` matches to it, (Nr, C)."""
    query_index, reference_index = path
    counts = np.bincount(reference_index, minlength=n_reference).astype(float)
    warped = np.empty((n_reference, values.shape[1]))
    for d in range(values.shape[1]):
        warped[:, d] = np.bincount(reference_index, weights=values[query_index, d], minlength=n_reference)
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
    AlignedDemos with positions of shape (M, n_points, D) and, when the demos carry them, orientations
    (M, n_points, 4) warped along the positions' DTW paths (in the tangent space at their mean orientation).
    """
    demos = checked_demos(demos)
    if isinstance(step_pattern, str) and not isinstance(getattr(dtw, step_pattern, None), dtw.StepPattern):
        raise InputError(
            f"step_pattern must name one of dtw-python's step patterns (e.g. {DEFAULT_STEP_PATTERN!r}), "
            f"got {step_pattern!r}",
            field="step_pattern",
            value=step_pattern,
        )
    if isinstance(dtw_samples, bool) or not isinstance(dtw_samples, int) or dtw_samples < 2:
        raise InputError(
            f"dtw_samples must be an integer >= 2, got {dtw_samples!r}", field="dtw_samples", value=dtw_samples
        )
    ref = median_duration_index(demos) if reference is None else int(reference)
    if not 0 <= ref < len(demos):
        raise InputError(
            f"reference must index one of the {len(demos)} demos, got {reference!r}", field="reference", value=reference
        )
    duration = demos[ref].duration if duration is None else float(duration)
    grid = time_grid(duration, n_points)
    ref_samples = resample_uniform(demos[ref], dtw_samples)
    phase_ref = np.linspace(0.0, duration, dtw_samples)
    tangents = orientation_tangents(demos)
    aligned = np.empty((len(demos), grid.size, ref_samples.shape[1]))
    aligned_tangents = np.empty((len(demos), grid.size, 3))
    for m, demo in enumerate(demos):
        samples = ref_samples if m == ref else resample_uniform(demo, dtw_samples)
        path = None if m == ref else warp_path(samples, ref_samples, step_pattern)
        warped = samples if path is None else average_along(path, samples, dtw_samples)
        aligned[m] = _on_grid(grid, phase_ref, warped)
        if tangents is not None:
            tangent = resample_uniform(demo, dtw_samples, tangents[1][m])
            warped = tangent if path is None else average_along(path, tangent, dtw_samples)
            aligned_tangents[m] = _on_grid(grid, phase_ref, warped)
    orientations = None if tangents is None else np.stack([exp_map(r, tangents[0]) for r in aligned_tangents])
    return AlignedDemos(times=grid, positions=aligned, reference=ref, orientations=orientations)


def _on_grid(grid: np.ndarray, phase: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``values`` (P, C) at ``phase`` (P,) onto ``grid`` (N,), shape (N, C)."""
    return np.column_stack([np.interp(grid, phase, values[:, d]) for d in range(values.shape[1])])


def resample_demos(demos: list[Demo], n_points: int = 100, duration: float | None = None) -> AlignedDemos:
    """Linear resampling of every demo onto ``n_points`` over its own span (no DTW), for comparison."""
    demos = checked_demos(demos)
    duration = float(np.median([d.duration for d in demos])) if duration is None else float(duration)
    grid = time_grid(duration, n_points)
    tangents = orientation_tangents(demos)
    orientations = None
    if tangents is not None:
        orientations = np.stack(
            [exp_map(resample_uniform(d, n_points, r), tangents[0]) for d, r in zip(demos, tangents[1])]
        )
    return AlignedDemos(
        times=grid, positions=np.stack([resample_uniform(d, n_points) for d in demos]), orientations=orientations
    )
