"""MP-GPR-PC's one trade-off parameter, ``reach``, swept: adaptation to left-out demos against the cell's
deviation from the demonstrations away from the obstacle.

``reach`` is given here as a fraction of each skill's duration (inf: the component term correlates the whole
motion). The skill is learned again at every swept value (``learn_skill(pc_reach_fraction=...)``: the
component term's weights are fitted at that reach); everything but the component term is the same. Several
variants of mpgpr_pc (other learn_skill options, VARIANTS) run side by side on the same demos.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from robocell.bench.adapt import inside_band, leave_one_out, rms_distance, via_points_from
from robocell.lfd.demos import load_demo_dir, task_dirs
from robocell.lfd.mpgpr_pc import NO_MIXTURE
from robocell.lfd.skill import learn_skill, plan

#: mpgpr_pc variants a sweep can run side by side: learn_skill options on top of its defaults.
VARIANTS = {
    "default": {},  # whatever learn_skill learns by default
    "gaussian": {"pc_local_mixture": NO_MIXTURE},  # the fitted Gaussian prior, no local scale mixture
    "gaussian_amplitude": {"pc_amplitude": "gaussian"},  # the band scaled by the Gaussian leave-one-out likelihood
    # the shape by the inner leave-one-out of the plan used (each shape's amplitude, the mode of the mixture)
    "mixture_shape": {"pc_criterion": "adaptation_mixture"},
    # the prior on the local scale's members learned from the training demos (empirical Bayes)
    "learned_dof": {"pc_scale_prior": "dof"},
    "learned_weights": {"pc_scale_prior": "weights"},
}


def adapt_along_reach(
    data_dir: str | Path, fractions, n_via: int = 3, max_demos: int = 6, progress=None, options: dict | None = None
) -> dict:
    """Leave-one-out RMSE (cm) and prior 2-sd coverage of mpgpr_pc (learned with the learn_skill ``options``)
    per task and reach fraction, as `robocell bench adapt` measures them, with MP-GPR's RMSE for reference:
    {task: {"M": int, "mpgpr": float, "mpgpr_pc": [float per fraction], "coverage_2sd": [float per
    fraction]}}."""
    out = {}
    for folder in task_dirs(data_dir):
        demos = load_demo_dir(folder, limit=max_demos)
        errors, baseline = np.zeros((len(demos), len(fractions))), np.zeros(len(demos))
        hits, total = np.zeros(len(fractions)), 0
        for m in range(len(demos)):
            if progress:
                progress(f"{folder.name}: leaving out demo {m + 1}/{len(demos)}")
            fold = leave_one_out(demos, m)
            times = fold.training.times
            total += fold.left_out.size
            via_t, via_y = via_points_from(times, fold.left_out, n_via)
            for j, fraction in enumerate(fractions):
                skill, _ = learn_skill([], aligned=fold.training, pc_reach_fraction=fraction, **(options or {}))
                if j == 0:
                    baseline[m] = 100.0 * rms_distance(plan(skill, "mpgpr", times, via_t, via_y).mean, fold.left_out)
                hits[j] += np.sum(inside_band(plan(skill, "mpgpr_pc", times), fold.left_out))
                p = plan(skill, "mpgpr_pc", times, via_t, via_y)
                errors[m, j] = 100.0 * rms_distance(p.mean, fold.left_out)
        out[folder.name] = {
            "M": len(demos),
            "mpgpr": float(baseline.mean()),
            "mpgpr_pc": errors.mean(0).tolist(),
            "coverage_2sd": (hits / total).tolist(),
        }
    return out


class ReachLink:
    """An in-process link (cell_sim.story.InProcessLink) whose recovery plans use ``skill`` (the trained skill
    learned again with another reach); everything else is the wrapped link's."""

    name = "in-process"

    def __init__(self, link, skill):
        self.link, self.skill = link, skill

    @property
    def model(self):
        return self.link.model

    def recover(self, request, timeout: float):
        from robocell.services.recovery import plan_recovery

        return plan_recovery(request, self.link.model, self.skill)


def relearned_cell_skill(recorded, fraction: float, options: dict | None = None):
    """The cell's skill learned from its recorded demos as the learner learns it (the same TrainRequest),
    with the mpgpr_pc reach ``fraction`` x duration and the learn_skill ``options``."""
    from robocell.cell_sim.story import SKILL, SKILL_DURATION, demonstration_message
    from robocell.schemas import TrainRequest
    from robocell.services.convert import demo_of, learn_options

    demos = [demo_of(demonstration_message(d)) for d in recorded]
    return learn_skill(
        demos,
        **learn_options(TrainRequest(skill=SKILL, duration=SKILL_DURATION, seed=0)),
        pc_reach_fraction=fraction,
        **(options or {}),
    )[0]


REFERENCE_METHODS = ("mpgpr", "promp")  # planners that do not depend on the reach, run once beside it


