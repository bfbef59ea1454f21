"""The admission rules on their own (token buckets, shares, telling requesters apart), on a clock the
test moves; over real Zenoh in test_bounded_work."""

from __future__ import annotations

import json
import threading

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robocell.schemas import limits
from robocell.services.admission import (
    ANONYMOUS,
    DEADLINE_FIELD,
    REQUESTER_FIELD,
    FairQueue,
    Lane,
    TokenBucket,
    request_attachment,
    request_meta,
)
from robocell.services.client import BUSY_BACKOFF_S
from robocell.services.learner import TRAIN_LANE
from robocell.services.runtime import HEAVY_LANE, QUERY_LANE
from tests.helpers import wait_until


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def held():
    """An Event the queued jobs wait on (so that they stay pending), set at the end."""
    release = threading.Event()
    yield release
    release.set()


def queue_of(lane: Lane, clock: Clock) -> FairQueue:
    return FairQueue("test", lane, clock=clock)


@settings(max_examples=30, deadline=None)
@given(
    rate=st.floats(0.1, 1000.0),
    burst=st.integers(1, 50),
    gaps=st.lists(st.floats(0.0, 2.0), min_size=1, max_size=60),
)
def test_a_bucket_never_admits_more_than_its_burst_plus_its_refill(rate, burst, gaps):
    bucket, now, admitted = TokenBucket(rate, burst, 0.0), 0.0, 0
    for gap in gaps:
        now += gap
        admitted += bucket.take(now)
    assert admitted <= burst + rate * now + 1e-9
    # Idle long enough, it is full again: a whole burst is admitted.
    now += burst / rate + 1.0
    assert all(bucket.take(now) for _ in range(burst))
    assert not bucket.take(now)


@settings(max_examples=40, deadline=None)
@given(
    rate=st.floats(0.1, 1000.0),
    burst=st.integers(1, 50),
    gaps=st.lists(st.floats(0.0, 0.1), min_size=1, max_size=80),
)
def test_asking_while_refused_is_admitted_no_more_than_without_the_charge(rate, burst, gaps):
    charged, free = TokenBucket(rate, burst, 0.0, refusal_cost=0.5), TokenBucket(rate, burst, 0.0)
    now, admitted_charged, admitted_free = 0.0, 0, 0
    for gap in gaps:
        now += gap
        admitted_charged += charged.take(now)
        admitted_free += free.take(now)
        assert charged.level(now) >= -burst
    assert admitted_charged <= admitted_free
    # Once it stops asking, twice the burst's refill time gives it a whole burst again.
    now += 2 * burst / rate + 1e-6
    assert all(charged.take(now) for _ in range(burst))


def test_a_flood_that_asks_on_while_refused_gets_less_than_its_rate():
    """A requester asking 4x its rate gets far fewer requests in than one asking at its rate."""
    rate, burst = 100.0, 10
    flood, steady = TokenBucket(rate, burst, 0.0, 0.5), TokenBucket(rate, burst, 0.0, 0.5)
    flood_in = sum(flood.take(i / (4 * rate)) for i in range(4 * 1000))  # 10 s at 400/s
    steady_in = sum(steady.take(i / rate) for i in range(1000))  # 10 s at 100/s
    assert steady_in == 1000
    assert flood_in < 0.1 * steady_in


def test_a_requester_beyond_its_rate_is_refused_until_its_bucket_refills(held):
    clock = Clock()
    lane = Lane(workers=1, max_pending=100, max_per_requester=100, rate_per_s=2.0, burst=3, refusal_cost=0.5)
    queue = queue_of(lane, clock)
    try:
        assert [queue.submit("a", held.wait) for _ in range(4)] == [True, True, True, False]
        assert queue.submit("b", held.wait)  # another requester has its own bucket
        clock.now += 0.5  # one token back, less what the refusal cost
        assert not queue.submit("a", held.wait)
        clock.now += 0.5  # the two refusals' cost back: one token
        assert [queue.submit("a", held.wait) for _ in range(2)] == [True, False]
    finally:
        held.set()
        queue.close()


def test_new_names_beyond_the_newcomer_rate_share_the_anonymous_requester(held):
    clock = Clock()
    per_requester = 2
    queue = queue_of(
        Lane(workers=1, max_pending=1000, max_per_requester=per_requester, rate_per_s=1e3, burst=1000), clock
    )
    try:
        told_apart = int(limits.NEW_REQUESTERS_PER_S)
        admitted = [queue.submit(f"sybil-{i}", held.wait) for i in range(told_apart + 10)]
        # The first names get their own share; the rest fall into the anonymous one, which fills up.
        assert admitted == [True] * (told_apart + per_requester) + [False] * (10 - per_requester)
        assert not queue.submit(ANONYMOUS, held.wait)
        assert queue.submit("sybil-0", held.wait)  # a name told apart keeps its own share
        clock.now += 1.0
        assert queue.submit("latecomer", held.wait)  # a second later new names are told apart again
    finally:
        held.set()
        queue.close()


