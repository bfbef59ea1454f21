"""Learner service: TrainRequest -> demonstrations from the store (one full listing) -> services.training.train_model
-> new model version.

The new SkillModel is stored through the store's acknowledged path (``ingest/models/<skill>``), then
also put on its model key (``skills/<skill>/model``) so that recovery services switch to it at once.
With ``retrain_interval`` set, the learner polls the store and retrains a skill (with the settings of
its latest model) when demonstrations it was not trained on have arrived.
"""

from __future__ import annotations

import logging
import threading

import zenoh

from robocell.lfd.errors import DemonstrationError
from robocell.schemas import Demonstration, DemoSummary, SkillModel, TrainReply, TrainRequest
from robocell.schemas.errors import ConflictError, DeadlineExceededError, NotFoundError, ServiceError
from robocell.schemas.limits import (
    MAX_TRAIN_DEMOS,
    TRAIN_BURST,
    TRAIN_LANE_PENDING,
    TRAIN_LANE_PER_REQUESTER,
    TRAIN_RATE_PER_S,
)
from robocell.services.admission import Lane, expired, request_meta
from robocell.services.client import RobocellClient
from robocell.services.runtime import Replies, Service, put_message, query_payload
from robocell.services.training import train_model, train_reply_of, training_settings
from robocell.services.zenoh_session import DEFAULT_CELL

log = logging.getLogger("robocell.learner")

#: One training runs at a time; a few more may wait, and each requester's are paced (bounds: schemas.limits).
TRAIN_LANE = Lane(1, TRAIN_LANE_PENDING, TRAIN_LANE_PER_REQUESTER, TRAIN_RATE_PER_S, TRAIN_BURST)
#: How often a version conflict (another learner stored the same version first) is retried.
VERSION_RETRIES = 5


