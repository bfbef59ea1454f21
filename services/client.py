"""RobocellClient: typed calls to the skill store, the learner and the recovery service over Zenoh.

Every call either returns validated messages or raises (both errors live in lfd.errors): ServiceError
(carrying the service's ErrorReply, ``.code`` e.g. ``not_found``, ``invalid_via_point``) or
ServiceUnavailableError when no service answered within the timeout.
"""

from __future__ import annotations

import time
from typing import TypeVar

import zenoh

from robocell.lfd.errors import RobocellError
from robocell.schemas import (
    AnomalyEvent,
    Demonstration,
    DemoSummary,
    ErrorReply,
    Message,
    ModelIndex,
    RecoveryPath,
    RecoveryRequest,
    SkillModel,
    StoreAck,
    TrainReply,
    TrainRequest,
)
from robocell.schemas.errors import ServiceError, ServiceUnavailableError
from robocell.services.runtime import JSON
from robocell.services.zenoh_session import DEFAULT_CELL, SERVICE_NAMES, Keys

M = TypeVar("M", bound=Message)

#: Default timeouts in seconds: store and recovery answer in milliseconds, training takes seconds.
QUERY_TIMEOUT_S = 10.0
TRAIN_TIMEOUT_S = 300.0
#: The text of the error reply Zenoh itself gives a query that no queryable answered in time.
ZENOH_TIMEOUT_REPLY = "Timeout"


def error_of(reply_error: zenoh.ReplyError, selector: str = "", timeout: float | None = None) -> RobocellError:
    """The error a ``reply_err`` stands for.

    A service's ErrorReply becomes a ServiceError; Zenoh's own "Timeout" reply (no queryable answered
    within ``timeout`` s) a ServiceUnavailableError; any other payload a ServiceError with code
    ``remote_error`` keeping its text.
    """
    raw = reply_error.payload.to_bytes()
    try:
        reply = ErrorReply.from_payload(raw)
    except Exception:
        text = raw[:2000].decode("utf-8", "replace")
        if text.strip() == ZENOH_TIMEOUT_REPLY:
            return ServiceUnavailableError(
                f"no answer to {selector or 'the query'} within {timeout} s (zenoh: {ZENOH_TIMEOUT_REPLY})",
                field="timeout",
                value=timeout,
            )
        reply = ErrorReply(code="remote_error", message=text)
    return ServiceError(reply)


class RobocellClient:
    """Calls to one cell's services through an open Zenoh session (the caller owns the session)."""

    def __init__(self, session: zenoh.Session, cell: str = DEFAULT_CELL, timeout: float = QUERY_TIMEOUT_S):
        self.session = session
        self.keys = Keys(cell)
        self.timeout = timeout

    # -- plumbing ---------------------------------------------------------------------------------
    def query(
        self, selector: str, reply_type: type[M], payload: Message | bytes | None = None, timeout: float | None = None
    ) -> list[M]:
        """All replies to a get, parsed as ``reply_type``.

        The first reply_err raises: ServiceError for a service's ErrorReply, ServiceUnavailableError
        when a queryable did not answer within the timeout.
        """
        data = payload.to_payload() if isinstance(payload, Message) else payload
        timeout = self.timeout if timeout is None else timeout
        replies = self.session.get(selector, payload=data, encoding=JSON if data is not None else None, timeout=timeout)
        results, error = [], None
        for reply in replies:
            if reply.ok is not None:
                results.append(reply_type.from_payload(reply.ok.payload.to_bytes()))
            elif error is None:
                error = error_of(reply.err, selector, timeout)
        if error is not None:
            raise error
        return results

    def query_one(
        self,
        selector: str,
        reply_type: type[M],
        payload: Message | bytes | None = None,
        timeout: float | None = None,
        service: str = "service",
    ) -> M:
        """The first reply of :meth:`query`; ServiceUnavailableError naming ``service`` when there is none."""
        timeout = self.timeout if timeout is None else timeout
        results = self.query(selector, reply_type, payload, timeout)
        if not results:
            raise ServiceUnavailableError(
                f"no {service} answered {selector} within {timeout} s", field="service", value=service
            )
        return results[0]

    # -- skill store ------------------------------------------------------------------------------
    def put_demo(self, demo: Demonstration, ack: bool = True) -> StoreAck | None:
        """Send a demonstration; with ``ack`` wait until the store has it on disk and return its StoreAck."""
        if not ack:
            self.session.put(self.keys.demo(demo.skill, demo.demo_id), demo.to_payload(), encoding=JSON)
            return None
        return self.query_one(self.keys.demo_ingest(demo.skill, demo.demo_id), StoreAck, demo, service="skill store")

    def list_demos(self, skill: str) -> list[DemoSummary]:
        """Summaries of a skill's demonstrations, oldest first ([] when the skill has none)."""
        summaries = self.query(self.keys.demos(skill), DemoSummary)
        return sorted(summaries, key=lambda s: (s.stored_unix, s.demo_id))

    def demos(self, skill: str) -> list[Demonstration]:
        """Every demonstration of a skill, whole, in one query (the store's ``?full`` listing)."""
        return self.query(self.keys.demos(skill) + "?full", Demonstration)

    def get_demo(self, skill: str, demo_id: str) -> Demonstration:
        return self.query_one(self.keys.demo(skill, demo_id), Demonstration, service="skill store")

    def put_model(self, model: SkillModel) -> StoreAck:
        """Store a model version (acknowledged once durable)."""
        return self.query_one(self.keys.model_ingest(model.skill), StoreAck, model, service="skill store")

    def get_model(self, skill: str, version: int | None = None) -> SkillModel:
        """The latest (or the given) model version of a skill."""
        selector = self.keys.model(skill) + ("" if version is None else f"?version={int(version)}")
        return self.query_one(selector, SkillModel, service="skill store")

    def model_versions(self, skill: str) -> list[int]:
        return self.query_one(self.keys.model(skill) + "?versions", ModelIndex, service="skill store").versions

    # -- learner and recovery ---------------------------------------------------------------------
    def train(self, request: TrainRequest, timeout: float = TRAIN_TIMEOUT_S) -> TrainReply:
        return self.query_one(self.keys.train, TrainReply, request, timeout=timeout, service="learner")

    def recover(self, request: RecoveryRequest, timeout: float | None = None) -> RecoveryPath:
        return self.query_one(self.keys.recovery, RecoveryPath, request, timeout=timeout, service="recovery service")

    def publish_anomaly(self, event: AnomalyEvent) -> None:
        self.session.put(self.keys.anomaly(event.robot), event.to_payload(), encoding=JSON)

    # -- liveliness -------------------------------------------------------------------------------
    def alive_services(self, timeout: float = 2.0) -> set[str]:
        """Names of the services whose liveliness token is currently declared."""
        prefix = self.keys.alive("")
        names = set()
        for reply in self.session.liveliness().get(self.keys.alive("*"), timeout=timeout):
            if reply.ok is not None:
                names.add(str(reply.ok.key_expr)[len(prefix) :])
        return names

    def wait_for_services(self, services=SERVICE_NAMES, timeout: float = 30.0) -> None:
        """Block until every named service is alive; raise ServiceUnavailableError after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            missing = set(services) - self.alive_services(timeout=1.0)
            if not missing:
                return
            if time.monotonic() > deadline:
                raise ServiceUnavailableError(
                    f"services not alive after {timeout} s: {', '.join(sorted(missing))}",
                    field="service",
                    value=sorted(missing),
                )
            time.sleep(0.05)
