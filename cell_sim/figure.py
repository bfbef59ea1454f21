"""A figure like the paper's Figure 7: x, y, z over time with the demonstrations (grey), the obstacle, the
via-points, the recovered mean with its band and the executed path."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_recovery(
    path: str | Path,
    *,
    demos: list[tuple[np.ndarray, np.ndarray]],
    nominal_times: np.ndarray,
    nominal_mean: np.ndarray,
    obstacle_window: tuple[float, float] | None,
    obstacle_height: float | None,
    via_times: np.ndarray | None,
    via_positions: np.ndarray | None,
    recovered_times: np.ndarray | None,
    recovered_mean: np.ndarray | None,
    recovered_covariance: np.ndarray | None,
    executed: list[tuple[str, np.ndarray, np.ndarray]],
    stop_time: float | None = None,
    title: str = "",
    footprints: list[tuple[str, np.ndarray, float]] | None = None,
) -> Path:
    """Write the figure as PNG and return its path.

    demos: (times (N_m,), positions (N_m, 3)) per demonstration, s and m, on the skill's time axis.
    executed: (label, times (M,), positions (M, 3)) per executed segment. Bands are +- 2 standard deviations.
    footprints: (label, corners (4, 2) m, height m) of obstacle boxes, e.g. the true ones and the cameras'
    estimates ("estimated" in the label draws dashed): a top view beside the time plots.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if footprints:
        fig = plt.figure(figsize=(13, 8))
        grid = fig.add_gridspec(3, 2, width_ratios=(1.6, 1))
        axes = [fig.add_subplot(grid[0, 0])]
        axes += [fig.add_subplot(grid[i, 0], sharex=axes[0]) for i in (1, 2)]
        _top_view(fig.add_subplot(grid[:, 1]), footprints, nominal_mean, recovered_mean, executed)
    else:
        fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for d, (axis, label) in enumerate(zip(axes, ("x [m]", "y [m]", "z [m]"))):
        for i, (t, p) in enumerate(demos):
            axis.plot(t, p[:, d], color="0.7", lw=1, label="demonstrations" if i == 0 else None)
        axis.plot(nominal_times, nominal_mean[:, d], color="tab:blue", ls="--", lw=1.2, label="learned mean")
        if obstacle_window is not None:
            axis.axvspan(*obstacle_window, color="tab:orange", alpha=0.15, label="over the obstacle")
            if d == 2 and obstacle_height is not None:
                axis.fill_between(
                    obstacle_window, 0, obstacle_height, color="tab:orange", alpha=0.45, label="obstacle height"
                )
        if recovered_times is not None:
            std = np.sqrt(np.maximum(recovered_covariance[:, d, d], 0.0))
            axis.fill_between(
                recovered_times,
                recovered_mean[:, d] - 2 * std,
                recovered_mean[:, d] + 2 * std,
                color="tab:green",
                alpha=0.25,
                label="recovered +-2 sd",
            )
            axis.plot(recovered_times, recovered_mean[:, d], color="tab:green", lw=1.5, label="recovered mean")
        for label_exec, t, p in executed:
            axis.plot(
                t,
                p[:, d],
                lw=1.2,
                label=label_exec,
                color=_executed_colour(label_exec),
            )
        if via_times is not None:
            axis.plot(via_times, via_positions[:, d], "o", ms=5, mfc="none", mec="tab:purple", label="via-points")
        if stop_time is not None:
            axis.axvline(stop_time, color="tab:red", ls=":", lw=1, label="arm stopped (anomaly detected)")
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    handles, labels = axes[2].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle(title or "Recovery from an unexpected obstacle")
    fig.tight_layout(rect=(0, 0.08, 1, 0.97))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _executed_colour(label: str) -> str:
    """The nominal execution red, the recovery's black: the same in every panel."""
    return "tab:red" if "collid" in label or "nominal" in label else "black"


def _top_view(axis, footprints, nominal_mean, recovered_mean, executed) -> None:
    """The obstacles' footprints (true solid, estimated dashed) and the paths seen from above."""
    for label, corners, height in footprints:
        estimated = "estimated" in label
        ring = np.vstack([corners, corners[:1]])
        axis.plot(
            ring[:, 0],
            ring[:, 1],
            ls="--" if estimated else "-",
            color="tab:green" if estimated else "tab:orange",
            lw=1.5,
            label=f"{label}, h {1000 * height:.0f} mm",
        )
    axis.plot(nominal_mean[:, 0], nominal_mean[:, 1], color="tab:blue", ls="--", lw=1.2, label="learned mean")
    if recovered_mean is not None:
        axis.plot(recovered_mean[:, 0], recovered_mean[:, 1], color="tab:green", lw=1.5, label="recovered mean")
    for label, _t, p in executed:
        axis.plot(p[:, 0], p[:, 1], lw=1, color=_executed_colour(label), alpha=0.8, label=label)
    axis.plot(0, 0, "ks", ms=8, label="robot base")
    axis.set_aspect("equal")
    axis.set_xlabel("x [m]")
    axis.set_ylabel("y [m]")
    axis.grid(alpha=0.3)
    axis.set_title("from above: true boxes and the cameras' estimates", fontsize=9)
    axis.legend(fontsize=7, loc="upper left")
