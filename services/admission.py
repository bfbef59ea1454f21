"""Bounded, fair work for queryables: who asked, until when, and whether there is room.

Every request a RobocellClient sends carries an attachment naming its requester (the Zenoh session id)
and its deadline (unix seconds); a service queues each request per requester and its workers take the
requesters in turn, so one requester's flood waits behind its own requests, not in front of others'.
When a requester already has its share waiting, or the queue is full, the request is answered ``busy``
at once instead of growing a queue; a request whose deadline has passed is dropped unanswered before
any work (nobody waits for it any more).

The requester name is what the requester says: a peer that invents a new name per request is bounded
by the queue as a whole (``busy`` for everyone while it is full), not by its share.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

log = logging.getLogger("robocell.services")

#: Attachment fields of a request.
REQUESTER_FIELD = "requester"
DEADLINE_FIELD = "deadline_unix"
#: The requester of a request without (a readable) attachment: plain Zenoh clients share this one.
ANONYMOUS = "anonymous"
#: Longest requester name kept (longer ones are cut).
MAX_REQUESTER_CHARS = 64


def request_attachment(requester: str, deadline_unix: float) -> bytes:
    """What a client attaches to a request: who asks, and until when it waits."""
    return json.dumps({REQUESTER_FIELD: requester, DEADLINE_FIELD: deadline_unix}).encode()


def request_meta(query: zenoh.Query) -> tuple[str, float | None]:
    """(requester, deadline in unix seconds or None) of a query, from its attachment."""
    attachment = query.attachment
    if attachment is None:
        return ANONYMOUS, None
    try:
        meta = json.loads(attachment.to_bytes())
        requester = meta.get(REQUESTER_FIELD)
        deadline = meta.get(DEADLINE_FIELD)
    except (ValueError, AttributeError):
        return ANONYMOUS, None
    requester = requester[:MAX_REQUESTER_CHARS] if isinstance(requester, str) and requester else ANONYMOUS
    ok = isinstance(deadline, (int, float)) and not isinstance(deadline, bool) and deadline == deadline
    return requester, float(deadline) if ok else None


def expired(deadline: float | None) -> bool:
    return deadline is not None and time.time() > deadline


@dataclass(frozen=True)
class Lane:
    """How much of one kind of work may wait and run at once (bounds: schemas.limits).

    workers : threads running the work. max_pending : requests waiting or running, all requesters.
    max_per_requester : requests waiting or running of one requester.
    """

    workers: int
    max_pending: int
    max_per_requester: int


class FairQueue:
    """A bounded queue of jobs, per requester, taken round-robin by ``lane.workers`` threads."""

    def __init__(self, name: str, lane: Lane):
        self.name = name
        self.lane = lane
        self._cond = threading.Condition()
        self._waiting: OrderedDict[str, deque[Callable[[], None]]] = OrderedDict()
        self._count: dict[str, int] = {}
        self._pending = 0
        self._closed = False
        self._threads = [
            threading.Thread(target=self._work, name=f"{name}-{i}", daemon=True) for i in range(lane.workers)
        ]
        for thread in self._threads:
            thread.start()

    def submit(self, requester: str, job: Callable[[], None]) -> bool:
        """Queue ``job`` for ``requester``; False (nothing queued) when there is no room."""
        with self._cond:
            if (
                self._closed
                or self._pending >= self.lane.max_pending
                or self._count.get(requester, 0) >= self.lane.max_per_requester
            ):
                return False
            self._waiting.setdefault(requester, deque()).append(job)
            self._count[requester] = self._count.get(requester, 0) + 1
            self._pending += 1
            self._cond.notify()
        return True

    def _take(self) -> tuple[str, Callable[[], None]] | None:
        with self._cond:
            while not self._waiting and not self._closed:
                self._cond.wait()
            if not self._waiting:
                return None
            requester, jobs = next(iter(self._waiting.items()))
            job = jobs.popleft()
            if jobs:
                self._waiting.move_to_end(requester)  # the next requester goes first next time
            else:
                del self._waiting[requester]
            return requester, job

    def _work(self) -> None:
        while (item := self._take()) is not None:
            requester, job = item
            try:
                job()
            except Exception:  # jobs answer their own errors; this is a bug
                log.exception("%s: job failed", self.name)
            finally:
                with self._cond:
                    self._pending -= 1
                    left = self._count[requester] - 1
                    if left:
                        self._count[requester] = left
                    else:
                        del self._count[requester]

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
