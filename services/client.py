"""RobocellClient: typed calls to the skill store, the learner and the recovery service over Zenoh.

Every call either returns validated messages or raises (both errors live in lfd.errors): ServiceError
(carrying the service's ErrorReply, ``.code`` e.g. ``not_found``, ``invalid_via_point``) or
ServiceUnavailableError when no service answered within the timeout.
"""

from __future__ import annotations

import functools
import json
import random
import threading
import time
import uuid
from typing import TypeVar

import zenoh

from robocell.lfd.errors import InputError, RobocellError
from robocell.schemas import (
    AnomalyEvent,
    Demonstration,
    DemoSummary,
    ErrorReply,
    Message,
    ModelIndex,
    RecoveryPath,
    RecoveryRequest,
    SkillIndex,
    SkillModel,
    StoreAck,
    TrainReply,
    TrainRequest,
)
from robocell.schemas.errors import BusyError, ServiceError, ServiceUnavailableError, UntrustedReplyError
from robocell.services.admission import request_attachment
from robocell.services.replicas import LiveReplicas
from robocell.services.runtime import JSON, RESPONDER_FIELD, put_message
from robocell.services.zenoh_session import DEFAULT_CELL, SERVICE_NAMES, Keys

M = TypeVar("M", bound=Message)

#: Default timeouts in seconds: store and recovery answer in milliseconds, training takes seconds.
QUERY_TIMEOUT_S = 10.0
TRAIN_TIMEOUT_S = 300.0
#: First and longest wait before asking again after a ``busy`` answer.
BUSY_BACKOFF_S = 0.005
MAX_BUSY_BACKOFF_S = 0.2
#: Wait before asking again a key whose query the router ended at once (nothing serves it yet).
NO_SERVICE_RETRY_S = 0.1
#: How long a client asks again a key nothing serves, within its timeout: about what a supervisor needs to
#: restart a service (`robocell up`: 1.5-4 s measured), not a training's 300 s timeout.
UNSERVED_WAIT_S = 5.0
#: How long a client leaves out of its turns a recovery replica that did not answer a try in time (s).
SLOW_REPLICA_PASSED_OVER_S = 10.0
#: How long a client asks liveliness whether a service is alive when a listing came back empty (s).
ALIVE_CHECK_S = 1.0
#: The part of a recover's timeout its tries of one replica at a time may use in all (the first gets half of
#: it); the shared key, which every replica serves, keeps the rest.
REPLICA_TRIES_SHARE = 0.5
#: The text of the error reply Zenoh itself gives a query that no queryable answered in time.
ZENOH_TIMEOUT_REPLY = "Timeout"


def responder_of(sample: zenoh.Sample) -> str | None:
    """The service a reply says it comes from (its attachment, services.runtime.responder_attachment)."""
    attachment = sample.attachment
    return None if attachment is None else _responder_named(attachment.to_bytes())


@functools.lru_cache(maxsize=64)
def _responder_named(attachment: bytes) -> str | None:
    """The responder an attachment names: a service sends the same one with every reply, read once here."""
    try:
        responder = json.loads(attachment).get(RESPONDER_FIELD)
    except (ValueError, AttributeError):
        return None
    return responder if isinstance(responder, str) else None