def test_a_queue_tells_apart_a_bounded_number_of_requesters(monkeypatch):
    monkeypatch.setattr("robocell.services.admission.MAX_TRACKED_REQUESTERS", 8)
    monkeypatch.setattr("robocell.services.admission.NEW_REQUESTERS_PER_S", 1e6)
    clock = Clock()
    queue = queue_of(Lane(workers=2, max_pending=100, max_per_requester=4, rate_per_s=10.0, burst=5), clock)
    done = threading.Semaphore(0)
    try:
        for i in range(50):
            assert queue.submit(f"r{i}", done.release)
            assert done.acquire(timeout=10)
            clock.now += 0.01
            assert len(queue._buckets) <= 8
    finally:
        queue.close()
    # One requester always has nothing queued when a new one comes: fewer wait than are told apart.
    assert all(lane.max_pending < limits.MAX_TRACKED_REQUESTERS for lane in (QUERY_LANE, HEAVY_LANE, TRAIN_LANE))


def test_only_the_ordinary_lane_charges_refusals():
    """A client retrying `busy` asks a few times a second: above the heavy and training lanes' rates."""
    assert QUERY_LANE.refusal_cost == limits.REFUSED_REQUEST_COST > 0
    assert HEAVY_LANE.refusal_cost == TRAIN_LANE.refusal_cost == 0
    # A client retrying at its shortest back-off still gains tokens while refused.
    assert QUERY_LANE.refusal_cost / BUSY_BACKOFF_S < QUERY_LANE.rate_per_s


def test_a_requester_never_holds_every_worker():
    """Two workers, a flood of one requester: its jobs run one at a time, and another requester's job
    starts while one of the flood's runs."""
    queue = queue_of(Lane(workers=2, max_pending=100, max_per_requester=10, rate_per_s=1e3, burst=100), Clock())
    running, most, lock = set(), {"flood": 0}, threading.Lock()
    release, honest_ran = threading.Event(), threading.Event()

    def flood_job():
        with lock:
            running.add(threading.get_ident())
            most["flood"] = max(most["flood"], len(running))
        release.wait(10)
        with lock:
            running.discard(threading.get_ident())

    try:
        assert all(queue.submit("flood", flood_job) for _ in range(5))
        assert queue.submit("honest", honest_ran.set)
        assert honest_ran.wait(5), "the other requester waited for the flood"
        release.set()
    finally:
        release.set()
        queue.close()
    assert most["flood"] == 1 and queue.pending() == 0


def test_a_flood_spread_over_many_names_does_not_queue_ahead_of_a_requester_that_asks_now_and_then():
    """Fifty names with four 50 ms jobs each (time on a clock the jobs advance), one worker: a request of a
    requester that has not asked lately runs next, not after one job of every name (round-robin put it
    behind all fifty)."""
    clock = Clock()
    queue = queue_of(Lane(workers=1, max_pending=1000, max_per_requester=4, rate_per_s=1e3, burst=100), clock)
    order, lock = [], threading.Lock()
    paused, resume, start, honest_ran = threading.Event(), threading.Event(), threading.Event(), threading.Event()

    def flood_job(name):
        def run():
            start.wait(10)
            with lock:
                order.append(name)
                clock.now += 0.05
                count = len(order)
            if count == 60:  # part-way through the flood, the honest request comes
                paused.set()
                resume.wait(10)

        return run

    def honest_job():
        with lock:
            order.append("honest")
        honest_ran.set()

    try:
        for i in range(50):
            clock.now += 0.1  # names come in below NEW_REQUESTERS_PER_S, each told apart
            for _ in range(4):
                assert queue.submit(f"flood{i:02d}", flood_job(f"flood{i:02d}"))
        start.set()
        assert paused.wait(10)
        assert queue.submit("honest", honest_job)
        resume.set()
        assert honest_ran.wait(10)
    finally:
        start.set()
        resume.set()
        queue.close()
    assert order.index("honest") == 60, order[55:70]  # right after the job that ran when it came


