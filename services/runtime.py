"""What every service shares: answering queries with ErrorReply on failure, liveliness, clean shutdown."""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator

import zenoh

from robocell.lfd.errors import RobocellError
from robocell.schemas import ErrorReply, Message
from robocell.schemas.base import Encoded
from robocell.schemas.errors import BusyError
from robocell.schemas.limits import (
    HEAVY_BURST,
    HEAVY_LANE_PENDING,
    HEAVY_LANE_PER_REQUESTER,
    HEAVY_RATE_PER_S,
    QUERY_BURST,
    QUERY_LANE_PENDING,
    QUERY_LANE_PER_REQUESTER,
    QUERY_LANE_WORKERS,
    QUERY_RATE_PER_S,
    REFUSED_REQUEST_COST,
    SAMPLE_BURST,
    SAMPLE_LANE_BYTES,
    SAMPLE_LANE_PENDING,
    SAMPLE_RATE_PER_S,
)
from robocell.services.admission import ANONYMOUS, FairQueue, Lane, expired, request_meta
from robocell.services.zenoh_session import DEFAULT_CELL, Keys, open_session

#: The queues of a queryable (bounds: schemas.limits): ordinary requests, and heavy ones apart.
QUERY_LANE = Lane(
    QUERY_LANE_WORKERS,
    QUERY_LANE_PENDING,
    QUERY_LANE_PER_REQUESTER,
    QUERY_RATE_PER_S,
    QUERY_BURST,
    REFUSED_REQUEST_COST,
)
HEAVY_LANE = Lane(1, HEAVY_LANE_PENDING, HEAVY_LANE_PER_REQUESTER, HEAVY_RATE_PER_S, HEAVY_BURST)
#: The queue of a subscriber whose samples cost (a durable write each): one worker, every publisher alike.
SAMPLE_LANE = Lane(1, SAMPLE_LANE_PENDING, SAMPLE_LANE_PENDING, SAMPLE_RATE_PER_S, SAMPLE_BURST)
#: A subscriber that drops samples says so at most this often, with how many it dropped since.
DROPPED_WARNING_EVERY_S = 1.0

#: The attachment field naming the service that sent a reply.
RESPONDER_FIELD = "service"
#: How long a service waits for its router at start.
STARTUP_TIMEOUT_S = 60.0

log = logging.getLogger("robocell.services")

JSON = zenoh.Encoding.APPLICATION_JSON
JSON_MEDIA_TYPE = str(JSON)


def put_message(session: zenoh.Session, key: str, message: Message) -> None:
    """Publish ``message`` on ``key`` so that it is not dropped under load.

    Zenoh's default congestion control for puts drops a message when the transmission queue is full
    (a burst of demonstrations, a session closed right after its puts). BLOCK makes the put wait for
    room instead, so every put reaches the link in order; a reader that must know it landed asks for
    it afterwards (RobocellClient.confirm_demos).
    """
    session.put(key, message.to_payload(), encoding=JSON, congestion_control=zenoh.CongestionControl.BLOCK)


#: A query handler returns the replies to send: (key expression, message) pairs; a message may come
#: already serialised (Encoded).
Replies = Iterable[tuple[str, Message | Encoded]]
QueryHandler = Callable[[zenoh.Query], Replies]
SampleHandler = Callable[[zenoh.Sample], None]


def encoding_of(message: Message | Encoded) -> zenoh.Encoding:
    """A message's encoding naming its schema (``application/json;robocell.StoreAck``,
    ``application/octet-stream;robocell.RecoveryPath`` for a packed one): what a tap copy carries, so that
    a recorder knows the message without knowing the key."""
    schema = message.schema if isinstance(message, Encoded) else type(message)
    media = message.media_type if isinstance(message, Encoded) else JSON_MEDIA_TYPE
    return _schema_encoding(media, schema)


@functools.lru_cache(maxsize=256)
def _schema_encoding(media: str, schema: type) -> zenoh.Encoding:
    """One Encoding per media type and message class, built once and reused for every reply, as JSON is."""
    return zenoh.Encoding(media).with_schema(f"robocell.{schema.__name__}")


def reply_encoding(message: Message | Encoded) -> zenoh.Encoding:
    """The Zenoh encoding a reply is sent with: JSON, or a packed message's own (:func:`encoding_of`)."""
    packed = isinstance(message, Encoded) and message.media_type != JSON_MEDIA_TYPE
    return encoding_of(message) if packed else JSON


