"""Conversions between wire messages (schemas) and lfd objects; the only place that knows both."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import orjson

from robocell.lfd.checks import all_finite
from robocell.lfd.demos import Demo
from robocell.lfd.errors import InputError, ModelError, RobocellError, describe
from robocell.lfd.orientation import continuous
from robocell.lfd.skill import Plan, Skill
from robocell.schemas import Demonstration, JointTrajectory, Message, RecoveryPath, SkillModel, TrainRequest
from robocell.schemas.base import Encoded, frozen_array
from robocell.schemas.packed import PACKED_MEDIA_TYPE, complete_fields, pack, packed_doubles


def demo_of(message: Demonstration) -> Demo:
    """The lfd Demo of a Demonstration (name = demo id); the message checked its orientations unit."""
    orientations = message.orientations_array()
    if orientations is not None:
        orientations = continuous(orientations / np.linalg.norm(orientations, axis=1, keepdims=True))
    return Demo(message.times_array(), message.positions_array(), message.demo_id, orientations)


def demonstration_of(
    demo: Demo, skill: str, demo_id: str | None = None, source: str = "unknown", metadata: dict | None = None
) -> Demonstration:
    """A Demonstration message of an lfd Demo; the demo id defaults to the demo's name (file stem).

    Raises InputError naming the field (a demo id from a file name that is no name says to rename the file)."""
    named = demo_id or Path(demo.name).stem or "demo"
    fields = dict(skill=skill, demo_id=named, times=demo.times, positions=demo.positions)
    fields.update(orientations=demo.orientations, source=source, metadata=metadata or {})
    try:
        return Demonstration.from_data(fields)
    except InputError as exc:
        if demo_id is not None or exc.field != "demo_id":
            raise
        raise type(exc)(
            f"{exc.message}; the demo id is taken from the file's name: rename the file",
            field="demo_id",
            value=named,
        ) from None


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
    """The lfd Skill a SkillModel embeds; InputError (field ``parameters`` or the part that fails) when its
    parameters do not describe one."""
    try:
        return Skill.from_dict(model.parameters)
    except RobocellError:
        raise
    except (TypeError, KeyError, ValueError, AttributeError, IndexError) as exc:  # a part of the wrong kind
        raise InputError(
            f"model {model.skill} version {model.version}: its parameters describe no skill "
            f"({type(exc).__name__}: {exc})",
            field="parameters",
            value=describe(model.parameters),
        ) from None


def _recovery_path_fields(plan: Plan, arrays=frozen_array, check: bool = True, **meta) -> dict:
    """The RecoveryPath fields of ``plan``: its arrays, each passed through ``arrays`` (read-only views by
    default: the plan's own arrays stay as they are), plus ``meta`` (the other fields).

    lfd's Plan contract fixes the shapes, so only finiteness is checked here (a numerical failure must
    not leave as a path; ``check=False`` for a caller that checks the written arrays itself): full
    validation of ~2,600 floats would cost a fifth of a round trip.
    """
    if check:
        check_plan_finite(plan)
    fields = dict(meta)
    for name in RecoveryPath.array_fields:
        values = getattr(plan, name)
        fields[name] = None if values is None else arrays(values)
    fields.update(method=plan.method, compute_time_ms=float(meta["compute_time_ms"]))
    return fields


def check_plan_finite(plan: Plan) -> None:
    """Raise ModelError naming the first of the plan's arrays (a RecoveryPath field) with a non-finite value,
    and how many it has."""
    for name in RecoveryPath.array_fields:
        values = getattr(plan, name)
        if values is not None and not all_finite(values):
            raise ModelError(
                f"the {plan.method} plan has non-finite values in its {name}",
                field=name,
                value=int(np.count_nonzero(~np.isfinite(values))),
            )


def recovery_path_of(
    plan: Plan,
    *,
    skill: str,
    model_version: int,
    compute_time_ms: float,
    request_id: str | None = None,
    via_time_tolerance_s: float | None = None,
    joint_trajectory: JointTrajectory | None = None,
) -> RecoveryPath:
    """The RecoveryPath message of an lfd Plan (its arrays read-only views of the plan's)."""
    fields = _recovery_path_fields(
        plan,
        skill=skill,
        model_version=model_version,
        compute_time_ms=compute_time_ms,
        request_id=request_id,
        via_time_tolerance_s=via_time_tolerance_s,
        joint_trajectory=joint_trajectory,
    )
    return RecoveryPath.model_construct(**fields)


def recovery_path_payload(plan: Plan, reply_encoding: str = "json", **meta) -> Encoded:
    """The payload of :func:`recovery_path_of` (``meta``: its keywords) written straight from the plan's
    arrays: JSON, or with ``reply_encoding="packed"`` the packed encoding (schemas.packed: the arrays as
    raw doubles after a JSON header of the other fields).

    The same fields (the RecoveryPath model's, with its defaults) and the same values: orjson writes each
    float of an array as its shortest round-trip text without making a Python float of it, which the
    message's own writer (``tolist`` and pydantic's) costs about twice over.
    """
    if reply_encoding == "packed":
        # The arrays only pass through here (pack writes them); their doubles are checked once, all together,
        # in the payload: one pass instead of one per array.
        fields = _recovery_path_fields(plan, arrays=_as_given, check=False, **meta)
        payload = pack(RecoveryPath, fields, _nested_message)
        if not all_finite(packed_doubles(payload)):
            check_plan_finite(plan)
        return Encoded(RecoveryPath, payload, PACKED_MEDIA_TYPE)
    fields = _recovery_path_fields(plan, arrays=_contiguous, **meta)
    payload = orjson.dumps(
        complete_fields(RecoveryPath, fields), default=_nested_message, option=orjson.OPT_SERIALIZE_NUMPY
    )
    return Encoded(RecoveryPath, payload)


def _as_given(values: np.ndarray) -> np.ndarray:
    return values


def _contiguous(values: np.ndarray) -> np.ndarray:
    """A C-ordered float64 array, what orjson writes (a view when the plan's array is one already)."""
    return np.ascontiguousarray(values, dtype=float)


def _nested_message(value):
    """orjson's fallback: a nested message (the joint trajectory) as its JSON-ready mapping."""
    if isinstance(value, Message):
        return value.model_dump(mode="json")
    raise TypeError(f"cannot write {type(value).__name__} into a RecoveryPath payload")