def test_on_a_full_queue_a_requester_that_used_it_less_takes_the_place_of_a_floods_newest_job():
    clock = Clock()
    queue = queue_of(Lane(workers=1, max_pending=4, max_per_requester=4, rate_per_s=1e3, burst=100), clock)
    release, ran, refused = threading.Event(), [], []

    def flood_job(name):
        def run():
            clock.now += 0.5  # the flood has used the worker lately
            ran.append(name)
            release.wait(10)

        return run

    try:
        assert queue.submit("flood", flood_job("f0"), lambda: refused.append("f0"))
        assert wait_until(lambda: ran == ["f0"])
        release.set()
        assert wait_until(lambda: queue.pending() == 0)
        release.clear()
        for name in ("f1", "f2", "f3", "f4"):  # one runs (and holds the worker), three wait: full
            assert queue.submit("flood", flood_job(name), lambda name=name: refused.append(name))
        assert wait_until(lambda: len(ran) == 2) and queue.pending() == 4
        assert not queue.submit("flood", flood_job("f5"))  # nobody waiting used the queue more than it
        assert queue.submit("honest", lambda: ran.append("honest"), lambda: refused.append("honest"))
        assert refused == ["f4"] and queue.pending() == 4  # the flood's newest waiting job gave way
        release.set()
        assert wait_until(lambda: "honest" in ran)
    finally:
        release.set()
        queue.close()
    assert ran[:3] == ["f0", "f1", "honest"] and "f4" not in ran and refused == ["f4"]


def test_a_heavy_requester_waits_while_a_light_one_runs():
    """A requester that used up its bucket (heavy) starts nothing beside a light requester's job; the
    light one's job starts at once beside the heavy one's (two workers)."""
    queue = queue_of(Lane(workers=2, max_pending=100, max_per_requester=10, rate_per_s=1.0, burst=4), Clock())
    started = {name: threading.Event() for name in ("flood0", "flood1", "honest")}
    release = {name: threading.Event() for name in started}

    def job(name):
        def run():
            started[name].set()
            release[name].wait(10)

        return run

    try:
        assert queue.submit("flood", job("flood0")) and queue.submit("flood", job("flood1"))
        assert all(queue.submit("flood", lambda: None) for _ in range(2))  # its bucket is empty now
        assert started["flood0"].wait(5)
        assert queue.submit("honest", job("honest")) and started["honest"].wait(5)
        release["flood0"].set()
        assert not started["flood1"].wait(0.3), "the heavy requester's next job ran beside the light one's"
        release["honest"].set()
        assert started["flood1"].wait(5)
    finally:
        for event in release.values():
            event.set()
        queue.close()
    assert queue.pending() == 0


@settings(max_examples=30, deadline=None)
@given(answer_s=st.floats(1.0 / limits.QUERY_RATE_PER_S, 0.05), requests=st.integers(1, 3000))
def test_a_client_that_waits_for_each_answer_is_never_refused_by_the_ordinary_lane(answer_s, requests):
    """One request at a time, each answered in ``answer_s`` (at least 1 / QUERY_RATE_PER_S, half the 1 ms
    latency target): the token bucket never runs out, so such a client never meets `busy` from its rate."""
    bucket, now = TokenBucket(QUERY_LANE.rate_per_s, QUERY_LANE.burst, 0.0, QUERY_LANE.refusal_cost), 0.0
    for _ in range(requests):
        assert bucket.take(now)
        now += answer_s
    assert 1.0 / QUERY_LANE.rate_per_s <= 0.5e-3


def test_a_flood_refused_on_and_on_loses_tokens_however_fast_it_is_answered():
    """A requester refused (its share full) more than rate / cost times a second ends at minus the burst
    and is admitted nothing more until it stops: what keeps a flood of outstanding queries heavy."""
    lane = QUERY_LANE
    bucket, now = TokenBucket(lane.rate_per_s, lane.burst, 0.0, lane.refusal_cost), 0.0
    refusals_per_s = 2 * lane.rate_per_s / lane.refusal_cost
    for _ in range(int(refusals_per_s)):  # one second of refusals for want of room
        now += 1.0 / refusals_per_s
        bucket.refuse(now)
    assert bucket.level(now) < 0 and not bucket.take(now)


@settings(max_examples=40, deadline=None)
@given(
    requester=st.text(max_size=40),
    deadline=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(), st.booleans()),
)
def test_request_attachment_is_the_json_of_requester_and_deadline(requester, deadline):
    attachment = request_attachment(requester, deadline)
    assert attachment == json.dumps({REQUESTER_FIELD: requester, DEADLINE_FIELD: deadline}).encode()


def test_an_attachment_longer_than_the_limit_is_not_parsed_and_counts_as_anonymous():
    # The attachment is read on Zenoh's thread before admission: an 8 MB one held up every honest query.
    import types

    import zenoh

    def query_with(attachment: bytes):
        return types.SimpleNamespace(attachment=zenoh.ZBytes(attachment), source_info=None)

    assert request_meta(query_with(request_attachment("cell", 12.5))) == ("cell", 12.5)
    padded = json.dumps({"requester": "cell", "deadline_unix": 12.5, "pad": "x" * limits.MAX_ATTACHMENT_BYTES})
    assert request_meta(query_with(padded.encode())) == (ANONYMOUS, None)
