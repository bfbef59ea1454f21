"""A learned skill and recovery planning: the one entry point services and the cell use.

``learn_skill`` aligns demonstrations, fits the GMM, the MP-GPR hyperparameters and the ProMP baseline;
``plan`` returns a trajectory distribution through via-points with any of the methods of PLANNERS (mpgpr,
mpgpr_pc, promp, kmp, and gmr, which ignores via-points).

Orientations (when the demonstrations carry them) are learned apart from the positions, by the same
methods on their tangent vectors at one reference orientation (lfd.orientation): the positions' model is
exactly the one learned without orientations, and a plan maps the tangent plan back to unit quaternions.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from robocell.lfd.align import AlignedDemos, align_demos, time_grid
from robocell.lfd.checks import all_finite, checked_query_times
from robocell.lfd.demos import Demo
from robocell.lfd.errors import InputError, ModelError, ViaPointError
from robocell.lfd.gmm import GMM, fit_gmm, gmr
from robocell.lfd.kmp import KMPModel, condition_kmp_batch, fit_kmp, predict_kmp
from robocell.lfd.mpgpr import (
    MPGPRPrior,
    checked_model_via_points,
    condition_checked,
    fit_hyperparameters,
    make_prior,
    query_terms,
)
from robocell.lfd.mpgpr_pc import (
    AMPLITUDES,
    CRITERIA,
    DEFAULT_AMPLITUDE,
    DEFAULT_REACH_FRACTION,
    DEFAULT_SCALE_PRIOR,
    LOCAL_SCALE_MIXTURE,
    SCALE_PRIORS,
    PCPrior,
    PCTerm,
    condition_dense,
    demo_pc_term,
    fit_pc_term,
    with_local_mixture,
)
from robocell.lfd.orientation import (
    checked_quaternions,
    exp_map,
    inverse_right_jacobians,
    log_map,
    mean_orientation,
    right_jacobians,
)
from robocell.lfd.promp import ProMPModel, condition_promp, fit_promp, predict_promp
from robocell.lfd.viapoints import checked_via_points

#: The version of :meth:`Skill.to_dict`'s record; :meth:`Skill.from_dict` reads it and every older one (what a
#: record lacks takes its default) and refuses a newer one, which it would misread.
SKILL_FORMAT = 1


@dataclass(frozen=True)
class Skill:
    """Everything needed to plan: MP-GPR prior (GMM, kernels, hyperparameters) and the ProMP baseline.

    Attributes
    ----------
    prior : the MP-GPR prior; its GMM also gives the GMR and KMP baselines.
    promp : ProMP weight distribution fitted on the same aligned demos.
    n_points : length of the alignment grid (the KMP reference database is sampled on it).
    orientation : the orientation model, when the demonstrations carried orientations.
    pc : the demos' mean residual and principal components for the "mpgpr_pc" planner (lfd.mpgpr_pc); None in
        skills stored before that planner existed.
    """

    prior: MPGPRPrior
    promp: ProMPModel
    n_points: int
    orientation: OrientationSkill | None = None
    pc: PCTerm | None = None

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
    def pc_prior(self) -> PCPrior:
        """The mpgpr_pc planner's prior, built once per skill (it keeps its query-grid terms)."""
        return PCPrior(self.prior, self.pc)

    @cached_property
    def kmp(self) -> KMPModel:
        """The KMP baseline: its reference database is the GMR of the prior's GMM on :meth:`grid`. Built on
        first use and kept (two inversions of an N D x N D matrix that every KMP plan would repeat)."""
        grid = self.grid()
        reference = gmr(self.prior.gmm, grid)
        return fit_kmp(grid, reference.mean, reference.covariance)

    def to_dict(self) -> dict:
        """Plain JSON types only; inverse of :meth:`from_dict`. The key "orientation" only when there is one."""
        data = {
            "format": SKILL_FORMAT,
            "duration": self.duration,
            "n_points": int(self.n_points),
            "gmm": self.prior.gmm.to_dict(),
            "kernels": list(self.prior.kernels),
            "lengthscales": self.prior.lengthscales.tolist(),
            "noise": self.prior.noise.tolist(),
            "promp": self.promp.to_dict(),
        }
        if self.pc is not None:
            data["pc"] = self.pc.to_dict()
        if self.orientation is not None:
            data["orientation"] = {
                "reference": self.orientation.reference.tolist(),
                "tangent": self.orientation.tangent.to_dict(),
            }
        return data

    @classmethod
    def from_dict(cls, data: dict) -> Skill:
        if not isinstance(data, dict):
            raise InputError(f"a skill record is a mapping, got {type(data).__name__}", field="parameters", value=None)
        version = data.get("format", SKILL_FORMAT)
        if not (isinstance(version, int) and not isinstance(version, bool) and 1 <= version <= SKILL_FORMAT):
            raise InputError(
                f"skill record format {version!r}: this build reads formats 1..{SKILL_FORMAT}",
                field="format",
                value=version,
            )
        missing = [
            k for k in ("duration", "n_points", "gmm", "kernels", "lengthscales", "noise", "promp") if k not in data
        ]
        if missing:
            raise InputError(f"skill record lacks field {missing[0]!r}", field=missing[0], value=None)
        prior = make_prior(
            GMM.from_dict(data["gmm"]), float(data["duration"]), data["kernels"], data["lengthscales"], data["noise"]
        )
        orientation = None
        if data.get("orientation") is not None:
            part = data["orientation"]
            if not isinstance(part, dict) or "reference" not in part or "tangent" not in part:
                raise InputError(
                    "skill record's orientation needs 'reference' and 'tangent'", field="orientation", value=None
                )
            reference = checked_quaternions("orientation.reference", part["reference"], n=1)[0]
            orientation = OrientationSkill(reference, Skill.from_dict(part["tangent"]))
        pc = None if data.get("pc") is None else PCTerm.from_dict(data["pc"])
        return cls(prior, ProMPModel.from_dict(data["promp"]), int(data["n_points"]), orientation, pc)