def log_safe(value: object, limit: int = 300) -> str:
    """``value`` as text for one log line: control characters (newlines included) escaped, at most
    ``limit`` characters. Keys and messages come from peers: a newline in them must not forge a line."""
    text = str(value)
    if not text.isprintable():
        text = "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in text)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def query_payload(query: zenoh.Query) -> bytes | None:
    """The query's payload bytes, or None for a plain get."""
    payload = query.payload
    return None if payload is None else payload.to_bytes()


def responder_attachment(service: str) -> bytes:
    """The attachment of every reply a service sends: the service's name (see client.responder_of).

    Anyone on an open bus can write it; under ``--secure`` the router lets only the service's own
    identity reply on its keys (services.security.grants), so there it names who answered.
    """
    return json.dumps({RESPONDER_FIELD: service}).encode()


class Tap:
    """What a service received and answered, published on ``robocell/<cell>/tap/<service>/...``.

    Queries are not samples: a subscriber (the recorder) never sees them. So every service puts a
    copy of each query's payload on ``tap/<service>/query/<key>``, of each reply on
    ``tap/<service>/reply/<reply key>`` and of an error reply on ``tap/<service>/error/<key>``
    (Keys.tap), the encoding naming the message's schema. A wildcard chunk of a query key becomes
    ``~any`` (``*``) or ``~all`` (``**``): a put key has none. A copy that cannot be sent is dropped
    (the service's answer never depends on it).

    Copies are made only while some subscriber matches the service's tap keys: ``listening`` is a
    publisher declared on all of them (never put on), whose matching status Zenoh keeps up to date and
    tells a listener of, so that a service nobody records spends nothing on copies (not even asking).
    A recorder that just subscribed may miss the copies of the few milliseconds its subscription takes
    to reach the service.
    """

    def __init__(self, session: zenoh.Session, keys: Keys, service: str):
        self.session, self.keys, self.service = session, keys, service
        self.listening = session.declare_publisher(f"{keys.root}/tap/{service}/**")
        self._matching = True  # until the listener or the first status says otherwise
        self.matching_listener = self.listening.declare_matching_listener(self._on_matching)
        self._matching = self.listening.matching_status.matching

    def _on_matching(self, status: zenoh.MatchingStatus) -> None:
        self._matching = status.matching

    def recorded(self) -> bool:
        """Whether a subscriber matches this service's tap keys now (the last status Zenoh told)."""
        return self._matching

    def _put(self, direction: str, key: str, payload: bytes, encoding: zenoh.Encoding = JSON) -> None:
        try:
            tap_key = self.keys.tap(self.service, direction, self.keys.relative(str(key)))
            self.session.put(tap_key, payload, encoding=encoding)
        except Exception:  # a tap must never break an answer
            log.debug("tap %s of %s dropped", direction, log_safe(key))

    def query(self, query: zenoh.Query) -> None:
        if self.recorded():
            self._put("query", query.key_expr, query_payload(query) or b"")

    def reply(self, key: str, message: Message | Encoded, payload: bytes) -> None:
        if self.recorded():
            self._put("reply", key, payload, encoding_of(message))

    def error(self, query: zenoh.Query, payload: bytes) -> None:
        if self.recorded():
            self._put("error", query.key_expr, payload, JSON.with_schema("robocell.ErrorReply"))


def answer(
    query: zenoh.Query,
    handler: QueryHandler,
    attachment: bytes | None = None,
    tap: Tap | None = None,
    *,
    drop: bool = True,
) -> None:
    """Run ``handler`` and send its replies (each with ``attachment``); any failure becomes one
    ``reply_err`` with an ErrorReply. A ``tap`` gets a copy of the query and of every reply. With
    ``drop`` the query is dropped at the end (Zenoh's final answer), else the caller drops it.

    Never raises: a service survives any input.
    """
    if tap is not None:
        tap.query(query)
    try:
        for key, message in handler(query):
            payload = message.to_payload()
            query.reply(key, payload, encoding=reply_encoding(message), attachment=attachment)
            if tap is not None:
                tap.reply(key, message, payload)
    except RobocellError as exc:
        log.info("%s: %s (field %s)", log_safe(query.key_expr), log_safe(exc.message), log_safe(exc.field))
        _reply_err(query, ErrorReply.from_exception(exc), tap)
    except Exception as exc:  # a bug, not bad input: log it loudly, answer, keep serving
        log.exception("internal error answering %s", log_safe(query.key_expr))
        _reply_err(query, ErrorReply.from_exception(exc), tap)
    finally:
        if drop:
            query.drop()


