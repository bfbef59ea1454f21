"""Figures (matplotlib, Agg backend): the paper's Figure 3 per task."""

from __future__ import annotations

from pathlib import Path

import numpy as np

METHOD_COLOURS = {"mpgpr": "tab:blue", "mpgpr_pc": "tab:red", "promp": "goldenrod", "kmp": "m", "gmr": "tab:green"}
METHOD_LABELS = {"mpgpr": "MP-GPR", "mpgpr_pc": "MP-GPR-PC", "promp": "ProMP", "kmp": "KMP", "gmr": "GMR"}
AXIS_LABELS = ("x [m]", "y [m]", "z [m]")


def plot_methods(
    path: str | Path, title: str, times: np.ndarray, demos: np.ndarray, plans: dict, via_times=None, via_positions=None
) -> Path:
    """Demos (M, N, D) in grey and each method's mean with a one-standard-deviation band, one panel per
    output dimension against time. ``plans`` maps a method name to an object with .mean (N, D) and
    .covariance (N, D, D). Writes a PNG and returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = demos.shape[2]
    fig, axes = plt.subplots(d, 1, figsize=(7, 2.2 * d), sharex=True)
    axes = np.atleast_1d(axes)
    for dim, ax in enumerate(axes):
        for demo in demos:
            ax.plot(times, demo[:, dim], color="0.7", lw=1)
        for name, p in plans.items():
            sd = np.sqrt(np.maximum(p.covariance[:, dim, dim], 0))
            colour = METHOD_COLOURS.get(name)
            ax.plot(p.times, p.mean[:, dim], color=colour, lw=1.6, label=METHOD_LABELS.get(name, name))
            ax.fill_between(p.times, p.mean[:, dim] - sd, p.mean[:, dim] + sd, color=colour, alpha=0.18, lw=0)
        if via_times is not None and len(via_times):
            ax.plot(via_times, np.asarray(via_positions)[:, dim], "k.", ms=5, label="via-points")
        ax.set_ylabel(AXIS_LABELS[dim] if dim < 3 else f"y{dim} [m]")
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title)
    axes[0].legend(loc="best", fontsize=7, ncol=5)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