@dataclass(frozen=True)
class OrientationSkill:
    """Orientations learned in the tangent space at one reference orientation.

    Attributes
    ----------
    reference : ndarray, shape (4,), the reference orientation q0 (x, y, z, w): the mean of the aligned demos.
    tangent : the Skill (same methods as positions) of the tangent vectors log_q0(q) (3,) rad over time.
    """

    reference: np.ndarray
    tangent: Skill
    #: The learned orientations (no via-orientations) by (method, query times): a positions-only request
    #: would recompute the same orientation prior every time.
    _learned: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def plan(self, method: str, query: np.ndarray, times, rotations, covariances) -> tuple[np.ndarray, np.ndarray]:
        """Orientations (N, 4) and their covariances (N, 3, 3) rad^2 at ``query`` (N,) through the checked
        tangent via-orientations (k,), (k, 3), (k, 3, 3) with ``method``; without via-orientations from a
        small cache (fresh copies each call)."""
        if times.size:
            return self.compute(method, query, times, rotations, covariances)
        key = (method, query.tobytes())
        cached = self._learned.get(key)  # single dict operations: safe from concurrent request threads
        if cached is None:
            cached = self.compute(method, query, times, rotations, covariances)
            if len(self._learned) >= LEARNED_ORIENTATIONS_KEPT:
                self._learned.clear()
            self._learned[key] = cached
        return cached[0].copy(), cached[1].copy()

    def compute(self, method, query, times, rotations, covariances) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`plan` computed every time (no cache)."""
        tangent_mean, tangent_cov = PLANNERS[method](self.tangent, query, times, rotations, covariances)
        orientations = exp_map(tangent_mean, self.reference)
        # The covariance of r at the reference, carried to the rotation vector at each mean: d = J_r(r) (r - mean).
        to_local = right_jacobians(tangent_mean)
        local = to_local @ tangent_cov @ to_local.transpose(0, 2, 1)
        return orientations, 0.5 * (local + local.transpose(0, 2, 1))


#: Learned orientation plans an OrientationSkill keeps (distinct query grids and methods).
LEARNED_ORIENTATIONS_KEPT = 8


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
    learn_orientation: bool = True,
    pc_reach_fraction: float = DEFAULT_REACH_FRACTION,
    check: Callable[[], None] | None = None,
    pc_criterion: str = "adaptation",
    pc_local_mixture=LOCAL_SCALE_MIXTURE,
    pc_amplitude: str = DEFAULT_AMPLITUDE,
    pc_scale_prior: str = DEFAULT_SCALE_PRIOR,
) -> tuple[Skill, dict]:
    """Learn a skill from demonstrations.

    Parameters
    ----------
    demos : at least two demos (times in s, positions in m, or joint angles in rad) of equal dimension.
    n_components : K of the GMM.
    kernels : one kernel name for every component, or K names.
    duration : the aligned time range [0, duration] in seconds; default the reference demo's duration.
    n_points : length of the alignment grid.
    optimise_hyperparameters : maximise the likelihood over lengthscales and noise (else keep the defaults).
    seed : seeds the generator lfd.gmm.fit_gmm gets; its time-bin initialisation, the one used here, draws
        nothing, so a skill does not depend on it (the k-means++ initialisation of fit_gmm does).
    aligned : already aligned demos (skips the DTW step).
    learn_orientation : fit the orientation model when the demos carry orientations.
    pc_reach_fraction : the "mpgpr_pc" planner's reach as a fraction of the duration (lfd.mpgpr_pc; inf: the
        component term correlates the whole motion). Its weights are fitted at that reach.
    check : called between the fit's steps and before every likelihood evaluation of the hyperparameter
        search; whatever it raises ends the learning there (a caller that stopped waiting gives the work up).
    pc_criterion : how the component term's weights are fitted (lfd.mpgpr_pc.CRITERIA, see lfd.mpgpr_pc.fit_pc_term).
    pc_local_mixture : the multipliers of the "mpgpr_pc" local amplitude among which each request's via-points
        choose by their evidence (lfd.mpgpr_pc.chosen_local_scale; NO_MIXTURE: the Gaussian prior).
    pc_amplitude : the leave-one-out predictive that scales the "mpgpr_pc" band ("student" or "gaussian",
        lfd.mpgpr_pc.AMPLITUDES).
    pc_scale_prior : the prior on the "mpgpr_pc" local scale mixture's members (lfd.mpgpr_pc.SCALE_PRIORS:
        "fixed", the inverse-gamma with nu = 1; "dof" or "weights", learned from the demos by empirical Bayes,
        see lfd.mpgpr_pc.fit_pc_term).

    Returns
    -------
    skill : the Skill.
    stats : fit statistics (seconds per step, log-likelihood, iterations, sizes).
    """
    started = time.perf_counter()
    if aligned is None:
        aligned = align_demos(demos, n_points=n_points, duration=duration)  # checks the demos
    t_align = time.perf_counter()
    pc = dict(
        pc_reach_fraction=pc_reach_fraction,
        pc_criterion=pc_criterion,
        pc_local_mixture=pc_local_mixture,
        pc_amplitude=pc_amplitude,
        pc_scale_prior=pc_scale_prior,
    )
    skill, stats = fit_aligned(aligned, n_components, kernels, optimise_hyperparameters, seed, **pc, check=check)
    stats.update(align_s=t_align - started)
    if learn_orientation and aligned.orientations is not None:
        reference = mean_orientation(aligned.orientations.reshape(-1, 4))
        tangents = np.stack([log_map(q, reference) for q in aligned.orientations])
        tangent_aligned = AlignedDemos(times=aligned.times, positions=tangents, reference=aligned.reference)
        tangent, tangent_stats = fit_aligned(
            tangent_aligned, n_components, kernels, optimise_hyperparameters, seed, **pc, check=check
        )
        skill = replace(skill, orientation=OrientationSkill(reference, tangent))
        stats.update({f"orientation_{k}": v for k, v in tangent_stats.items() if not k.startswith("n_")})
    stats.update(total_s=time.perf_counter() - started)
    return skill, stats


def _no_check() -> None:
    pass


def check_pc_options(reach_fraction, criterion, amplitude, scale_prior) -> None:
    """Refuse, by the name the caller gave it, an "mpgpr_pc" option that the fit would refuse (or misread)
    only after the GMM and hyperparameter fits, and in its own terms (a reach in seconds)."""
    if isinstance(reach_fraction, bool) or not isinstance(reach_fraction, (int, float)) or not reach_fraction > 0:
        raise InputError(
            f"pc_reach_fraction must be a positive fraction of the duration (or inf), got {reach_fraction!r}",
            field="pc_reach_fraction",
            value=reach_fraction,
        )
    for name, value, allowed in (
        ("pc_criterion", criterion, CRITERIA),
        ("pc_amplitude", amplitude, tuple(AMPLITUDES)),
        ("pc_scale_prior", scale_prior, SCALE_PRIORS),
    ):
        if value not in allowed:
            raise InputError(f"{name} must be one of {', '.join(allowed)}; got {value!r}", field=name, value=value)


def fit_aligned(
    aligned: AlignedDemos,
    n_components: int,
    kernels: str | list[str],
    optimise_hyperparameters: bool,
    seed: int,
    pc_reach_fraction: float = DEFAULT_REACH_FRACTION,
    pc_criterion: str = "adaptation",
    pc_local_mixture=LOCAL_SCALE_MIXTURE,
    pc_amplitude: str = DEFAULT_AMPLITUDE,
    pc_scale_prior: str = DEFAULT_SCALE_PRIOR,
    *,
    check: Callable[[], None] | None = None,
) -> tuple[Skill, dict]:
    """The Skill (GMM, MP-GPR prior and hyperparameters, ProMP) of aligned demos, and fit statistics.
    ``check`` runs between the steps and at every likelihood evaluation (see :func:`learn_skill`)."""
    check = check or _no_check
    check_pc_options(pc_reach_fraction, pc_criterion, pc_amplitude, pc_scale_prior)
    started = time.perf_counter()
    data = aligned.stacked()
    check()
    gmm = fit_gmm(data, n_components, rng=np.random.default_rng(seed))
    check()
    t_gmm = time.perf_counter()
    prior = make_prior(gmm, aligned.duration, kernels)
    stats = {
        "n_demos": int(aligned.positions.shape[0]),
        "n_points": int(aligned.times.size),
        "duration_s": aligned.duration,
    }
    if optimise_hyperparameters:
        fit = fit_hyperparameters(prior, aligned.times, aligned.positions, check=check)
        prior = fit.prior
        stats.update(log_likelihood=fit.log_likelihood, iterations=fit.iterations, converged=fit.converged)
    t_hyper = time.perf_counter()
    check()
    promp = fit_promp(aligned.times, aligned.positions, duration=aligned.duration)
    check()
    t_promp = time.perf_counter()
    reach = pc_reach_fraction * aligned.duration
    if optimise_hyperparameters:
        pc, pc_fit = fit_pc_term(
            prior,
            aligned.times,
            aligned.positions,
            reach,
            pc_criterion,
            pc_amplitude,
            pc_local_mixture,
            pc_scale_prior,
        )
        stats.update({f"pc_{k}": v for k, v in pc_fit.items()})
    else:
        pc = demo_pc_term(prior, aligned.times, aligned.positions, reach=reach)
    pc = with_local_mixture(pc, pc_local_mixture)
    finished = time.perf_counter()
    stats.update(
        gmm_s=t_gmm - started, hyperparameters_s=t_hyper - t_gmm, promp_s=t_promp - t_hyper, pc_s=finished - t_promp
    )
    return Skill(prior, promp, int(aligned.times.size), pc=pc), stats


@dataclass(frozen=True)
class Plan:
    """A planned trajectory distribution.

    Attributes
    ----------
    times : ndarray, shape (N,), seconds.
    mean : ndarray, shape (N, D), in the demonstrations' units (metres; radians for a joint-space skill).
    covariance : ndarray, shape (N, D, D), those units squared (m^2): the method's predictive covariance of the
        trajectory (for MP-GPR and ProMP without the via-points' observation noise).
    method : one of METHODS.
    orientations : ndarray, shape (N, 4), or None: mean orientations, unit quaternions (x, y, z, w),
        continuous in sign; None when the skill has no orientation model.
    orientation_covariance : ndarray, shape (N, 3, 3), rad^2, or None: covariance of the rotation vector d
        of the orientation error at each mean orientation q (the orientation is q Exp(d)).
    """

    times: np.ndarray
    mean: np.ndarray
    covariance: np.ndarray
    method: str
    orientations: np.ndarray | None = None
    orientation_covariance: np.ndarray | None = None


def plan_mpgpr(skill: Skill, query, via_times, via_positions, via_covariances):
    """MP-GPR: one solve forming only the per-time blocks (lfd.mpgpr.condition_checked; MPGPRPosterior adds
    via-points one at a time); without via-points the prior, kept per query grid."""
    if via_times.size:
        return condition_checked(skill.prior, query, via_times, via_positions, via_covariances)
    _, mean, cov = query_terms(skill.prior, query)  # kept per grid (read-only): the caller gets copies
    return mean.copy(), cov.copy()


def plan_mpgpr_pc(skill: Skill, query, via_times, via_positions, via_covariances):
    """MP-GPR plus the demos' principal components (lfd.mpgpr_pc): one dense solve; PCPosterior adds
    via-points one at a time."""
    if skill.pc is None:
        raise ModelError(
            "this skill was learned before the mpgpr_pc planner existed and has no principal components; "
            "learn it again or plan with mpgpr",
            field="method",
            value="mpgpr_pc",
        )
    return condition_dense(skill.pc_prior, query, via_times, via_positions, via_covariances)


def plan_promp(skill: Skill, query, via_times, via_positions, via_covariances):
    """ProMP: the weight distribution conditioned on the via-points, then projected on the query times."""
    model = condition_promp(skill.promp, via_times, via_positions, via_covariances) if via_times.size else skill.promp
    return predict_promp(model, query)


def plan_kmp(skill: Skill, query, via_times, via_positions, via_covariances):
    """KMP: the reference database with the via-points inserted (batch variant, same result as one by one)."""
    model = condition_kmp_batch(skill.kmp, via_times, via_positions, via_covariances) if via_times.size else skill.kmp
    return predict_kmp(model, query)


def plan_gmr(skill: Skill, query, via_times, via_positions, via_covariances):
    """GMR cannot pass through via-points: it ignores them (that is its row in the comparison)."""
    result = gmr(skill.prior.gmm, query)
    return result.mean, result.covariance


#: Planning methods by name. Each takes (skill, query times (N,), via times (n,), positions (n, D),
#: covariances (n, D, D)), all checked, and returns the mean (N, D) and per-time covariance (N, D, D).
PLANNERS = {"mpgpr": plan_mpgpr, "mpgpr_pc": plan_mpgpr_pc, "promp": plan_promp, "kmp": plan_kmp, "gmr": plan_gmr}
METHODS = tuple(PLANNERS)


def checked_method(method: str) -> str:
    """``method`` if it names a planner of PLANNERS; raises InputError otherwise."""
    if method not in PLANNERS:
        raise InputError(f"unknown method {method!r}; use one of {', '.join(METHODS)}", field="method", value=method)
    return method


def plan(
    skill: Skill,
    method: str,
    query_times,
    via_times=(),
    via_positions=(),
    via_covariances=None,
    *,
    orientation_times=(),
    via_orientations=(),
    orientation_covariances=None,
) -> Plan:
    """Trajectory distribution at ``query_times`` (N,) through via-points with ``method``.

    Position and orientation via-points are two lists, each with its own times: a via-pose that gives both
    appears in both at the same time.

    Parameters
    ----------
    method : a name of PLANNERS (``gmr`` is the learned mean and ignores the via-points).
    query_times : (N,) seconds, flattened; times outside the skill's time range are extrapolated by the model,
        not refused (the GMR mean and kernels extend; mpgpr_pc's mean residual and components are held at
        their values at the range's ends).
    via_times : (n,) seconds inside the skill's time range, or outside it by at most
        lfd.viapoints.TIME_RANGE_TOLERANCE of the duration; may be empty (the prior is returned). The path
        passes a via-point only where ``query_times`` reach it.
    via_positions : (n, D) in the demonstrations' units (metres for positions, radians for joint angles).
    via_covariances : None (1e-6 m^2 I each), a scalar, (n,), (n, D) or (n, D, D) m^2.
    orientation_times : (k,) seconds of the via-orientations (a skill with an orientation model only).
    via_orientations : (k, 4) unit quaternions (x, y, z, w).
    orientation_covariances : None (1e-6 rad^2 I each), a scalar, (k,), (k, 3) or (k, 3, 3) rad^2: covariance
        of the rotation vector d of the orientation q_v Exp(d) the path must pass.
    """
    planner = PLANNERS[checked_method(method)]
    query = checked_query_times(query_times)
    t_v, y_v, s_v = checked_model_via_points(skill.prior, via_times, via_positions, via_covariances, require=False)
    t_o, r_o, s_o = checked_via_orientations(skill, orientation_times, via_orientations, orientation_covariances)
    mean, cov = planner(skill, query, t_v, y_v, s_v)
    _check_finite_plan(method, "via_points", t_v, mean, cov)
    if skill.orientation is None:
        return Plan(query, mean, cov, method)
    orientations, orientation_covariance = skill.orientation.plan(method, query, t_o, r_o, s_o)
    _check_finite_plan(method, "via_orientations", t_o, orientations, orientation_covariance)
    return Plan(query, mean, cov, method, orientations, orientation_covariance)


def _check_finite_plan(method: str, field: str, times: np.ndarray, *arrays: np.ndarray) -> None:
    """A numerical failure is an error, never a NaN path: ModelError naming ``field`` (the via-points at
    ``times`` (n,) s, or the skill itself when there are none) unless every entry of ``arrays`` is finite."""
    if all(all_finite(array) for array in arrays):
        return
    if times.size == 0:
        raise ModelError(
            f"{method} gave a path that is not finite with no via-points: the model is degenerate",
            field="skill",
            value=method,
        )
    raise ModelError(
        f"{method} gave a path that is not finite for the {field} at these times: they are too far out for "
        "floating point, or their covariances too small",
        field=field,
        value=times.tolist(),
    )


#: Via-orientations farther than this from the skill's reference orientation (rad) are refused: the tangent
#: chart at the reference degenerates at pi.
MAX_TANGENT_ANGLE = np.pi - 1e-2


def checked_via_orientations(skill: Skill, times, orientations, covariances=None):
    """Via-orientations as tangent targets at the skill's reference: times (k,), rotation vectors (k, 3) rad and
    covariances (k, 3, 3) rad^2 carried there from each via-orientation's own tangent space.

    Raises
    ------
    ViaPointError naming ``via_orientations[j]`` and the offending field.
    """
    times = np.asarray(times, dtype=float).reshape(-1)
    quaternions = np.asarray(orientations, dtype=float)
    if times.size == 0 and quaternions.size == 0:
        return times, np.empty((0, 3)), np.empty((0, 3, 3))
    if skill.orientation is None:
        raise ViaPointError(
            "via-orientations given, but the skill was learned without orientations",
            field="via_orientations",
            value=int(times.size),
        )
    count = len(quaternions) if quaternions.ndim > 1 else 1
    if times.size == 0 or (quaternions.ndim > 1 and count != times.size):  # which list is short, not a shape
        raise ViaPointError(
            f"{count} via-orientations but {times.size} orientation_times: give one time per via-orientation",
            field="orientation_times",
            value=int(times.size),
        )
    try:
        quaternions = checked_quaternions("via_orientations.orientation", quaternions, n=times.size)
        t_o, _, s_o = checked_via_points(
            times, np.zeros((times.size, 3)), covariances, n_dims=3, time_range=skill.time_range
        )
    except InputError as exc:
        field = (exc.field or "via_orientations").replace("via_points", "via_orientations")
        message = exc.message.replace("via-point", "via-orientation")
        raise ViaPointError(message, field=field, value=exc.value) from None
    tangents = log_map(quaternions, skill.orientation.reference)
    angles = np.linalg.norm(tangents, axis=1)
    far = np.flatnonzero(angles > MAX_TANGENT_ANGLE)
    if far.size:
        j = int(far[0])
        raise ViaPointError(
            f"via-orientation {j} is {np.degrees(angles[j]):.1f} deg from the skill's reference orientation; "
            f"at most {np.degrees(MAX_TANGENT_ANGLE):.1f} deg can be planned",
            field=f"via_orientations[{j}].orientation",
            value=quaternions[j].tolist(),
        )
    jacobians = inverse_right_jacobians(tangents)
    return t_o, tangents, jacobians @ s_o @ jacobians.transpose(0, 2, 1)