class LearnerService(Service):
    name = "learner"

    def __init__(self, session: zenoh.Session, cell: str = DEFAULT_CELL, retrain_interval: float | None = None):
        super().__init__(session, cell)
        self.client = RobocellClient(session, cell, unserved_wait=0.0)  # tell the requester, do not wait
        self.retrain_interval = retrain_interval
        self._train_lock = threading.Lock()  # one training at a time, whichever path asked
        self._stop = threading.Event()
        self._poller: threading.Thread | None = None

    def declare(self) -> None:
        self.queryable(self.keys.train, self._on_train, TRAIN_LANE)
        if self.retrain_interval:
            self._poller = threading.Thread(target=self._poll_for_new_demos, name="learner-retrain", daemon=True)
            self._poller.start()

    def close(self) -> None:
        self._stop.set()
        if self._poller is not None:
            self._poller.join(timeout=10)
        super().close()

    def _on_train(self, query: zenoh.Query) -> Replies:
        request = TrainRequest.from_payload(query_payload(query))
        _requester, deadline = request_meta(query)
        return [(str(query.key_expr), self.train(request, deadline))]

    def train(self, request: TrainRequest, deadline_unix: float | None = None) -> TrainReply:
        """Fetch the demonstrations, learn, store the new version; returns its summary.

        When ``deadline_unix`` (the requester's deadline) passes while the model is being learned, the
        training is given up at its next cancellation point (lfd.skill.learn_skill's ``check``) with
        DeadlineExceededError: nothing is stored, and the learner takes the next request.
        """

        def check() -> None:
            if expired(deadline_unix):
                raise DeadlineExceededError(
                    f"the requester's deadline passed while training {request.skill!r}: training given up",
                    field="deadline_unix",
                    value=deadline_unix,
                )

        with self._train_lock:
            summaries = self._select_demos(request)
            stored = self._trained_already(request, summaries)
            if stored is not None:
                log.info("%s: version %d was trained on the same demos and settings", request.skill, stored.version)
                return train_reply_of(stored, 0.0, already_trained=True)
            demos = self._fetch_demos(request, [summary.demo_id for summary in summaries])
            check()
            model, reply = train_model(request, demos, self._next_version(request.skill), check)
            for _attempt in range(VERSION_RETRIES):
                try:
                    ack = self.client.put_model(model)
                    # Trained already (by another learner, or a retry): the stored version stands and the
                    # answer describes it.
                    if ack.duplicate:
                        model = self.client.get_model(request.skill, ack.version)
                        reply = train_reply_of(model, reply.train_time_s)
                    break
                except ServiceError as exc:
                    if exc.code != ConflictError.code:
                        raise
                # Another learner stored this version first: the same model as the next version.
                version = self._next_version(request.skill)
                model = model.model_copy(update={"version": version})
                reply = reply.model_copy(update={"version": version})
            else:
                raise ConflictError(
                    f"could not store a new version of {request.skill!r} after {VERSION_RETRIES} "
                    "attempts: other learners keep taking the next version",
                    field="version",
                    value=model.version,
                )
            put_message(self.session, self.keys.model(request.skill), model)
            log.info("trained %s version %d on %d demos", request.skill, model.version, len(model.demo_ids))
            return reply

    def _trained_already(self, request: TrainRequest, summaries: list[DemoSummary]) -> SkillModel | None:
        """The skill's latest model when training ``request`` on ``summaries`` would learn it again: the
        same demonstrations in the same order, none stored after the model was (a demonstration id
        names one content, but a quarantined file's id may be stored anew), and the same settings
        (every TrainRequest field but ``request_id`` and ``demo_ids``; the seed makes training
        deterministic). None when there is no such model."""
        try:
            latest = self.client.get_model(request.skill)
        except ServiceError as exc:
            if exc.code != NotFoundError.code:
                raise
            return None
        same_demos = latest.demo_ids == [summary.demo_id for summary in summaries] and all(
            summary.stored_unix <= latest.created_unix for summary in summaries
        )
        if latest.train_request is None or not same_demos:
            return None
        return latest if training_settings(latest.train_request) == training_settings(request) else None

    def _fetch_demos(self, request: TrainRequest, demo_ids: list[str]) -> list[Demonstration]:
        """The demonstrations ``demo_ids`` of the request's skill, in that order, from one full listing."""
        stored = {demo.demo_id: demo for demo in self.client.demos(request.skill)}
        missing = [demo_id for demo_id in demo_ids if demo_id not in stored]
        if missing:  # listed a moment ago; demonstrations are never deleted, so the store lost it
            raise NotFoundError(
                f"the store listed demonstration {missing[0]!r} of {request.skill!r} but did not serve it",
                field="demo_ids",
                value=missing[0],
            )
        return [stored[demo_id] for demo_id in demo_ids]

    def _select_demos(self, request: TrainRequest) -> list[DemoSummary]:
        """The summaries of the demonstrations to train on, in training order."""
        listed = {s.demo_id: s for s in self.client.list_demos(request.skill)}
        if request.demo_ids is not None:
            missing = sorted(set(request.demo_ids) - set(listed))
            if missing:
                raise NotFoundError(
                    f"skill {request.skill!r} has no demonstration {missing[0]!r}", field="demo_ids", value=missing[0]
                )
            return [listed[demo_id] for demo_id in request.demo_ids]
        stored = list(listed.values())
        if not stored:
            raise NotFoundError(
                f"unknown skill {request.skill!r}: the store has no demonstrations for it",
                field="skill",
                value=request.skill,
            )
        if len(stored) < 2:
            raise DemonstrationError(
                f"skill {request.skill!r} has {len(stored)} demonstration; training needs at least 2",
                field="skill",
                value=len(stored),
            )
        return stored[-MAX_TRAIN_DEMOS:]

    def _next_version(self, skill: str) -> int:
        try:
            return max(self.client.model_versions(skill)) + 1
        except ServiceError as exc:
            if exc.code != NotFoundError.code:
                raise
            return 1

    def _poll_for_new_demos(self) -> None:
        while not self._stop.wait(self.retrain_interval):
            try:
                self.retrain_stale_skills()
            except Exception:
                log.exception("retrain poll failed")

    def retrain_stale_skills(self) -> list[TrainReply]:
        """Retrain every skill whose latest model misses some stored demonstrations."""
        replies = []
        for model in self.client.query(self.keys.model("*"), SkillModel, service="skill_store"):
            stored = {s.demo_id for s in self.client.list_demos(model.skill)}
            if stored - set(model.demo_ids) and len(stored) >= 2:
                # One id per stale version: learners that all find it stale train it into one version.
                settings = (model.train_request or TrainRequest(skill=model.skill)).model_copy(
                    update={"demo_ids": None, "request_id": f"retrain-after-v{model.version}"}
                )
                replies.append(self.train(settings))
        return replies
