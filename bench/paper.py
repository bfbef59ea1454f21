"""The paper's benchmark protocols as functions returning plain dicts (printing lives in robocell.commands.bench_lfd).

- :func:`table1`: RMSE and variability of MP-GPR, ProMP, KMP and GMR on every task folder of a data set.
- :func:`viapoint_timing`: milliseconds per added via-point, MP-GPR incremental vs refit vs faithful KMP.
- :func:`alignment_floors`: the RMSE no mean trajectory can beat, per alignment, on every task folder.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from robocell.lfd.align import align_demos, resample_demos
from robocell.lfd.demos import load_demo_dir, task_dirs
from robocell.lfd.gmm import gmr
from robocell.lfd.kmp import fit_kmp, insert_kmp_via_point, predict_kmp
from robocell.lfd.metrics import rmse, variability, via_point_error
from robocell.lfd.mpgpr import MPGPRPosterior, condition_batch, prior_mean
from robocell.lfd.mpgpr_pc import MixturePosterior, PCPosterior, condition_dense
from robocell.lfd.skill import METHODS, learn_skill, plan

# Wu et al. 2021, Table 1 (participant 1, first five demos; M = 5 in the paper for every task).
PAPER_TABLE1 = {
    "reaching": {
        "rmse": {"promp": 1.717, "kmp": 1.735, "mpgpr": 1.723},
        "variability": {"promp": 0.365, "kmp": 1.070, "mpgpr": 0.173},
    },
    "pushing": {
        "rmse": {"promp": 0.986, "kmp": 0.992, "mpgpr": 0.995},
        "variability": {"promp": 0.193, "kmp": 0.645, "mpgpr": 0.099},
    },
    "writing": {
        "rmse": {"promp": 0.195, "kmp": 0.216, "mpgpr": 0.214},
        "variability": {"promp": 0.041, "kmp": 0.196, "mpgpr": 0.020},
    },
    "pressing": {
        "rmse": {"promp": 0.583, "kmp": 0.587, "mpgpr": 0.591},
        "variability": {"promp": 0.110, "kmp": 0.409, "mpgpr": 0.059},
    },
}
# Paper section 4.3.2: milliseconds per added via-point, 100-point trajectory, 42 via-points.
PAPER_MS_PER_VIA = {"kmp": 373.0, "mpgpr": 97.0}
#: The project's own target for an incremental MP-GPR via-point (mean and per-time covariance kept), ms.
MPGPR_TARGET_MS_PER_VIA = 0.1


def variability_conventions(gmm, times: np.ndarray, promp_variability: float) -> dict:
    """Variability (paper eq. 10) of the covariances a report could have meant, at ``times`` (N,) s.

    Our MP-GPR prior covariance at one time is sum_k h_k(t)^2 C_k (unit-variance kernels at lag 0);
    GMR's total covariance adds to sum_k h_k(t) C_k the spread of the component means m_k(t). Where one
    component dominates (h_k near 1) the three agree; where components overlap they part.

    Returns
    -------
    dict, metres except ``mean_largest_responsibility`` (dimensionless, in [1/K, 1]):
    ``promp_two_sd`` (2 x the ProMP variability), ``gmr_total``, ``gmr_within`` (sum_k h_k C_k),
    ``squared_responsibilities`` (sum_k h_k^2 C_k), ``mean_largest_responsibility`` (mean over times of
    max_k h_k(t)).
    """
    result = gmr(gmm, times)
    h, conditional = result.responsibilities, result.component_covariances
    return {
        "promp_two_sd": 2.0 * promp_variability,
        "gmr_total": variability(result.covariance),
        "gmr_within": variability(np.einsum("nk,kab->nab", h, conditional)),
        "squared_responsibilities": variability(np.einsum("nk,kab->nab", h**2, conditional)),
        "mean_largest_responsibility": float(np.mean(np.max(h, axis=1))),
    }


def evaluate_task(demos, n_points: int = 100, n_components: int = 4, kernels="matern52") -> dict:
    """Fit every method on aligned demos and score it (paper eq. 9 and 10) without via-points.

    Returns
    -------
    dict with M, fit_s (alignment + GMM + hyperparameters + ProMP), rmse and variability per method, the
    variability under other conventions (:func:`variability_conventions`), and the arrays needed for the
    figure (times, aligned demos, mean and covariance per method).
    """
    started = time.perf_counter()
    aligned = align_demos(demos, n_points=n_points)
    skill, stats = learn_skill(
        demos, aligned=aligned, n_components=n_components, kernels=kernels, learn_orientation=False
    )
    fit_s = time.perf_counter() - started
    result = {
        "M": int(aligned.positions.shape[0]),
        "fit_s": fit_s,
        "fit": stats,
        "rmse": {},
        "variability": {},
        "times": aligned.times,
        "demos": aligned.positions,
        "plans": {},
    }
    for method in METHODS:
        p = plan(skill, method, aligned.times)
        result["rmse"][method] = rmse(aligned.positions, p.mean)
        result["variability"][method] = variability(p.covariance)
        result["plans"][method] = p
    result["conventions"] = variability_conventions(skill.prior.gmm, aligned.times, result["variability"]["promp"])
    return result


def table1(data_dir: str | Path, max_demos: int = 5, progress=None, **kwargs) -> dict:
    """Evaluate every task folder of ``data_dir`` on its first min(max_demos, available) demos.

    Returns
    -------
    {"tasks": {task: evaluate_task(...)}}; ``progress(task, index, total)`` is called before each task.
    """
    tasks = task_dirs(data_dir)
    out = {}
    for i, folder in enumerate(tasks):
        if progress:
            progress(folder.name, i, len(tasks))
        out[folder.name] = evaluate_task(load_demo_dir(folder, limit=max_demos), **kwargs)
    return {"tasks": out}


#: Alignments compared by :func:`alignment_floors`: linear resampling, then dtw-python step patterns.
ALIGNMENTS = ("linear", "symmetric2", "symmetricP1", "symmetricP2")


def alignment_floors(data_dir: str | Path, max_demos: int = 5, n_points: int = 100, alignments=ALIGNMENTS) -> dict:
    """RMSE (paper eq. 9) of the per-point mean of the aligned demos, per alignment and task folder.

    The per-point mean minimises eq. 9 over all trajectories on a grid, so this is the floor every method's
    RMSE lies on or above for that alignment. ``"linear"`` resamples each demo over its own span (no DTW);
    every other name is a dtw-python step pattern for :func:`robocell.lfd.align.align_demos`.

    Returns
    -------
    {"tasks": {task: {"M": int, "floor": {alignment: float, metres}}}}
    """
    out = {}
    for folder in task_dirs(data_dir):
        demos = load_demo_dir(folder, limit=max_demos)
        floors = {}
        for name in alignments:
            aligned = (
                resample_demos(demos, n_points=n_points)
                if name == "linear"
                else align_demos(demos, n_points=n_points, step_pattern=name)
            )
            floors[name] = rmse(aligned.positions, aligned.positions.mean(axis=0))
        out[folder.name] = {"M": len(demos), "floor": floors}
    return {"tasks": out}


def offset_via_points(skill, n_via: int, offset_m: float) -> tuple[np.ndarray, np.ndarray]:
    """``n_via`` via-points at evenly spaced interior times, each the GMR mean shifted by ``offset_m`` metres
    along the diagonal (1, ..., 1) / sqrt(D): a consistent corrective shift, as a user would demand."""
    times = np.linspace(0.0, skill.duration, n_via + 2)[1:-1]
    direction = np.ones(skill.n_outputs) / np.sqrt(skill.n_outputs)
    return times, prior_mean(skill.prior, times) + offset_m * direction


#: MPGPRPosterior.add_via_point's phases, each a method of the posterior, by the name the benchmark prints.
ADDITION_PHASES = {
    "check": "_plainly_valid",
    "responsibilities": "_responsibilities_at",
    "kernel_row": "_new_row",
    "factor_row": "_extend_factor",
    "downdate": "_downdate",
}
#: Parts of a phase timed on their own (not subtracted again from "other"): MixturePosterior's factor_row is
#: every mixture member's evidence (its MemberEvidence.add) and then the mode's new rows.
NESTED_PHASES = {"evidence": ("_evidence", "add")}
#: Runs of each incremental update per round of the interleaved timing: 50 times cheaper than the refit and KMP
#: runs, their best of a few rounds alone would mostly measure what ran before them (caches, the scheduler).
INCREMENTAL_RUNS_PER_ROUND = 10


def addition_phases(make_posterior, via_t, via_y, via_cov, repeats: int = 5) -> dict:
    """Microseconds per addition in each phase of an incremental posterior's ``add_via_point`` (ADDITION_PHASES,
    timers around the instance's methods), "other" the rest of each addition and of reading mean and covariance
    after it (buffers, the time check, copies), "total" all of it with the timers, and the NESTED_PHASES the
    posterior has: the run of the ``len(via_t)`` additions with the least total of ``repeats``."""
    best = {"total": np.inf}
    for _ in range(repeats):
        posterior = make_posterior()
        nested = {
            phase: (getattr(posterior, owner), name)
            for phase, (owner, name) in NESTED_PHASES.items()
            if hasattr(posterior, owner)
        }
        targets = {phase: (posterior, name) for phase, name in ADDITION_PHASES.items()} | nested
        spent = dict.fromkeys(targets, 0.0)
        for phase, (owner, method_name) in targets.items():
            method = getattr(owner, method_name)

            def timed(*args, _method=method, _phase=phase, _spent=spent):
                started = time.perf_counter()
                try:
                    return _method(*args)
                finally:
                    _spent[_phase] += time.perf_counter() - started

            setattr(owner, method_name, timed)  # the instance's attribute: super() calls stay untimed
        started = time.perf_counter()
        for j in range(len(via_t)):
            posterior.add_via_point(via_t[j], via_y[j], via_cov[j])
            _ = posterior.mean, posterior.covariance
        spent["total"] = time.perf_counter() - started
        spent["other"] = spent["total"] - sum(spent[phase] for phase in ADDITION_PHASES)
        if spent["total"] < best["total"]:
            best = dict(spent)
    order = (*ADDITION_PHASES, "other", "total", *(phase for phase in NESTED_PHASES if phase in best))
    return {phase: 1e6 * best[phase] / len(via_t) for phase in order}


def viapoint_timing(
    skill, n_points: int = 100, n_via: int = 42, offset_m: float = 0.035, via_variance: float = 1e-6, repeats: int = 5
) -> dict:
    """Time adding ``n_via`` via-points one at a time, each followed by the posterior mean and covariance at
    ``n_points`` times, for MP-GPR incremental, MP-GPR refit from scratch and faithful KMP (rebuild and invert
    after every insertion), interleaved in one run: ``repeats`` rounds, each running the incremental updates
    INCREMENTAL_RUNS_PER_ROUND times and the others once; the best run of each. The incremental updates start
    from the skill's priors as a planner keeps them (``skill.prior``, ``skill.pc_prior``).

    Returns
    -------
    dict with ms_per_via per method, ratios, the phases of an incremental addition (us, :func:`addition_phases`)
    and the via-point errors (mm) of the final MP-GPR posterior.
    """
    grid = np.linspace(0.0, skill.duration, n_points)
    via_t, via_y = offset_via_points(skill, n_via, offset_m)
    via_cov = np.broadcast_to(via_variance * np.eye(skill.n_outputs), (n_via, skill.n_outputs, skill.n_outputs))
    reference = plan(skill, "gmr", grid)

    def mpgpr_incremental():
        posterior = MPGPRPosterior(skill.prior, grid)
        for j in range(n_via):
            posterior.add_via_point(via_t[j], via_y[j], via_cov[j])
            _ = posterior.mean, posterior.covariance
        return posterior

    def mpgpr_refit():
        for j in range(n_via):
            condition_batch(skill.prior, grid, via_t[: j + 1], via_y[: j + 1], via_cov[: j + 1])

    def kmp_faithful():
        model = fit_kmp(grid, reference.mean, reference.covariance)
        for j in range(n_via):
            model = insert_kmp_via_point(model, via_t[j], via_y[j], via_cov[j])
            predict_kmp(model, grid)
        return model

    def mpgpr_pc_posterior():
        # The planner's own update: the local scale mixture's member follows the via-points' evidence
        # (one member, PCPosterior, when the skill has no mixture).
        return (MixturePosterior if len(skill.pc.local_mixture) > 1 else PCPosterior)(skill.pc_prior, grid)

    def mpgpr_pc_incremental(scales=None):
        posterior = mpgpr_pc_posterior()
        for j in range(n_via):
            posterior.add_via_point(via_t[j], via_y[j], via_cov[j])
            _ = posterior.mean, posterior.covariance
            if scales is not None:
                scales.append(getattr(posterior, "local_scale", 1.0))
        return posterior

    runs = {
        "mpgpr": mpgpr_incremental,
        "mpgpr_pc": mpgpr_pc_incremental,
        "mpgpr_refit": mpgpr_refit,
        "kmp": kmp_faithful,
    }
    incremental = ("mpgpr", "mpgpr_pc")
    best = {name: np.inf for name in runs}
    for _ in range(repeats):
        for name, run in runs.items():
            for _ in range(INCREMENTAL_RUNS_PER_ROUND if name in incremental else 1):
                started = time.perf_counter()
                run()
                best[name] = min(best[name], time.perf_counter() - started)
    ms = {name: 1e3 * seconds / n_via for name, seconds in best.items()}
    # MP-GPR-PC's phases are the planner's own update's: with the mixture, factor_row is every member's evidence
    # and the mode's new rows, and "other" holds the mode's moves.
    makers = {
        "mpgpr": lambda: MPGPRPosterior(skill.prior, grid),
        "mpgpr_pc": mpgpr_pc_posterior,
    }
    phases = {
        name: addition_phases(make, via_t, via_y, via_cov, repeats * INCREMENTAL_RUNS_PER_ROUND)
        for name, make in makers.items()
    }
    local_scales = []  # the mixture's mode after each addition: each move forms the mode's posterior anew
    mpgpr_pc_incremental(local_scales)
    posterior = mpgpr_incremental()
    at_via, _ = posterior.predict(via_t)
    misses = via_point_error(via_y, at_via)
    kmp_at_via, _ = predict_kmp(kmp_faithful(), via_t)
    pc_at_via, _ = condition_dense(skill.pc_prior, via_t, via_t, via_y, via_cov)
    # How the miss depends on the via-point noise: the posterior trades the noise against the prior variance.
    by_variance = {}
    for variance in (1e-6, 1e-7, 1e-8):
        at, _ = MPGPRPosterior(skill.prior, grid).add_via_points(via_t, via_y, variance).predict(via_t)
        by_variance[f"{variance:g}"] = 1e3 * via_point_error(via_y, at).max
    return {
        "n_points": n_points,
        "n_via": n_via,
        "offset_m": offset_m,
        "via_variance_m2": via_variance,
        "ms_per_via": ms,
        "runs": {name: repeats * (INCREMENTAL_RUNS_PER_ROUND if name in incremental else 1) for name in runs},
        "addition_phases_us": phases,
        "mpgpr_pc_local_scales": local_scales,
        "target": {
            "mpgpr_ms_per_via": MPGPR_TARGET_MS_PER_VIA,
            "met": bool(ms["mpgpr"] <= MPGPR_TARGET_MS_PER_VIA),
        },
        "ratio": {
            "kmp_over_mpgpr": ms["kmp"] / ms["mpgpr"],
            "refit_over_mpgpr": ms["mpgpr_refit"] / ms["mpgpr"],
            "mpgpr_pc_over_mpgpr": ms["mpgpr_pc"] / ms["mpgpr"],
        },
        "via_error_mm": {
            "mpgpr_max": 1e3 * misses.max,
            "mpgpr_mean": 1e3 * misses.mean,
            "kmp_max": 1e3 * via_point_error(via_y, kmp_at_via).max,
            "mpgpr_pc_max": 1e3 * via_point_error(via_y, pc_at_via).max,
        },
        "mpgpr_max_error_mm_by_via_variance": by_variance,
    }
