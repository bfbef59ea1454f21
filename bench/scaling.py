"""How fit and plan costs grow: fit time against the number of demos M, the grid length N and the dimension D;
plan time against the query grid length and the via-point count. Synthetic demos, public API only
(``learn_skill`` and ``plan``); the caller pins BLAS to one thread.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from robocell.lfd.align import align_demos
from robocell.lfd.demos import Demo, checked_demo
from robocell.lfd.gmm import fit_gmm
from robocell.lfd.mpgpr import fit_hyperparameters, make_prior
from robocell.lfd.skill import Skill, learn_skill, plan

#: The sizes of the issue's table: demos, grid lengths, dimensions, via-point counts.
DEMO_COUNTS = (5, 20, 50)
GRID_LENGTHS = (100, 300, 1000)
DIMENSIONS = (3, 6)
VIA_COUNTS = (1, 10, 100)
#: Plans vary one of (query grid length, via-point count) at a time around these.
PLAN_GRID = 100
PLAN_VIA = 10
#: Demos last this long: N = 1000 is a skill sampled at 100 Hz.
DURATION_S = 10.0
#: The targets the bench checks when its sizes include them: fitting (M, N, D) within seconds, planning
#: (query points, via-points) within milliseconds.
FIT_TARGET = {"M": 50, "N": 1000, "D": 6, "limit_s": 30.0}
PLAN_TARGET = {"N": 1000, "n_via": 10, "limit_ms": 20.0}


def synthetic_demos(n_demos: int, n_samples: int, n_dims: int, rng: np.random.Generator) -> list[Demo]:
    """``n_demos`` smooth demos of ``n_samples`` samples over DURATION_S seconds in ``n_dims`` dimensions:
    three sinusoid harmonics per output whose amplitudes vary 10 % between demos, plus 1 mm noise (metres)."""
    t = np.linspace(0.0, DURATION_S, n_samples)
    phase = np.pi * (t / DURATION_S)[:, None] * np.arange(1, 4)[None, :]  # (N, 3)
    amplitude = rng.uniform(0.05, 0.2, (n_dims, 3))
    offset = rng.uniform(0.0, 2.0 * np.pi, (n_dims, 3))
    demos = []
    for j in range(n_demos):
        scaled = amplitude * (1.0 + 0.1 * rng.standard_normal(amplitude.shape))
        positions = np.einsum("dh,ndh->nd", scaled, np.sin(phase[:, None, :] + offset[None]))
        positions += rng.normal(0.0, 1e-3, positions.shape)
        demos.append(checked_demo(t, positions, f"synthetic{j}"))
    return demos


def time_fit(n_demos: int, n_samples: int, n_dims: int, seed: int = 0) -> tuple[dict, Skill]:
    """Fit a skill on synthetic demos with an ``n_samples`` alignment grid; its row of the table and the skill."""
    demos = synthetic_demos(n_demos, n_samples, n_dims, np.random.default_rng(seed))
    started = time.perf_counter()
    skill, stats = learn_skill(demos, n_points=n_samples)
    row = {
        "M": n_demos,
        "N": n_samples,
        "D": n_dims,
        "fit_s": time.perf_counter() - started,
        "hyperparameters_s": float(stats["hyperparameters_s"]),
    }
    return row, skill


def via_points(skill: Skill, n_via: int, offset_m: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """``n_via`` via-points at evenly spaced interior times, ``offset_m`` off the GMR mean."""
    times = np.linspace(0.0, skill.duration, n_via + 2)[1:-1]
    return times, plan(skill, "gmr", times).mean + offset_m


def time_plan(skill: Skill, n_points: int, n_via: int, repeats: int = 20) -> dict:
    """Best of ``repeats`` MP-GPR plans on an ``n_points`` query grid through ``n_via`` via-points, in ms."""
    grid = np.linspace(0.0, skill.duration, n_points)
    via_t, via_y = via_points(skill, n_via)
    best = np.inf
    for _ in range(repeats):
        started = time.perf_counter()
        plan(skill, "mpgpr", grid, via_t, via_y)
        best = min(best, time.perf_counter() - started)
    return {"N": n_points, "n_via": n_via, "plan_ms": 1e3 * best}


def fitted_exponents(rows: list[dict]) -> dict[str, float]:
    """Least-squares exponents of fit_s ~ c N^a M^b D^e over the rows (an exponent is 0.0 when its size
    did not vary)."""
    names = [name for name in ("N", "M", "D") if len({row[name] for row in rows}) > 1]
    design = np.column_stack([np.ones(len(rows))] + [np.log([row[name] for row in rows]) for name in names])
    coefficients, *_ = np.linalg.lstsq(design, np.log([row["fit_s"] for row in rows]), rcond=None)
    exponents = dict.fromkeys(("N", "M", "D"), 0.0)
    exponents.update({name: float(c) for name, c in zip(names, coefficients[1:])})
    return exponents


def scaling(
    demo_counts=DEMO_COUNTS,
    grid_lengths=GRID_LENGTHS,
    dimensions=DIMENSIONS,
    via_counts=VIA_COUNTS,
    repeats: int = 20,
    progress=None,
) -> dict:
    """Every fit of demo_counts x grid_lengths x dimensions, then plans on one skill (M = 5 or the fewest,
    N = 100 grid, D = 3 or the smallest) against the query grid length (PLAN_VIA via-points) and the
    via-point count (PLAN_GRID points). ``progress(text)`` is called before each step.

    Returns
    -------
    {"fit": [...], "plan": [...], "exponents": {"N", "M", "D"}, "targets": [...]} (:func:`targets_met`), the
    shape `robocell bench scaling` writes.
    """
    fits = []
    sizes = [(m, n, d) for d in dimensions for m in demo_counts for n in grid_lengths]
    for i, (m, n, d) in enumerate(sizes):
        if progress:
            progress(f"[{i + 1}/{len(sizes)}] fit M = {m}, N = {n}, D = {d} ...")
        fits.append(time_fit(m, n, d)[0])
    if progress:
        progress("plans ...")
    _, skill = time_fit(min(demo_counts), 100, min(dimensions))
    plans = [time_plan(skill, n, PLAN_VIA, repeats) for n in sorted({PLAN_GRID, *grid_lengths})]
    plans += [time_plan(skill, PLAN_GRID, v, repeats) for v in sorted(set(via_counts) - {PLAN_VIA})]
    figures = {"fit": fits, "plan": plans, "exponents": fitted_exponents(fits)}
    figures["targets"] = targets_met(figures)
    return figures


def targets_met(figures: dict) -> list[dict]:
    """FIT_TARGET and PLAN_TARGET against the rows of ``figures`` that have their sizes: per target its text,
    the measured value, the limit and whether it is met (a target whose size was not run is left out)."""
    out = []
    for row in figures["fit"]:
        if all(row[k] == FIT_TARGET[k] for k in "MND"):
            text = f"fit M = {row['M']}, N = {row['N']}, D = {row['D']} within {FIT_TARGET['limit_s']:g} s"
            out.append({"target": text, "value": row["fit_s"], "limit": FIT_TARGET["limit_s"], "unit": "s"})
    for row in figures["plan"]:
        if row["N"] == PLAN_TARGET["N"] and row["n_via"] == PLAN_TARGET["n_via"]:
            text = (
                f"plan {row['N']} query points through {row['n_via']} via-points within {PLAN_TARGET['limit_ms']:g} ms"
            )
            out.append({"target": text, "value": row["plan_ms"], "limit": PLAN_TARGET["limit_ms"], "unit": "ms"})
    for target in out:
        target["met"] = bool(target["value"] <= target["limit"])
    return out


def plot_scaling(path: str | Path, figures: dict) -> Path:
    """Log-log figure: fit seconds against N per (M, D), plan ms against query points and via-points."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_fit, ax_plan) = plt.subplots(1, 2, figsize=(11, 4.2))
    for m, d in sorted({(row["M"], row["D"]) for row in figures["fit"]}):
        rows = sorted((r for r in figures["fit"] if (r["M"], r["D"]) == (m, d)), key=lambda r: r["N"])
        ax_fit.loglog([r["N"] for r in rows], [r["fit_s"] for r in rows], "o-", label=f"M = {m}, D = {d}")
    ax_fit.set_xlabel("grid length N")
    ax_fit.set_ylabel("fit [s]")
    exponents = figures["exponents"]
    ax_fit.set_title(f"fit ~ N^{exponents['N']:.2f} M^{exponents['M']:.2f} D^{exponents['D']:.2f}")
    ax_fit.legend(fontsize=7)
    by_grid = sorted((r for r in figures["plan"] if r["n_via"] == PLAN_VIA), key=lambda r: r["N"])
    by_via = sorted((r for r in figures["plan"] if r["N"] == PLAN_GRID), key=lambda r: r["n_via"])
    ax_plan.loglog([r["N"] for r in by_grid], [r["plan_ms"] for r in by_grid], "o-", label=f"{PLAN_VIA} via-points")
    ax_plan.loglog([r["n_via"] for r in by_via], [r["plan_ms"] for r in by_via], "s-", label=f"{PLAN_GRID}-point grid")
    ax_plan.set_xlabel("query points N (circles) / via-points (squares)")
    ax_plan.set_ylabel("MP-GPR plan [ms]")
    ax_plan.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def compare_likelihood_methods(n_demos: int, n_samples: int, n_dims: int, seed: int = 0) -> dict:
    """Fit the hyperparameters of one size twice, through the dense factor and through the Kalman filter
    (same demos, GMM and start): seconds, optimum and log-likelihood of each."""
    demos = synthetic_demos(n_demos, n_samples, n_dims, np.random.default_rng(seed))
    aligned = align_demos(demos, n_points=n_samples)
    prior = make_prior(fit_gmm(aligned.stacked(), 4), aligned.duration)
    out = {"M": n_demos, "N": n_samples, "D": n_dims}
    for method in ("dense", "filter"):
        fit = fit_hyperparameters(prior, aligned.times, aligned.positions, method=method)
        out[method] = {
            "seconds": fit.seconds,
            "log_likelihood": fit.log_likelihood,
            "iterations": fit.iterations,
            "lengthscales": fit.prior.lengthscales.tolist(),
            "noise": fit.prior.noise.tolist(),
        }
    return out