def _reply_err(query: zenoh.Query, reply: ErrorReply | bytes, tap: Tap | None = None) -> None:
    payload = reply if isinstance(reply, bytes) else reply.to_payload()
    try:
        query.reply_err(payload, encoding=JSON)
    except Exception:  # the querier may be gone; nothing else to tell
        log.exception("could not send an error reply to %s", log_safe(query.key_expr))
    if tap is not None:
        tap.error(query, payload)


def busy_payload(queue: FairQueue) -> bytes:
    """The ErrorReply a full ``queue`` answers, serialised once: a flood gets thousands of them, and
    each must cost the service as little as possible."""
    error = BusyError(
        f"{queue.name} is busy: it holds at most {queue.lane.max_pending} requests waiting or running, "
        f"{queue.lane.max_per_requester} per requester, and starts at most {queue.lane.rate_per_s:g} a second "
        f"of one requester (bursts of {queue.lane.burst}); retry later",
        field="requester",
    )
    return ErrorReply.from_exception(error).to_payload()


def guarded(handler: SampleHandler, what: str) -> SampleHandler:
    """Wrap a subscriber callback so that bad samples are logged, never raised into Zenoh."""

    def callback(sample: zenoh.Sample) -> None:
        try:
            handler(sample)
        except RobocellError as exc:
            log.warning(
                "%s: dropped sample on %s: %s (field %s)",
                what,
                log_safe(sample.key_expr),
                log_safe(exc.message),
                log_safe(exc.field),
            )
        except Exception:
            log.exception("%s: internal error on sample %s", what, log_safe(sample.key_expr))

    return callback


class DropLog:
    """Counts dropped samples and warns ``what`` with the count at most every DROPPED_WARNING_EVERY_S."""

    def __init__(self, what: str):
        self.what, self._since, self._last = what, 0, -math.inf
        self._lock = threading.Lock()

    def add(self) -> None:
        with self._lock:
            self._since += 1
            now = time.monotonic()
            if now - self._last < DROPPED_WARNING_EVERY_S:
                return
            count, self._since, self._last = self._since, 0, now
        log.warning("%s: %d", self.what, count)


