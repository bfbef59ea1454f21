"""Bounded, fair work for queryables: who asked, until when, and whether there is room.

Every request a RobocellClient sends carries an attachment naming its requester (the Zenoh session id)
and its deadline (unix seconds); a service queues each request per requester and its workers take the
requesters in turn, so one requester's flood waits behind its own requests, not in front of others'.
Each requester also has a token bucket per queue (a rate and a burst, schemas.limits): when a
requester already has its share waiting, has used up its rate, or the queue is full, the request is
answered ``busy`` at once instead of growing a queue; a request whose deadline has passed is dropped
unanswered before any work (nobody waits for it any more).

The requester name is what the requester says: Zenoh 1.10 tells a queryable nothing about who sent a
query (``Query.source_info`` is empty unless the querier fills it in, with whatever it likes; the
authenticated user of a ``--secure`` session stays in the router). A peer that invents a new name
per request gets only ``NEW_REQUESTERS_PER_S`` new names a second told apart; beyond that its names
share the ``anonymous`` requester's share and bucket, and the queue as a whole bounds the rest.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass

import pydantic_core
import zenoh

from robocell.schemas.limits import MAX_ATTACHMENT_BYTES, MAX_TRACKED_REQUESTERS, NEW_REQUESTERS_PER_S

log = logging.getLogger("robocell.services")

#: Attachment fields of a request.
REQUESTER_FIELD = "requester"
DEADLINE_FIELD = "deadline_unix"
#: The requester of a request without (a readable) attachment: plain Zenoh clients share this one.
ANONYMOUS = "anonymous"
#: Longest requester name kept (longer ones are cut).
MAX_REQUESTER_CHARS = 64


#: How fast a requester's past use of the workers is forgotten (s; exp(-age / this)): a requester's turn
#: comes by what it used over the last few seconds.
USAGE_DECAY_S = 2.0

#: A queued job: runs on a worker, may return what to do once its slot is free again.
Job = Callable[[], Callable[[], None] | None]


def request_attachment(requester: str, deadline_unix: float) -> bytes:
    """What a client attaches to a request: who asks, and until when it waits (a JSON object, as
    ``json.dumps`` writes it)."""
    if type(deadline_unix) is float and math.isfinite(deadline_unix):  # float repr is json's text of it
        return _attachment_head(requester) + repr(deadline_unix).encode() + b"}"
    return json.dumps({REQUESTER_FIELD: requester, DEADLINE_FIELD: deadline_unix}).encode()


@functools.lru_cache(maxsize=64)
def _attachment_head(requester: str) -> bytes:
    """The attachment's text up to the deadline's value: one client asks under one name."""
    return (json.dumps({REQUESTER_FIELD: requester, DEADLINE_FIELD: 0.0})[: -len("0.0}")]).encode()


def request_meta(query: zenoh.Query) -> tuple[str, float | None]:
    """(requester, deadline in unix seconds or None) of a query, from its attachment."""
    attachment = query.attachment
    if attachment is None:
        return _source_of(query), None
    if len(attachment) > MAX_ATTACHMENT_BYTES:  # parsed on Zenoh's thread: 8 MB of JSON held up every query
        return ANONYMOUS, None
    try:
        meta = pydantic_core.from_json(attachment.to_bytes())  # a tenth of json.loads' time here
        requester = meta.get(REQUESTER_FIELD)
        deadline = meta.get(DEADLINE_FIELD)
    except (ValueError, AttributeError):
        return ANONYMOUS, None
    requester = requester[:MAX_REQUESTER_CHARS] if isinstance(requester, str) and requester else ANONYMOUS
    ok = isinstance(deadline, (int, float)) and not isinstance(deadline, bool) and deadline == deadline
    return requester, float(deadline) if ok else None


def _source_of(query: zenoh.Query) -> str:
    """The session id a query without attachment says it comes from (its source info), else anonymous."""
    info = query.source_info
    return ANONYMOUS if info is None else str(info.source_id.zid)[:MAX_REQUESTER_CHARS]


def expired(deadline: float | None) -> bool:
    return deadline is not None and time.time() > deadline


@dataclass(frozen=True)
class Lane:
    """How much of one kind of work may wait and run at once, and how fast (bounds: schemas.limits).

    workers : threads running the work. max_pending : requests waiting or running, all requesters.
    max_per_requester : requests waiting or running of one requester. rate_per_s, burst : the token
    bucket of each requester (requests started per second, and at once after being idle).
    refusal_cost : tokens a refused request costs its requester (TokenBucket); none by default: on a lane
    whose rate is below a client's busy retries (seconds apart), any cost would keep a retrying client out.
    """

    workers: int
    max_pending: int
    max_per_requester: int
    rate_per_s: float
    burst: int
    refusal_cost: float = 0.0


class TokenBucket:
    """``burst`` tokens, refilled at ``rate_per_s``; each admitted request takes one, and each refused
    one ``refusal_cost`` (the level never below ``-burst``): a requester that keeps asking while refused
    is admitted less, not as often as one that waits, and is back to a full bucket ``2 burst / rate_per_s``
    after it stops."""

    def __init__(self, rate_per_s: float, burst: int, now: float, refusal_cost: float = 0.0):
        self.rate_per_s, self.burst, self.refusal_cost = rate_per_s, burst, refusal_cost
        self.tokens, self.stamp = float(burst), now

    def take(self, now: float) -> bool:
        """Take a token at time ``now`` (s, monotonic); False (and the refusal's cost taken) when none
        is left."""
        self.tokens, self.stamp = self.level(now), now
        if self.tokens < 1.0:
            self.refuse(now)
            return False
        self.tokens -= 1.0
        return True

    def refuse(self, now: float) -> None:
        """Charge a request refused at time ``now`` (for want of tokens or of room)."""
        self.tokens, self.stamp = max(-float(self.burst), self.level(now) - self.refusal_cost), now

    def level(self, now: float) -> float:
        """The tokens at time ``now``, without taking one."""
        return min(float(self.burst), self.tokens + max(0.0, now - self.stamp) * self.rate_per_s)

    def full(self, now: float) -> bool:
        return self.level(now) >= self.burst


class FairQueue:
    """A bounded queue of jobs, per requester, taken by ``lane.workers`` threads.

    One job of a requester runs at a time, so a flood never holds every worker. A free worker takes the
    light requester (:meth:`_light`) that used the workers least lately (its jobs' run time, decaying with
    USAGE_DECAY_S; first in turn among equals): a flood spread over many names costs each name its share,
    while a requester that asks now and then runs next, not after every name of the flood (round-robin
    made it wait for each of them). A requester using its rate up (its bucket less than half full:
    "heavy") starts a job only while no light requester's job runs: the services' Python code shares one
    interpreter lock, so a flood's job running beside an honest request slows it down as much as waiting
    would. An honest request (light) thus waits for about the one job of a flood already running when it
    came (and the first jobs of names new since, at most NEW_REQUESTERS_PER_S a second), then runs alone.

    ``clock`` (monotonic seconds) drives the token buckets and the usage.
    """

    def __init__(self, name: str, lane: Lane, clock: Callable[[], float] = time.monotonic):
        self.name = name
        self.lane = lane
        self._clock = clock
        self._buckets: OrderedDict[str, TokenBucket] = OrderedDict()  # least recently seen first
        self._newcomers = TokenBucket(NEW_REQUESTERS_PER_S, int(NEW_REQUESTERS_PER_S), clock())
        self._cond = threading.Condition()
        self._waiting: OrderedDict[str, deque[tuple[Job, Callable[[], None] | None]]] = OrderedDict()
        self._count: dict[str, int] = {}
        self._running: set[str] = set()  # requesters with a job on a worker
        self._usage: dict[str, tuple[float, float]] = {}  # requester -> (run seconds, decayed to this time)
        self._pending = 0
        self._closed = False
        self._threads = [
            threading.Thread(target=self._work, name=f"{name}-{i}", daemon=True) for i in range(lane.workers)
        ]
        for thread in self._threads:
            thread.start()

    def submit(self, requester: str, job: Job, refused: Callable[[], None] | None = None) -> bool:
        """Queue ``job`` for ``requester``; False (nothing queued) when there is no room or the
        requester has used up its rate. What the job returns (a callable or None) runs once the
        job's slot is free again (the query's final answer: services.runtime).

        When the queue is full, a requester that used the workers less lately than another with a job
        waiting takes the place of that one's newest waiting job, which is not run: ``refused`` of that
        job is called instead (the query's ``busy`` answer). So a flood that keeps the queue full refuses
        its own requests, not those of a requester that asks now and then."""
        displaced = None
        with self._cond:
            if self._closed:
                return False
            now = self._clock()
            full = self._pending >= self.lane.max_pending
            requester = self._told_apart(requester, now)  # new names: NEW_REQUESTERS_PER_S, then anonymous
            if self._count.get(requester, 0) >= self.lane.max_per_requester:
                self._buckets[requester].refuse(now)
                return False
            if full:
                victim = self._most_used_waiting(requester, now)
                if victim is None or self._buckets[requester].level(now) < 1:
                    return False
                displaced = self._displace(victim)
            if not self._buckets[requester].take(now):
                return False
            self._waiting.setdefault(requester, deque()).append((job, refused))
            self._count[requester] = self._count.get(requester, 0) + 1
            self._pending += 1
            self._cond.notify()
        if displaced is not None:
            try:
                displaced()
            except Exception:
                log.exception("%s: a displaced job's refusal failed", self.name)
        return True

    def _most_used_waiting(self, requester: str, now: float) -> str | None:
        """The requester with a job waiting that used the workers more lately than ``requester``, most of
        all (lock held); None when there is none."""
        best, most = None, self._used(requester, now)
        for name in self._waiting:
            used = self._used(name, now)
            if name != requester and used > most:
                best, most = name, used
        return best

    def _displace(self, victim: str) -> Callable[[], None] | None:
        """Take ``victim``'s newest waiting job off the queue (lock held); its ``refused`` callback."""
        jobs = self._waiting[victim]
        _job, refused = jobs.pop()
        if not jobs:
            del self._waiting[victim]
        left = self._count[victim] - 1
        if left:
            self._count[victim] = left
        else:
            del self._count[victim]
        self._pending -= 1
        return refused

    def _told_apart(self, requester: str, now: float) -> str:
        """The requester whose share and bucket a request of ``requester`` uses (lock held): its own
        when known or while new names are allowed in, else the anonymous one."""
        if requester in self._buckets:
            self._buckets.move_to_end(requester)
            return requester
        if requester != ANONYMOUS and not self._newcomers.take(now):
            requester = ANONYMOUS
            if requester in self._buckets:
                self._buckets.move_to_end(requester)
                return requester
        if len(self._buckets) >= MAX_TRACKED_REQUESTERS:
            self._forget_idle(now)
        self._buckets[requester] = TokenBucket(self.lane.rate_per_s, self.lane.burst, now, self.lane.refusal_cost)
        return requester

    def _forget_idle(self, now: float) -> None:
        """Forget the least recently seen requester that has nothing queued and a full bucket (one
        always exists: fewer requesters have work queued than are told apart); a forgotten
        requester that comes back is a new name again."""
        for name, bucket in self._buckets.items():
            if name not in self._count and bucket.full(now):
                del self._buckets[name]
                return
        for name in self._buckets:  # every idle bucket refilling: the oldest idle one goes
            if name not in self._count:
                del self._buckets[name]
                return

    def _light(self, requester: str, now: float) -> bool:
        """Whether ``requester`` uses less than its rate: its bucket is at least half full (lock held)."""
        bucket = self._buckets.get(requester)
        return bucket is None or bucket.level(now) >= bucket.burst / 2

    def _next_requester(self) -> str | None:
        """The requester whose job a free worker starts (lock held): the first in turn with a job waiting
        and none running, a light one (:meth:`_light`) first; a heavy one only while no light one's job
        runs, so that an honest request runs beside no flood's job started after it."""
        now = self._clock()
        free = [requester for requester in self._waiting if requester not in self._running]
        light = [requester for requester in free if self._light(requester, now)]
        if light or not free:
            return min(light, key=lambda requester: self._used(requester, now)) if light else None
        return None if any(self._light(requester, now) for requester in self._running) else free[0]

    def _used(self, requester: str, now: float) -> float:
        """Seconds of work ``requester``'s jobs ran lately, each decayed by exp(-age / USAGE_DECAY_S)."""
        seconds, at = self._usage.get(requester, (0.0, now))
        return seconds * math.exp((at - now) / USAGE_DECAY_S)

    def _add_usage(self, requester: str, seconds: float, now: float) -> None:
        """Count a finished job's run time (lock held); a requester that decayed to nothing is forgotten."""
        used = self._used(requester, now) + seconds
        if used < 1e-9 and requester not in self._count:
            self._usage.pop(requester, None)
        else:
            self._usage[requester] = (used, now)
        if len(self._usage) > MAX_TRACKED_REQUESTERS:  # bounded as the buckets: the least used go
            for name in sorted(self._usage, key=lambda r: self._used(r, now))[: len(self._usage) // 4]:
                if name not in self._count:
                    del self._usage[name]

    def _take(self) -> tuple[str, Job] | None:
        with self._cond:
            while (requester := self._next_requester()) is None and not self._closed:
                self._cond.wait()
            if requester is None:
                return None
            jobs = self._waiting[requester]
            job, _refused = jobs.popleft()
            if jobs:
                self._waiting.move_to_end(requester)  # the next requester goes first next time
            else:
                del self._waiting[requester]
            self._running.add(requester)
            return requester, job

    def _work(self) -> None:
        while (item := self._take()) is not None:
            requester, job = item
            then = None
            started = self._clock()
            try:
                then = job()
            except Exception:  # jobs answer their own errors; this is a bug
                log.exception("%s: job failed", self.name)
            finally:
                with self._cond:
                    now = self._clock()
                    self._running.discard(requester)
                    if self._waiting:
                        self._cond.notify_all()  # its next job, or a heavy requester's, may run now
                    self._pending -= 1
                    left = self._count[requester] - 1
                    if left:
                        self._count[requester] = left
                    else:
                        del self._count[requester]
                    self._add_usage(requester, now - started, now)  # after the count: an idle one may be forgotten
            if then is not None:  # after the slot is free: a requester told "done" may ask again at once
                try:
                    then()
                except Exception:
                    log.exception("%s: job's last step failed", self.name)

    def pending(self) -> int:
        with self._cond:
            return self._pending

    def close(self, timeout: float = 30.0) -> None:
        """Run what is queued, then stop the workers."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        for thread in self._threads:
            thread.join(timeout)
