"""The one training path: a TrainRequest and its demonstrations -> a SkillModel and the TrainReply.

The learner service calls it on the demonstrations it fetched from the store; the cell's in-process link
(cell_sim.story.InProcessLink) on the ones it holds. Both get the same model and the same reply.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from robocell.lfd.errors import InputError, ModelError, RobocellError
from robocell.lfd.skill import learn_skill
from robocell.schemas import Demonstration, SkillModel, TrainReply, TrainRequest
from robocell.schemas.errors import LimitExceededError
from robocell.schemas.limits import MAX_TRAIN_GRID_X_DIM, MAX_TRAIN_WORK
from robocell.services.convert import demo_of, learn_options, skill_model_of, skill_of


def check_training_budget(request: TrainRequest, demos: Sequence[Demonstration]) -> None:
    """Raise LimitExceededError when a training would take more than the bounds of schemas.limits
    allow: time grows with the cube of n_points x D (factorisations) and linearly with the demos."""
    dim = demos[0].dim if demos else 0
    grid_x_dim, work = request.n_points * dim, request.n_points * len(demos) * dim
    if grid_x_dim > MAX_TRAIN_GRID_X_DIM:
        raise LimitExceededError(
            f"n_points {request.n_points} x {dim} dimensions = {grid_x_dim} exceeds the training bound "
            f"MAX_TRAIN_GRID_X_DIM = {MAX_TRAIN_GRID_X_DIM}",
            field="n_points",
            value=request.n_points,
        )
    if work > MAX_TRAIN_WORK:
        raise LimitExceededError(
            f"n_points {request.n_points} x {len(demos)} demonstrations x {dim} dimensions = {work} exceeds "
            f"the training bound MAX_TRAIN_WORK = {MAX_TRAIN_WORK}; train on fewer demonstrations (demo_ids) "
            "or a coarser grid",
            field="n_points",
            value=request.n_points,
        )


def train_model(
    request: TrainRequest,
    demos: Sequence[Demonstration],
    version: int = 1,
    check: Callable[[], None] | None = None,
) -> tuple[SkillModel, TrainReply]:
    """Learn ``request.skill`` from ``demos`` with the request's settings, as model version ``version``.
    ``check`` runs at lfd.skill.learn_skill's cancellation points: what it raises ends the training.

    Returns the SkillModel (``demo_ids`` in the order of ``demos``) and its TrainReply, whose
    ``train_time_s`` is the time spent learning. A numerical failure on the demonstrations (overflow, a
    failed factorisation or warping) and a learned model that does not validate (parameters that
    overflowed on extreme demonstrations, or that does not read back as lfd.skill.Skill) raise ModelError, not an
    internal error.
    """
    check_training_budget(request, demos)
    started = time.perf_counter()
    demo_ids = [demo.demo_id for demo in demos]
    try:
        skill, stats = learn_skill([demo_of(demo) for demo in demos], **learn_options(request), check=check)
    except RobocellError:
        raise
    except (ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
        raise ModelError(
            f"training {request.skill!r} on {len(demo_ids)} demonstrations failed: {type(exc).__name__}: {exc}",
            field="demo_ids",
            value=demo_ids,
        ) from exc
    try:
        model = skill_model_of(skill, stats, name=request.skill, version=version, demo_ids=demo_ids, request=request)
        skill_of(model)  # read back as the recovery service will: a model no service could plan with is not stored
    except InputError as exc:
        raise ModelError(
            f"the model learned for {request.skill!r} is invalid: {exc.message}", field=exc.field, value=exc.value
        ) from exc
    return model, train_reply_of(model, time.perf_counter() - started)


def training_settings(request: TrainRequest) -> dict:
    """What of a TrainRequest decides the model learned from given demonstrations: every field but the
    request's name (``request_id``) and which demonstrations (``demo_ids``, compared as the model's)."""
    return request.model_dump(exclude={"request_id", "demo_ids"})


def train_reply_of(model: SkillModel, train_time_s: float, already_trained: bool = False) -> TrainReply:
    """The TrainReply summarising a stored model version (``already_trained``: nothing was trained, the
    version was stored for an identical training before)."""
    return TrainReply(
        skill=model.skill,
        version=model.version,
        demo_ids=model.demo_ids,
        n_components=model.n_components,
        kernels=model.kernels,
        time_range=model.time_range,
        fit_statistics=model.fit_statistics,
        train_time_s=train_time_s,
        already_trained=already_trained,
    )