def error_rank(error: RobocellError) -> int:
    """Which error a failed query raises when it got several: a service's own answer first."""
    if isinstance(error, ServiceError):
        return 1 if error.code == "bad_reply" else 0
    return 2 if isinstance(error, UntrustedReplyError) else 3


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

    def __init__(
        self,
        session: zenoh.Session,
        cell: str = DEFAULT_CELL,
        timeout: float = QUERY_TIMEOUT_S,
        unserved_wait: float = UNSERVED_WAIT_S,
    ):
        self.session = session
        self.keys = Keys(cell)
        self.timeout = timeout
        #: How long (s, within each call's timeout) a key nothing serves is asked again (:meth:`query_one`);
        #: 0 for a service's own client, which must answer its requester rather than wait for another service.
        self.unserved_wait = unserved_wait
        #: Who asks, in every request's attachment: the services queue requests per requester.
        self.requester = str(session.info.zid())
        self._replicas: LiveReplicas | None = None
        self._replicas_lock = threading.Lock()
        #: Tries of :meth:`recover` that a replica left without a path, so another was asked.
        self.failovers = 0

    # -- plumbing ---------------------------------------------------------------------------------
    def _replies(self, selector: str, data: bytes | None, timeout: float) -> zenoh.Handler:
        # Every matching queryable gets the query (not only the "best" one, which may be an
        # impostor) and every reply comes back unconsolidated, so that a good answer is never
        # hidden behind a bad one. The attachment tells the services who asks and until when.
        return self.session.get(
            selector,
            payload=data,
            encoding=JSON if data is not None else None,
            timeout=timeout,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,
            attachment=request_attachment(self.requester, time.time() + timeout),
        )

    def query(
        self,
        selector: str,
        reply_type: type[M],
        payload: Message | bytes | None = None,
        timeout: float | None = None,
        *,
        service: str | None = None,
        first: bool = False,
    ) -> list[M]:
        """The good replies to a get, parsed as ``reply_type``.

        Replies are collected until the query ends (every replier done, or ``timeout`` s); with
        ``first`` the first good one ends it. A reply is good when it parses as ``reply_type`` and,
        with ``service`` given, its responder attachment names that service (:func:`responder_of`).
        Error replies and bad ones count only when no good reply came: a ``busy`` answer is retried
        (backing off) while the timeout leaves time; otherwise the first ErrorReply raises
        (ServiceError), else UntrustedReplyError for replies from another responder, else
        ServiceUnavailableError when a queryable did not answer in time. No reply at all is [].
        """
        data = payload.to_payload() if isinstance(payload, Message) else payload
        timeout = self.timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        backoff = BUSY_BACKOFF_S
        while True:
            results, errors = self._collect(selector, reply_type, data, timeout, service, first)
            if results or not errors:
                return results
            error = min(errors, key=error_rank)
            left = deadline - time.monotonic()
            if getattr(error, "code", None) != BusyError.code or left <= backoff:
                raise error
            time.sleep(backoff)
            backoff = min(2 * backoff, MAX_BUSY_BACKOFF_S)
            timeout = deadline - time.monotonic()

    def _collect(
        self, selector: str, reply_type: type[M], data: bytes | None, timeout: float, service: str | None, first: bool
    ) -> tuple[list[M], list[RobocellError]]:
        results: list[M] = []
        errors: list[RobocellError] = []
        for reply in self._replies(selector, data, timeout):
            if reply.ok is None:
                errors.append(error_of(reply.err, selector, timeout))
                continue
            responder = responder_of(reply.ok)
            if service is not None and responder != service:
                errors.append(
                    UntrustedReplyError(
                        f"a reply to {selector} came from {responder!r}, not from the {service}",
                        field="responder",
                        value=responder,
                    )
                )
                continue
            try:
                results.append(reply_type.from_payload(reply.ok.payload.to_bytes()))
            except InputError as exc:
                errors.append(ServiceError(ErrorReply(code="bad_reply", message=exc.message[:2000], field=exc.field)))
                continue
            if first:
                break
        return results, errors

    def query_one(
        self,
        selector: str,
        reply_type: type[M],
        payload: Message | bytes | None = None,
        timeout: float | None = None,
        service: str = "service",
    ) -> M:
        """The first good reply (:meth:`query` with ``first``) from ``service`` (a name of
        SERVICE_NAMES; any responder for another name); ServiceUnavailableError when there is none.

        A query the router ends early with no answer (nothing serves the key: every replica is down, or a
        service is restarting, also one that died while it worked on the query, as a learner mid-training)
        is asked again, every NO_SERVICE_RETRY_S, for ``unserved_wait`` s from the first such end, within
        ``timeout``: a service back by then is answered as if it had never gone (every message here is
        idempotent: a training's request_id stores one version however often it is asked)."""
        timeout = self.timeout if timeout is None else timeout
        expected = service if service in SERVICE_NAMES else None
        started = time.monotonic()
        deadline = started + timeout
        give_up = None  # asking again a key nothing serves until then, set when a query first ends early
        left = timeout  # the first query has the whole timeout (a Zenoh timeout error names it)
        while True:
            asked = time.monotonic()
            results = self.query(selector, reply_type, payload, left, service=expected, first=True)
            if results:
                return results[0]
            now = time.monotonic()
            ended_at_once = now - asked < 0.5 * (deadline - asked)
            if ended_at_once and give_up is None:
                give_up = min(now + self.unserved_wait, deadline)
            if not ended_at_once or now + NO_SERVICE_RETRY_S >= give_up:
                break
            time.sleep(NO_SERVICE_RETRY_S)
            left = deadline - time.monotonic()
            if left <= 0:  # slept past the deadline
                break
        if ended_at_once:
            waited = time.monotonic() - started
            told = (
                f"no {service} serves {selector} (the queries of {waited:.2g} s ended at once with no answer: is "
                "it running, for this cell? On a secure cell, may this identity ask this key?)"
            )
        else:
            told = f"no {service} answered {selector} within {timeout:g} s"
        raise ServiceUnavailableError(told, field="service", value=service)

    # -- skill store ------------------------------------------------------------------------------
    def put_demo(self, demo: Demonstration, ack: bool = True) -> StoreAck | None:
        """Send a demonstration; with ``ack`` wait until the store has it on disk and return its StoreAck."""
        if not ack:
            put_message(self.session, self.keys.demo(demo.skill, demo.demo_id), demo)
            return None
        return self.query_one(self.keys.demo_ingest(demo.skill, demo.demo_id), StoreAck, demo, service="skill_store")

    def list_demos(self, skill: str) -> list[DemoSummary]:
        """Summaries of a skill's demonstrations, oldest first ([] when the skill has none; a store that is
        not alive is ServiceUnavailableError, not an empty skill)."""
        summaries = self.query(self.keys.demos(skill), DemoSummary, service="skill_store")
        if not summaries:
            self._require_alive("skill_store", self.keys.demos(skill))
        return sorted(summaries, key=lambda s: (s.stored_unix, s.demo_id))

    def _require_alive(self, service: str, selector: str) -> None:
        """Raise ServiceUnavailableError when ``service``'s liveliness token is not declared: a listing that
        no store answered (a store restarting) must not read as a listing of nothing."""
        if service not in self.alive_services(timeout=ALIVE_CHECK_S):
            raise ServiceUnavailableError(
                f"no {service} answered {selector}, and none is alive (restarting? is it running, for this cell?)",
                field="service",
                value=service,
            )

    def confirm_demos(self, skill: str, demo_ids, timeout: float | None = None) -> set[str]:
        """The ids of ``demo_ids`` that the store lists, waiting up to ``timeout`` s for all of them.

        Plain puts (``put_demo(..., ack=False)``) are delivered in order but not acknowledged: this is
        how a sender learns what landed. A store that does not answer counts as having none.
        """
        wanted = set(demo_ids)
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            try:
                stored = {summary.demo_id for summary in self.list_demos(skill)}
            except ServiceUnavailableError:
                stored = set()
            if wanted <= stored or time.monotonic() >= deadline:
                return wanted & stored
            time.sleep(0.05)

    def demos(self, skill: str) -> list[Demonstration]:
        """Every demonstration of a skill, whole, in one query (the store's ``?full`` listing); as
        :meth:`list_demos`, a store that is not alive is ServiceUnavailableError."""
        demos = self.query(self.keys.demos(skill) + "?full", Demonstration, service="skill_store")
        if not demos:
            self._require_alive("skill_store", self.keys.demos(skill))
        return demos

    def get_demo(self, skill: str, demo_id: str) -> Demonstration:
        return self.query_one(self.keys.demo(skill, demo_id), Demonstration, service="skill_store")

    def put_model(self, model: SkillModel) -> StoreAck:
        """Store a model version (acknowledged once durable)."""
        return self.query_one(self.keys.model_ingest(model.skill), StoreAck, model, service="skill_store")

    def get_model(self, skill: str, version: int | None = None) -> SkillModel:
        """The latest (or the given) model version of a skill."""
        selector = self.keys.model(skill) + ("" if version is None else f"?version={int(version)}")
        return self.query_one(selector, SkillModel, service="skill_store")

    def skills(self) -> SkillIndex:
        """Every skill of the store with its demonstration count and model versions."""
        return self.query_one(self.keys.skills, SkillIndex, service="skill_store")

    def model_versions(self, skill: str) -> list[int]:
        return self.query_one(self.keys.model(skill) + "?versions", ModelIndex, service="skill_store").versions

    # -- learner and recovery ---------------------------------------------------------------------
    def train(self, request: TrainRequest, timeout: float = TRAIN_TIMEOUT_S) -> TrainReply:
        """Train a new version; a request without ``request_id`` gets one of its own (every learner that
        receives it, and any retry, then stores at most one version for it)."""
        if request.request_id is None:
            request = request.model_copy(update={"request_id": uuid.uuid4().hex})
        return self.query_one(self.keys.train, TrainReply, request, timeout=timeout, service="learner")

    def recover(self, request: RecoveryRequest | bytes, timeout: float | None = None) -> RecoveryPath:
        """A path from one live recovery replica (services.replicas): the next in turn gets the request
        with half of the time left for such tries (REPLICA_TRIES_SHARE of ``timeout`` in all), the next one
        when it gave no path (it died: the router ends a query whose queryable went away; it did not answer
        in time; it answered ``busy``), and when none gave one, or one answered with an error, every replica
        at once on the shared key (:meth:`query_one`, which ranks errors) with the rest of ``timeout``: at
        least half of it, so that replicas that never answer (dead or fake) cost tries but never the call.
        Every try carries the same request, request id included: planning changes nothing, so asking twice
        is harmless.

        Only replies naming the recovery service count, as for :meth:`query`; a replica that answers
        as something else is not asked again while its token lives.
        """
        timeout = self.timeout if timeout is None else timeout
        started = time.monotonic()
        deadline = started + timeout
        tries_end = started + REPLICA_TRIES_SHARE * timeout  # the rest is the shared key's, however many try
        data = request.to_payload() if isinstance(request, Message) else request
        tried = False
        for replica in self.recovery_replicas().order():
            left = tries_end - time.monotonic()
            if left <= 0:
                break
            tried = True
            asked = time.monotonic()
            results, errors = self._collect(
                self.keys.recovery_replica(replica), RecoveryPath, data, left / 2, "recovery", True
            )
            if results:
                return results[0]
            self.failovers += 1
            if time.monotonic() - asked >= 0.9 * left / 2:  # no answer in time: hung, or stopped, not dead
                self.recovery_replicas().pass_over(replica, SLOW_REPLICA_PASSED_OVER_S)
            if any(isinstance(e, UntrustedReplyError) or getattr(e, "code", None) == "bad_reply" for e in errors):
                self.recovery_replicas().shun(replica)
            elif any(isinstance(e, ServiceError) and e.code != BusyError.code for e in errors):
                break  # an answer, but an error reply names no responder: let every replica's answer decide
        left = max(deadline - time.monotonic(), 1e-3) if tried else timeout
        return self.query_one(self.keys.recovery, RecoveryPath, data, timeout=left, service="recovery")

    def recovery_replicas(self) -> LiveReplicas:
        """The live recovery replicas (a liveliness subscriber, declared on first use)."""
        with self._replicas_lock:
            if self._replicas is None:
                self._replicas = LiveReplicas(self.session, self.keys, "recovery", random.Random(self.requester))
            return self._replicas

    def publish_anomaly(self, event: AnomalyEvent) -> None:
        put_message(self.session, self.keys.anomaly(event.robot), event)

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
