"""A learned skill and recovery planning: the one entry point services and the cell use.

``learn_skill`` aligns demonstrations, fits the GMM, the MP-GPR hyperparameters and the ProMP baseline;
``plan`` returns a trajectory distribution through via-points with any of the four methods.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from robocell.lfd.align import AlignedDemos, align_demos, time_grid
from robocell.lfd.checks import checked_query_times
from robocell.lfd.demos import Demo
from robocell.lfd.errors import InputError
from robocell.lfd.gmm import GMM, fit_gmm, gmr
from robocell.lfd.kmp import KMPModel, kmp_condition_batch, kmp_fit, kmp_predict
from robocell.lfd.mpgpr import (
    MPGPRPrior,
    check_model_via_points,
    condition_checked,
    fit_hyperparameters,
    make_prior,
    prior_marginal_covariances,
    prior_mean,
)
from robocell.lfd.promp import ProMPModel, fit_promp, promp_condition, promp_predict

SKILL_FORMAT = 1


@dataclass(frozen=True)
class Skill:
    """Everything needed to plan: MP-GPR prior (GMM, kernels, hyperparameters) and the ProMP baseline.

    Attributes
    ----------
    prior : the MP-GPR prior; its GMM also gives the GMR and KMP baselines.
    promp : ProMP weight distribution fitted on the same aligned demos.
    n_points : length of the alignment grid (the KMP reference database is sampled on it).
    """

    prior: MPGPRPrior
    promp: ProMPModel
    n_points: int

    @property
    def duration(self) -> float:
        return self.prior.duration

    @property
    def time_range(self) -> tuple[float, float]:
        return 0.0, self.prior.duration

    @property
    def n_outputs(self) -> int:
        return self.prior.n_outputs

    def grid(self) -> np.ndarray:
        return time_grid(self.duration, self.n_points)

    @cached_property
    def kmp(self) -> KMPModel:
        """The KMP baseline: its reference database is the GMR of the prior's GMM on :meth:`grid`. Built on
        first use and kept (two inversions of an N D x N D matrix that every KMP plan would repeat)."""
        grid = self.grid()
        reference = gmr(self.prior.gmm, grid)
        return kmp_fit(grid, reference.mean, reference.covariance)

    def to_dict(self) -> dict:
        """Plain JSON types only; inverse of :meth:`from_dict`."""
        return {
            "format": SKILL_FORMAT,
            "duration": self.duration,
            "n_points": int(self.n_points),
            "gmm": self.prior.gmm.to_dict(),
            "kernels": list(self.prior.kernels),
            "lengthscales": self.prior.lengthscales.tolist(),
            "noise": self.prior.noise.tolist(),
            "promp": self.promp.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> Skill:
        missing = [
            k for k in ("duration", "n_points", "gmm", "kernels", "lengthscales", "noise", "promp") if k not in data
        ]
        if missing:
            raise InputError(f"skill record lacks field {missing[0]!r}", field=missing[0], value=None)
        prior = make_prior(
            GMM.from_dict(data["gmm"]), float(data["duration"]), data["kernels"], data["lengthscales"], data["noise"]
        )
        return cls(prior, ProMPModel.from_dict(data["promp"]), int(data["n_points"]))


def learn_skill(
    demos: list[Demo],
    *,
    n_components: int = 4,
    kernels: str | list[str] = "matern52",
    duration: float | None = None,
    n_points: int = 100,
    optimise_hyperparameters: bool = True,
    seed: int = 0,
    aligned: AlignedDemos | None = None,
) -> tuple[Skill, dict]:
    """Learn a skill from demonstrations.

    Parameters
    ----------
    demos : at least two demos (times in s, positions in m) of equal dimension.
    n_components : K of the GMM.
    kernels : one kernel name for every component, or K names.
    duration : the aligned time range [0, duration] in seconds; default the reference demo's duration.
    n_points : length of the alignment grid.
    optimise_hyperparameters : maximise the likelihood over lengthscales and noise (else keep the defaults).
    seed : seeds the k-means++ fallback of the GMM initialisation.
    aligned : already aligned demos (skips the DTW step).

    Returns
    -------
    skill : the Skill.
    stats : fit statistics (seconds per step, log-likelihood, iterations, sizes).
    """
    started = time.perf_counter()
    if aligned is None:
        aligned = align_demos(demos, n_points=n_points, duration=duration)  # checks the demos
    t_align = time.perf_counter()
    data = aligned.stacked()
    gmm = fit_gmm(data, n_components, rng=np.random.default_rng(seed))
    t_gmm = time.perf_counter()
    prior = make_prior(gmm, aligned.duration, kernels)
    stats = {
        "n_demos": int(aligned.positions.shape[0]),
        "n_points": int(aligned.times.size),
        "duration_s": aligned.duration,
    }
    if optimise_hyperparameters:
        fit = fit_hyperparameters(prior, aligned.times, aligned.positions)
        prior = fit.prior
        stats.update(log_likelihood=fit.log_likelihood, iterations=fit.iterations, converged=fit.converged)
    t_hyper = time.perf_counter()
    promp = fit_promp(aligned.times, aligned.positions, duration=aligned.duration)
    finished = time.perf_counter()
    stats.update(
        align_s=t_align - started,
        gmm_s=t_gmm - t_align,
        hyperparameters_s=t_hyper - t_gmm,
        promp_s=finished - t_hyper,
        total_s=finished - started,
    )
    return Skill(prior, promp, int(aligned.times.size)), stats


@dataclass(frozen=True)
class Plan:
    """A planned trajectory distribution.

    Attributes
    ----------
    times : ndarray, shape (N,), seconds.
    mean : ndarray, shape (N, D), metres.
    covariance : ndarray, shape (N, D, D), m^2: the method's predictive covariance of the trajectory
        (for MP-GPR and ProMP without the via-points' observation noise).
    method : one of METHODS.
    """

    times: np.ndarray
    mean: np.ndarray
    covariance: np.ndarray
    method: str


def plan_mpgpr(skill: Skill, query, via_times, via_positions, via_covariances):
    """MP-GPR: one dense solve forming only the per-time blocks (MPGPRPosterior adds via-points one at a time)."""
    if via_times.size:
        return condition_checked(skill.prior, query, via_times, via_positions, via_covariances)
    return prior_mean(skill.prior, query), prior_marginal_covariances(skill.prior, query)


def plan_promp(skill: Skill, query, via_times, via_positions, via_covariances):
    """ProMP: the weight distribution conditioned on the via-points, then projected on the query times."""
    model = promp_condition(skill.promp, via_times, via_positions, via_covariances) if via_times.size else skill.promp
    return promp_predict(model, query)


def plan_kmp(skill: Skill, query, via_times, via_positions, via_covariances):
    """KMP: the reference database with the via-points inserted (batch variant, same result as one by one)."""
    model = kmp_condition_batch(skill.kmp, via_times, via_positions, via_covariances) if via_times.size else skill.kmp
    return kmp_predict(model, query)


def plan_gmr(skill: Skill, query, via_times, via_positions, via_covariances):
    """GMR cannot pass through via-points: it ignores them (that is its row in the comparison)."""
    result = gmr(skill.prior.gmm, query)
    return result.mean, result.covariance


#: Planning methods by name. Each takes (skill, query times (N,), via times (n,), positions (n, D),
#: covariances (n, D, D)), all checked, and returns the mean (N, D) and per-time covariance (N, D, D).
PLANNERS = {"mpgpr": plan_mpgpr, "promp": plan_promp, "kmp": plan_kmp, "gmr": plan_gmr}
METHODS = tuple(PLANNERS)


def checked_method(method: str) -> str:
    """``method`` if it names a planner of PLANNERS; raises InputError otherwise."""
    if method not in PLANNERS:
        raise InputError(f"unknown method {method!r}; use one of {', '.join(METHODS)}", field="method", value=method)
    return method


def plan(skill: Skill, method: str, query_times, via_times=(), via_positions=(), via_covariances=None) -> Plan:
    """Trajectory distribution at ``query_times`` (N,) through via-points with ``method``.

    Parameters
    ----------
    method : a name of PLANNERS.
    via_times : (n,) seconds inside the skill's time range; may be empty (the prior is returned).
    via_positions : (n, D) metres.
    via_covariances : None (1e-6 m^2 I each), a scalar, (n,), (n, D) or (n, D, D) m^2.
    """
    planner = PLANNERS[checked_method(method)]
    query = checked_query_times(query_times)
    t_v, y_v, s_v = check_model_via_points(skill.prior, via_times, via_positions, via_covariances, require=False)
    mean, cov = planner(skill, query, t_v, y_v, s_v)
    return Plan(query, mean, cov, method)
