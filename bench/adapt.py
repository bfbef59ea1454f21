"""Adaptation to a new situation: leave one demo out, plan through via-points taken from it, score the plan.

For every task folder and every left-out demo m (of the first ``max_demos``):

- the other demos are aligned as ``learn_skill`` aligns them (DTW onto the training demo of median
  duration, resampled onto its time grid), and the left-out demo is warped onto the SAME reference and
  grid (one :func:`align_demos` call with the reference fixed to that training demo: each demo is warped
  onto the reference independently, so the training alignment is exactly what the training demos alone
  give);
- a skill is learned from the training demos only;
- ``n_via`` via-points are read off the aligned left-out demo at the fractions j / (n_via + 1) of the
  aligned time (3 via-points: 25, 50 and 75 %), each with the default via-point covariance;
- every planner plans on the grid through them.

Figures per task, method and via-point count (averaged over the left-out demos):

- ``rmse_cm``: root mean square over the grid of the per-point Euclidean distance between the plan's mean
  and the left-out demo, centimetres, averaged over the folds;
- ``via_miss_mm``: largest distance between the plan's mean at the via times and the via-points, mm;
- ``coverage_2sd`` (prior, no via-points): the fraction of the left-out demo's grid values, per axis,
  inside the method's prior mean +- 2 standard deviations, pooled over folds;
- ``band_width_cm`` (prior): the mean over grid and axes of the full width 4 sd of that band, cm;
- ``rmse_se_cm``: the standard error of that average over the folds;
- ``folds``: the RMSE of every fold (which left-out demos a method loses on), and mpgpr_pc's fitted shape
  per fold (a / b, c, lambda) with the local scale s each fold's via-points chose.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robocell.lfd.align import AlignedDemos, align_demos, median_duration_index
from robocell.lfd.demos import Demo, load_demo_dir, task_dirs
from robocell.lfd.metrics import via_point_error
from robocell.lfd.mpgpr_pc import chosen_local_scale
from robocell.lfd.skill import METHODS, Plan, learn_skill, plan
from robocell.lfd.viapoints import DEFAULT_VIA_VARIANCE


@dataclass(frozen=True)
class LeftOut:
    """One fold: the training demos aligned on their grid and the left-out demo on the same grid."""

    training: AlignedDemos
    left_out: np.ndarray  # (N, D) m


def leave_one_out(demos: list[Demo], index: int, n_points: int = 100, joint: bool = False) -> LeftOut:
    """Align the demos other than ``index`` as learn_skill would and warp demo ``index`` onto their grid.

    ``joint=True`` instead aligns all demos together (reference: the median duration of ALL of them, which
    may be the left-out demo) and drops demo ``index`` from the training set afterwards: the left-out demo
    then shapes the training alignment, a leak kept only to compare with figures measured that way."""
    if joint:
        aligned = align_demos(demos, n_points=n_points)
        keep = [i for i in range(len(demos)) if i != index]
        return LeftOut(AlignedDemos(aligned.times, aligned.positions[keep], -1), aligned.positions[index])
    training = [d for i, d in enumerate(demos) if i != index]
    reference = median_duration_index(training)
    aligned = align_demos([*training, demos[index]], n_points=n_points, reference=reference)
    return LeftOut(AlignedDemos(aligned.times, aligned.positions[:-1], reference), aligned.positions[-1])


def via_fractions(n_via: int) -> np.ndarray:
    """Evenly spaced interior fractions j / (n + 1), j = 1..n, of the aligned time, shape (n,)."""
    return np.arange(1, n_via + 1) / (n_via + 1)


def via_points_from(times: np.ndarray, demo: np.ndarray, n_via: int) -> tuple[np.ndarray, np.ndarray]:
    """Via-points read off an aligned demo (N, D) on ``times`` (N,) at :func:`via_fractions`: (n,), (n, D)."""
    t = via_fractions(n_via) * times[-1]
    return t, np.column_stack([np.interp(t, times, demo[:, d]) for d in range(demo.shape[1])])


def rms_distance(mean: np.ndarray, demo: np.ndarray) -> float:
    """sqrt(mean_i ||mean_i - demo_i||^2) for (N, D) arrays, in the arrays' unit."""
    return float(np.sqrt(np.mean(np.sum((mean - demo) ** 2, axis=1))))


def inside_band(p: Plan, demo: np.ndarray, n_sd: float = 2.0) -> np.ndarray:
    """Per grid value (N, D): is the demo inside the plan's mean +- n_sd standard deviations."""
    sd = np.sqrt(np.maximum(np.diagonal(p.covariance, axis1=1, axis2=2), 0.0))
    return np.abs(demo - p.mean) <= n_sd * sd


def band_width(p: Plan, n_sd: float = 2.0) -> float:
    """Mean over grid and axes of the full band width 2 n_sd sd, in the plan's unit."""
    return float(np.mean(2.0 * n_sd * np.sqrt(np.maximum(np.diagonal(p.covariance, axis1=1, axis2=2), 0.0))))


