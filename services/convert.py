"""Conversions between wire messages (schemas) and lfd objects; the only place that knows both."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from robocell.lfd.demos import Demo
from robocell.lfd.errors import ModelError
from robocell.lfd.orientation import continuous
from robocell.lfd.skill import Plan, Skill
from robocell.schemas import Demonstration, RecoveryPath, SkillModel, TrainRequest


def demo_of(message: Demonstration) -> Demo:
    """The lfd Demo of a Demonstration (name = demo id); the message checked its orientations unit."""
    orientations = message.orientations_array()
    if orientations is not None:
        orientations = continuous(orientations / np.linalg.norm(orientations, axis=1, keepdims=True))
    return Demo(message.times_array(), message.positions_array(), message.demo_id, orientations)


def demonstration_of(
    demo: Demo, skill: str, demo_id: str | None = None, source: str = "unknown", metadata: dict | None = None
) -> Demonstration:
    """A Demonstration message of an lfd Demo; the demo id defaults to the demo's name (file stem)."""
    demo_id = demo_id or Path(demo.name).stem or "demo"
    return Demonstration(
        skill=skill,
        demo_id=demo_id,
        times=demo.times,
        positions=demo.positions,
        orientations=demo.orientations,
        source=source,
        metadata=metadata or {},
    )


def _numbers(stats: dict) -> dict[str, float]:
    """Fit statistics as floats (booleans as 0/1), dropping anything that is not a finite number."""
    out = {}
    for key, value in stats.items():
        if isinstance(value, (bool, int, float, np.number)) and np.isfinite(float(value)):
            out[str(key)] = float(value)
    return out


def skill_model_of(
    skill: Skill, stats: dict, *, name: str, version: int, demo_ids: list[str], request: TrainRequest | None = None
) -> SkillModel:
    """The SkillModel record of a learned skill: lfd's ``to_dict()`` plus a readable summary."""
    parameters = skill.to_dict()
    # Validated like any received model: a learned skill with non-finite parameters raises InputError.
    return SkillModel.from_data(
        dict(
            skill=name,
            version=version,
            created_unix=time.time(),
            demo_ids=demo_ids,
            n_components=len(parameters["kernels"]),
            dim=skill.n_outputs,
            kernels=parameters["kernels"],
            lengthscales=parameters["lengthscales"],
            noise=parameters["noise"],
            time_range=skill.time_range,
            n_points=skill.n_points,
            fit_statistics=_numbers(stats),
            train_request=request,
            parameters=parameters,
            orientation_reference=None if skill.orientation is None else parameters["orientation"]["reference"],
        )
    )


def learn_options(request: TrainRequest) -> dict:
    """The keyword arguments of lfd.skill.learn_skill a TrainRequest asks for."""
    return dict(
        n_components=request.n_components,
        kernels=request.kernels,
        duration=request.duration,
        n_points=request.n_points,
        optimise_hyperparameters=request.fit_hyperparameters,
        seed=request.seed,
        learn_orientation=request.orientation,
    )


def skill_of(model: SkillModel) -> Skill:
    """The lfd Skill a SkillModel embeds."""
    return Skill.from_dict(model.parameters)


def recovery_path_of(
    plan: Plan,
    *,
    skill: str,
    model_version: int,
    compute_time_ms: float,
    request_id: str | None = None,
    via_time_tolerance_s: float | None = None,
) -> RecoveryPath:
    """The RecoveryPath message of an lfd Plan.

    lfd's Plan contract fixes the shapes, so only finiteness is checked here (a numerical failure must
    not leave as a path); full validation of ~1,300 floats would cost a fifth of a round trip.
    """
    for name in ("times", "mean", "covariance", "orientations", "orientation_covariance"):
        values = getattr(plan, name)
        if values is not None and not np.all(np.isfinite(values)):
            raise ModelError(
                f"the {plan.method} plan has non-finite values in its {name}",
                field=name,
                value=int(np.count_nonzero(~np.isfinite(values))),
            )
    return RecoveryPath.model_construct(
        skill=skill,
        method=plan.method,
        model_version=model_version,
        times=plan.times.tolist(),
        mean=plan.mean.tolist(),
        covariance=plan.covariance.tolist(),
        compute_time_ms=float(compute_time_ms),
        request_id=request_id,
        orientations=None if plan.orientations is None else plan.orientations.tolist(),
        orientation_covariance=None if plan.orientation_covariance is None else plan.orientation_covariance.tolist(),
        via_time_tolerance_s=via_time_tolerance_s,
    )