class Service:
    """Base of the three services: declares queryables and subscribers, then the liveliness token.

    Subclasses implement ``declare()`` using ``self.queryable`` and ``self.subscriber``. Every query
    runs on the workers of a bounded, fair queue (services.admission) of its lane, never on Zenoh's
    threads: a requester's flood waits behind its own requests, a full queue answers ``busy`` at once,
    and a request whose deadline passed while it waited is dropped before any work.
    """

    name = "service"

    def __init__(self, session: zenoh.Session, cell: str = DEFAULT_CELL):
        self.session = session
        self.keys = Keys(cell)
        self._declared: list = []
        self._alive_tokens: list = []
        self._alive_keys: list[str] = []
        self._queues: list[FairQueue] = []

    def declare(self) -> None:  # pragma: no cover - every service overrides
        raise NotImplementedError

    def queryable(
        self,
        key: str,
        handler: QueryHandler,
        lane: Lane = QUERY_LANE,
        *,
        heavy: Callable[[zenoh.Query], bool] | None = None,
        also: tuple[str, ...] = (),
    ) -> None:
        """Serve ``key`` with ``handler`` on a queue of ``lane``; queries for which ``heavy`` is true
        go to a queue of their own (HEAVY_LANE), so that they never hold up the light ones. The keys
        ``also`` are served the same way on the same queues (a replica's own key beside the shared one)."""
        attachment = responder_attachment(self.name)
        tap = Tap(self.session, self.keys, self.name)
        self._declared += [tap.listening, tap.matching_listener]
        queue = self._queue(key, lane)
        heavy_queue = self._queue(key + " (heavy)", HEAVY_LANE) if heavy is not None else None
        busy = {queue: busy_payload(queue)} | ({heavy_queue: busy_payload(heavy_queue)} if heavy_queue else {})

        def callback(query: zenoh.Query) -> None:
            requester, deadline = request_meta(query)
            target = heavy_queue if heavy_queue is not None and heavy(query) else queue
            if expired(deadline):
                query.drop()
                return

            def job() -> Callable[[], None]:
                if not expired(deadline):  # else the requester stopped waiting while this waited: no work
                    answer(query, handler, attachment, tap, drop=False)
                return query.drop  # the final answer once the slot is free (the requester may ask again)

            def refused() -> None:  # not tapped: a flood of refusals must stay cheap
                _reply_err(query, busy[target])
                query.drop()

            if not target.submit(requester, job, refused):  # refused now, or later when displaced
                refused()

        for served in (key, *also):
            self._declared.append(self.session.declare_queryable(served, callback))

    def _queue(self, name: str, lane: Lane) -> FairQueue:
        queue = FairQueue(f"{self.name} {name}", lane)
        self._queues.append(queue)
        return queue

    def subscriber(self, key: str, handler: SampleHandler, lane: Lane | None = None) -> None:
        """Handle the samples of ``key``: on Zenoh's thread (light handlers), or with ``lane`` on a queue of
        that lane, so that a flood of costly samples never holds up the queries Zenoh's threads admit; a
        sample the queue has no room for is dropped, and the drops are logged once a second."""
        guarded_handler = guarded(handler, self.name)
        if lane is None:
            self._declared.append(self.session.declare_subscriber(key, guarded_handler))
            return
        queue = self._queue(key + " (samples)", lane)
        dropped = DropLog(f"{self.name}: dropped put samples on {key} (its queue is full)")
        held = [0]  # bytes of the samples queued or being handled
        held_lock = threading.Lock()

        def callback(sample: zenoh.Sample) -> None:
            size = len(sample.payload)
            with held_lock:
                room = held[0] + size <= SAMPLE_LANE_BYTES
                held[0] += size if room else 0
            if not room:
                dropped.add()
                return

            def job() -> None:
                try:
                    guarded_handler(sample)
                finally:
                    with held_lock:
                        held[0] -= size

            if not queue.submit(ANONYMOUS, job):
                with held_lock:
                    held[0] -= size
                dropped.add()

        self._declared.append(self.session.declare_subscriber(key, callback))

    def token(self, key: str) -> None:
        """Declare the liveliness token ``key`` with the service's own one, once everything is declared."""
        self._alive_keys.append(key)

    def start(self) -> Service:
        """Declare everything, then the liveliness tokens that tell others this service is ready."""
        self.declare()
        liveliness = self.session.liveliness()
        self._alive_tokens = [liveliness.declare_token(key) for key in (*self._alive_keys, self.keys.alive(self.name))]
        log.info("%s ready on %s", self.name, self.keys.root)
        return self

    def close(self) -> None:
        """Undeclare the tokens first (others stop sending), finish queued work, then undeclare the rest."""
        for token in self._alive_tokens:
            token.undeclare()
        self._alive_tokens.clear()
        for queue in self._queues:
            queue.close()
        self._queues.clear()
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except Exception:  # the session may already be closed
                pass
        self._declared.clear()

    def __enter__(self) -> Service:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()


@contextlib.contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An Event that SIGINT or SIGTERM sets while the context is open (main thread only)."""
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def run_until_signalled(
    service_factory: Callable[[zenoh.Session], Service], config: zenoh.Config, parent_pid: int | None = None
) -> int:
    """Open a session, start the service, serve until SIGINT or SIGTERM, then shut down cleanly; with
    ``parent_pid``, also once that process is no longer this one's parent (it died, even by SIGKILL, which
    sends its children nothing: a launcher's services must not outlive it and serve beside its successor's)."""
    from threadpoolctl import threadpool_limits

    # Requests are small matrices served concurrently: BLAS threads would only contend for the cores.
    threadpool_limits(limits=1)
    with stop_on_signals() as stop:
        session = open_session(config, timeout=STARTUP_TIMEOUT_S)
        try:
            service = service_factory(session).start()
            print(f"robocell: {service.name} serving {service.keys.root} (Ctrl-C to stop)", file=sys.stderr, flush=True)
            while not stop.wait(0.5):
                if parent_pid is not None and os.getppid() != parent_pid:
                    print(
                        f"robocell: {service.name}: its launcher (pid {parent_pid}) exited", file=sys.stderr, flush=True
                    )
                    break
            service.close()
            print(f"robocell: {service.name} stopped", file=sys.stderr, flush=True)
            return 0
        finally:
            session.close()