def evaluate_fold(fold: LeftOut, n_vias, methods=METHODS, skill=None, learn_options: dict | None = None) -> dict:
    """Every method on one fold: prior coverage and width, and per via-point count RMSE and via miss.

    Returns {"coverage_hits": {m: int}, "coverage_total": int, "band_width_cm": {m}, "n_via": {n: {"rmse_cm":
    {m}, "via_miss_mm": {m}}}, "plans": {n: {m: Plan}}, "via": {n: (t, y)}, "pc": the mpgpr_pc shape and the
    local scale chosen per n (see :func:`pc_figures`; None without a component term)}. ``learn_options``:
    keyword arguments of learn_skill (e.g. the mpgpr_pc reach) when the skill is learned here."""
    times = fold.training.times
    if skill is None:
        skill, _ = learn_skill([], aligned=fold.training, **(learn_options or {}))
    out = {"coverage_hits": {}, "coverage_total": int(fold.left_out.size), "band_width_cm": {}, "n_via": {}}
    out["plans"], out["via"] = {}, {}
    for method in methods:
        prior = plan(skill, method, times)
        out["coverage_hits"][method] = int(np.sum(inside_band(prior, fold.left_out)))
        out["band_width_cm"][method] = 100.0 * band_width(prior)
    for n in n_vias:
        via_t, via_y = via_points_from(times, fold.left_out, n)
        row = {"rmse_cm": {}, "via_miss_mm": {}}
        out["plans"][n], out["via"][n] = {}, (via_t, via_y)
        for method in methods:
            p = plan(skill, method, times, via_t, via_y)
            at_via = plan(skill, method, via_t, via_t, via_y).mean
            row["rmse_cm"][method] = 100.0 * rms_distance(p.mean, fold.left_out)
            row["via_miss_mm"][method] = 1e3 * via_point_error(via_y, at_via).max
            out["plans"][n][method] = p
        out["n_via"][n] = row
    out["pc"] = pc_figures(skill, out["via"]) if skill.pc is not None else None
    return out


def pc_figures(skill, via: dict) -> dict:
    """mpgpr_pc's fitted shape and, per via-point count n, the local scale s those via-points chose:
    {"ratio": a / b, "lengthscale_factor": c, "coupling": lambda, "local_scale": {n: s}, "local_prior": the
    members' prior probabilities (None: the inverse-gamma with nu = 1)}."""
    pc, d = skill.pc, skill.prior.n_outputs
    scales = {}
    for n, (t, y) in via.items():
        s_v = np.broadcast_to(DEFAULT_VIA_VARIANCE * np.eye(d), (t.size, d, d))
        scales[n] = chosen_local_scale(skill.pc_prior, t, y, s_v)
    shape = {"ratio": pc.local_scale / pc.pc_scale, "lengthscale_factor": pc.lengthscale_factor}
    local_prior = None if pc.local_prior is None else [float(v) for v in pc.local_prior]
    return {**shape, "coupling": pc.coupling, "local_scale": scales, "local_prior": local_prior}


def evaluate_task(
    demos: list[Demo],
    n_vias=(1, 3, 5),
    n_points: int = 100,
    methods=METHODS,
    joint: bool = False,
    progress=None,
    learn_options: dict | None = None,
) -> dict:
    """Leave-one-out over ``demos``; figures averaged over the folds (coverage pooled).

    Returns {"M": int, "n_via": {n: {"rmse_cm", "coverage_2sd", "via_miss_mm": {method: float}}},
    "band_width_cm": {method: float}, "folds": {"rmse_cm": {n: {method: [float per fold]}}, "pc": [per fold,
    :func:`pc_figures` or None]}, "figure": the first fold's arrays for the plot}."""
    folds = []
    for m in range(len(demos)):
        if progress:
            progress(m, len(demos))
        fold = leave_one_out(demos, m, n_points, joint)
        folds.append((fold, evaluate_fold(fold, n_vias, methods, learn_options=learn_options)))
    hits = {k: sum(r["coverage_hits"][k] for _, r in folds) for k in methods}
    total = sum(r["coverage_total"] for _, r in folds)
    coverage = {k: hits[k] / total for k in methods}
    result = {"M": len(demos), "alignment": "joint" if joint else "held-out", "n_via": {}, "band_width_cm": {}}
    for k in methods:
        result["band_width_cm"][k] = float(np.mean([r["band_width_cm"][k] for _, r in folds]))
    for n in n_vias:
        result["n_via"][n] = {
            "rmse_cm": {k: float(np.mean([r["n_via"][n]["rmse_cm"][k] for _, r in folds])) for k in methods},
            "coverage_2sd": dict(coverage),
            "via_miss_mm": {k: float(np.mean([r["n_via"][n]["via_miss_mm"][k] for _, r in folds])) for k in methods},
            "rmse_se_cm": {k: standard_error([r["n_via"][n]["rmse_cm"][k] for _, r in folds]) for k in methods},
        }
    result["folds"] = {
        "rmse_cm": {n: {k: [r["n_via"][n]["rmse_cm"][k] for _, r in folds] for k in methods} for n in n_vias},
        "pc": [r["pc"] for _, r in folds],
    }
    first_fold, first = folds[0]
    result["figure"] = {"times": first_fold.training.times, "left_out": first_fold.left_out, **first}
    return result