def cell_along_reach(
    fractions,
    seeds: int = 10,
    progress=None,
    *,
    demos_cache=None,
    references=REFERENCE_METHODS,
    variants: dict | None = None,
) -> dict:
    """The cell benchmark (bench.cell.run_bench, via-points from geometry along the demos' mean, the same for
    every run) of mpgpr_pc per variant (name: learn_skill options; default VARIANTS["default"]) and reach
    fraction, learned again each time from the same recorded demos, and of the ``references`` once:
    {"fractions": [...], "variants": {name: [summary per fraction]}, METHOD: summary, "recording": {...},
    "via_spread": {...}} (see run_bench)."""
    from robocell.bench.cell import run_bench, train_cell_skill, via_spread

    variants = {"default": VARIANTS["default"]} if variants is None else variants
    trained = train_cell_skill(demos_cache=demos_cache)
    say = progress or (lambda text: None)
    reference = run_bench(seeds, methods=tuple(references), trained=trained, progress=say)
    swept, runs = {}, list(reference["runs"])
    for name, options in variants.items():
        swept[name] = []
        for fraction in fractions:
            say(f"mpgpr_pc {name} at reach {fraction:g} x duration")
            skill = relearned_cell_skill(trained.recorded, fraction, options)
            result = run_bench(
                seeds,
                methods=("mpgpr_pc",),
                trained=replace(trained, link=ReachLink(trained.link, skill)),
                progress=say,
            )
            swept[name].append(result["methods"]["mpgpr_pc"])
            runs += result["runs"]
    return {
        "fractions": list(fractions),
        "variants": swept,
        **{method: reference["methods"][method] for method in references},
        "recording": trained.recording,
        "via_spread": via_spread(runs),
    }


def plot_reach(path: str | Path, fractions, adapt: dict, cell: dict | None) -> Path:
    """Along reach / duration (inf drawn at the right end): the LOO error per task (left axis) and the cell's
    mean deviation away from the obstacle (right axis) of each mpgpr_pc variant (``adapt``: {variant: {task:
    ...}}, adapt_along_reach per variant; one line style each); below, the cell's success rate. mpgpr and the
    other reference planners of ``cell`` as horizontal lines. Writes a PNG and returns its path."""
    # The Figure API, not pyplot: no backend switch, which races with a thread importing pyplot (toppra
    # does, in the recovery service's model loading thread).
    from matplotlib.figure import Figure

    finite = [f for f in fractions if np.isfinite(f)]
    end = 2.0 * max(finite) if finite else 1.0
    x = [f if np.isfinite(f) else end for f in fractions]
    styles = ("-", "--", "-.", ":")
    markers = ("s", "^", "v", "D")
    if cell is None:
        fig = Figure(figsize=(8, 4.5))
        ax = fig.subplots()
    else:
        fig = Figure(figsize=(8, 7.5))
        ax, below = fig.subplots(2, 1, sharex=True, height_ratios=(2.2, 1))
    from matplotlib.lines import Line2D

    colours = {}
    for v, tasks in enumerate(adapt.values()):
        for task, r in tasks.items():
            line = ax.plot(x, r["mpgpr_pc"], "o" + styles[v % 4], color=colours.get(task))[0]
            if task not in colours:
                colours[task] = line.get_color()
                ax.axhline(r["mpgpr"], color=line.get_color(), ls=":", lw=1)
    # One legend entry per task (colour) and per variant (line style), not one per line.
    keys = [Line2D([], [], color=c, marker="o", label=f"LOO {task}") for task, c in colours.items()]
    keys += [Line2D([], [], color="grey", ls=styles[v % 4], label=name) for v, name in enumerate(adapt)]
    ax.set_xscale("log")
    ax.set_ylabel("LOO RMSE, 3 via-points [cm] (dotted: mpgpr)")
    ax.set_ylim(0.0, 1.35 * ax.get_ylim()[1])  # room for the legends
    ax.legend(handles=keys, loc="upper left", fontsize=6)
    if cell is None:
        ax.set_xlabel("reach / duration (rightmost point: inf)")
    else:
        right = ax.twinx()
        lines = {"mpgpr": ("k", ":"), "promp": ("tab:red", "-.")}
        for v, (variant, rows) in enumerate(cell["variants"].items()):
            dev = [1000.0 * (r["mean_deviation_away_m"] or np.nan) for r in rows]
            right.plot(x, dev, "k" + markers[v % 4] + styles[v % 4], label=f"cell deviation away ({variant})")
            below.plot(
                x, [r["success_rate"] for r in rows], "k" + markers[v % 4] + styles[v % 4], label=f"mpgpr_pc {variant}"
            )
        for method in [m for m in REFERENCE_METHODS if m in cell]:
            colour, ls = lines.get(method, ("grey", "--"))
            deviation = cell[method]["mean_deviation_away_m"]
            if deviation is not None:
                right.axhline(1000.0 * deviation, color=colour, ls=ls, lw=1, label=f"cell deviation away ({method})")
            below.axhline(cell[method]["success_rate"], color=colour, ls=ls, lw=1, label=method)
        right.set_ylabel("cell mean deviation away from obstacle [mm]")
        right.legend(loc="upper right", fontsize=6)
        below.set_ylim(-0.05, 1.05)
        below.set_ylabel("cell success")
        below.set_xlabel("reach / duration (rightmost point: inf)")
        below.legend(loc="lower left", fontsize=6, ncol=2)
        first = next(iter(cell["variants"].values()), [])
        seeds = first[0]["runs"] if first else 0
        ax.set_title(f"mpgpr_pc along reach: leave-one-out error and the cell ({seeds} scenarios)", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    return path