def standard_error(values) -> float:
    """Standard error of the mean of ``values`` over folds (sample sd / sqrt(n); 0 for one value): how far the
    average over so few left-out demos could move with other demos."""
    values = np.asarray(values, float)
    return float(values.std(ddof=1) / np.sqrt(values.size)) if values.size > 1 else 0.0


def adapt_benchmark(data_dir: str | Path, n_vias=(1, 3, 5), max_demos: int = 6, progress=None, **kwargs) -> dict:
    """:func:`evaluate_task` on every task folder of ``data_dir`` (first min(max_demos, available) demos).

    ``progress(text)`` is called before each fold."""
    out = {}
    tasks = task_dirs(data_dir)
    for i, folder in enumerate(tasks):
        demos = load_demo_dir(folder, limit=max_demos)

        def fold_progress(m, total, name=folder.name, i=i):
            if progress:
                progress(f"[{i + 1}/{len(tasks)}] {name}: leaving out demo {m + 1}/{total}")

        out[folder.name] = evaluate_task(demos, n_vias, progress=fold_progress, **kwargs)
    return {"tasks": out}


def plot_task(path: str | Path, title: str, figure: dict, n_via: int) -> Path:
    """One panel per axis (rows) and method (columns): the left-out demo, the via-points, the method's mean
    with its +- 2 sd band through those via-points. Writes a PNG and returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from robocell.lfd.plots import AXIS_LABELS, METHOD_COLOURS, METHOD_LABELS

    plans = figure["plans"][n_via]
    via_t, via_y = figure["via"][n_via]
    times, demo = figure["times"], figure["left_out"]
    d = demo.shape[1]
    fig, axes = plt.subplots(d, len(plans), figsize=(2.6 * len(plans), 2.0 * d), sharex=True, squeeze=False)
    for col, (name, p) in enumerate(plans.items()):
        colour = METHOD_COLOURS.get(name, "tab:red")
        sd = np.sqrt(np.maximum(np.diagonal(p.covariance, axis1=1, axis2=2), 0.0))
        for dim in range(d):
            ax = axes[dim, col]
            ax.plot(times, demo[:, dim], color="0.3", lw=1.2, ls="--", label="left-out demo")
            ax.plot(p.times, p.mean[:, dim], color=colour, lw=1.5, label="mean")
            ax.fill_between(
                p.times, p.mean[:, dim] - 2 * sd[:, dim], p.mean[:, dim] + 2 * sd[:, dim], color=colour, alpha=0.2
            )
            ax.plot(via_t, via_y[:, dim], "k.", ms=7, label="via-points")
            if col == 0:
                ax.set_ylabel(AXIS_LABELS[dim] if dim < 3 else f"y{dim} [m]")
            if dim == 0:
                ax.set_title(METHOD_LABELS.get(name, name), fontsize=9)
        axes[-1, col].set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=6, loc="best")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_folds(path: str | Path, result: dict, n_via: int) -> Path:
    """One panel per task: every method's RMSE per left-out demo with ``n_via`` via-points (which folds a
    method loses on), mpgpr_pc's chosen local scale s written above its points. Writes a PNG, returns its path."""
    from matplotlib.figure import Figure

    from robocell.lfd.plots import METHOD_COLOURS, METHOD_LABELS

    tasks = result["tasks"]
    fig = Figure(figsize=(3.4 * len(tasks), 3.2))
    axes = np.atleast_1d(fig.subplots(1, len(tasks), squeeze=False)[0])
    for ax, (name, r) in zip(axes, tasks.items(), strict=True):
        rows = r["folds"]["rmse_cm"][n_via]
        for method, values in rows.items():
            folds = np.arange(1, len(values) + 1)
            ax.plot(folds, values, "o-", color=METHOD_COLOURS.get(method), label=METHOD_LABELS.get(method, method))
        if "mpgpr_pc" in rows:
            for i, pc in enumerate(r["folds"]["pc"]):
                if pc is not None:
                    ax.annotate(f"s={pc['local_scale'][n_via]:.3g}", (i + 1, rows["mpgpr_pc"][i]), fontsize=6)
        ax.set_xticks(np.arange(1, r["M"] + 1))
        ax.set_title(f"{name} (M = {r['M']}), {n_via} via-points", fontsize=9)
        ax.set_xlabel("left-out demo")
    axes[0].set_ylabel("RMSE [cm]")
    axes[0].legend(fontsize=6)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path
