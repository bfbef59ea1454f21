"""Bounded, fair work over real Zenoh: floods answered `busy` while an honest client is served, requests
past their deadline dropped before any work, training bounded in time, oversized messages dropped by
the transport."""

from __future__ import annotations

import logging
import threading
import time

import pytest

from robocell.schemas import ErrorReply, RecoveryRequest, TrainRequest, limits
from robocell.schemas.errors import ServiceError
from robocell.services.admission import request_attachment
from robocell.services.client import ZENOH_TIMEOUT_REPLY
from robocell.services.runtime import JSON
from tests.helpers import client_session, trained_stack

REQUEST = RecoveryRequest(skill="pick", n_points=50, method="kmp", learned_path=True)


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    with trained_stack(tmp_path_factory.mktemp("bounded")) as pair:
        yield pair


def only_zenoh_timeouts(replies: list) -> bool:
    """Whether the replies to one get are Zenoh's own timeout and nothing else: no sample and no service error.
    Under load Zenoh once delivered its timeout twice for one get (a clean-clone run on two workers), so the
    count is not asserted."""
    return bool(replies) and all(
        r.ok is None and r.err.payload.to_bytes() == ZENOH_TIMEOUT_REPLY.encode() for r in replies
    )


class Flood:
    """``n`` gets fired at once from one session as one requester; counts the replies by outcome."""

    def __init__(self, session, key: str, payload: bytes | None, n: int, requester: str = "flooder"):
        self.lock = threading.Lock()
        self.codes: dict[str, int] = {}
        self.done = threading.Event()
        self.left = n
        attachment = request_attachment(requester, time.time() + 30)
        for _ in range(n):
            session.get(key, self._on_reply, payload=payload, attachment=attachment, timeout=30)

    def _on_reply(self, reply) -> None:
        code = "ok" if reply.ok is not None else ErrorReply.from_payload(reply.err.payload.to_bytes()).code
        with self.lock:
            self.codes[code] = self.codes.get(code, 0) + 1
            self.left -= 1
            if self.left == 0:
                self.done.set()


def test_a_flood_from_one_requester_is_answered_busy_while_an_honest_client_is_served(cell):
    stack, client = cell
    with client_session(stack.endpoint) as attacker:
        flood = Flood(attacker, client.keys.recovery, REQUEST.to_payload(), 400)
        honest = [client.recover(REQUEST) for _ in range(10)]
        assert flood.done.wait(60)
    assert flood.codes.get("busy", 0) > 0 and flood.codes.get("ok", 0) >= limits.QUERY_LANE_PER_REQUESTER
    assert set(flood.codes) <= {"ok", "busy"}, flood.codes
    assert all(path.model_version == 1 for path in honest)


def test_full_listings_queue_apart_and_answer_busy_beyond_their_share(cell):
    stack, client = cell
    with client_session(stack.endpoint) as attacker:
        flood = Flood(attacker, client.keys.demos("pick") + "?full", None, 20)
        assert client.get_demo("pick", "d0000").demo_id == "d0000"
        assert flood.done.wait(60)
    assert flood.codes.get("busy", 0) > 0, flood.codes


def test_a_request_past_its_deadline_is_dropped_before_any_work(cell):
    _stack, client = cell
    late = request_attachment(client.requester, time.time() - 1.0)
    request = TrainRequest(skill="pick", n_components=2, fit_hyperparameters=False)
    replies = list(client.session.get(client.keys.train, payload=request.to_payload(), attachment=late, timeout=5))
    assert replies == []
    replies = list(client.session.get(client.keys.recovery, payload=REQUEST.to_payload(), attachment=late, timeout=5))
    assert replies == []
    assert client.model_versions("pick") == [1]
    assert client.recover(REQUEST).model_version == 1


def test_a_training_beyond_the_time_bounds_is_refused_at_once(cell):
    _stack, client = cell
    n_points = limits.MAX_TRAIN_GRID_X_DIM // 3 + 1  # 3-D demonstrations
    started = time.monotonic()
    with pytest.raises(ServiceError) as caught:
        client.train(TrainRequest(skill="pick", n_points=n_points))
    assert (caught.value.code, caught.value.field, caught.value.value) == ("limit_exceeded", "n_points", str(n_points))
    assert time.monotonic() - started < 10  # refused before training, not after minutes of it
    assert client.model_versions("pick") == [1]


def test_a_message_above_the_transport_cap_never_reaches_a_service(cell):
    _stack, client = cell
    huge = b'{"skill": "pick", "pad": "' + b"x" * (limits.MAX_MESSAGE_BYTES + 1024) + b'"}'
    replies = list(client.session.get(client.keys.recovery, payload=huge, encoding=JSON, timeout=2))
    # Dropped by the router: only Zenoh's own timeout comes back (below the cap the service answers too_large).
    assert only_zenoh_timeouts(replies)
    assert client.recover(REQUEST).model_version == 1


def test_a_requester_asking_faster_than_its_rate_is_answered_busy(cell):
    stack, client = cell
    with client_session(stack.endpoint) as session:
        codes = []
        attachment = request_attachment("eager", time.time() + 30)
        for _ in range(limits.HEAVY_BURST + 8):  # one after the other: never more than its share at once
            replies = list(session.get(client.keys.demos("pick") + "?full", attachment=attachment, timeout=10))
            codes.append(
                "ok"
                if replies and replies[0].ok is not None
                else ErrorReply.from_payload(replies[0].err.payload.to_bytes()).code
            )
    assert codes[: limits.HEAVY_BURST] == ["ok"] * limits.HEAVY_BURST and "busy" in codes, codes
    assert set(codes) == {"ok", "busy"}
    assert client.get_demo("pick", "d0000").demo_id == "d0000"  # others are not held back


def test_a_training_whose_requester_gave_up_is_cancelled_and_the_learner_serves_on(cell, caplog, monkeypatch):
    _stack, client = cell
    before = client.model_versions("pick")
    # The services run in this process: every likelihood evaluation of the hyperparameter search is made
    # 0.2 s slower, so that the search outlasts the requester's half second on any machine.
    from robocell.lfd import mpgpr

    likelihood = mpgpr._likelihood

    def slow_likelihood(*args, **kwargs):
        time.sleep(0.2)
        return likelihood(*args, **kwargs)

    monkeypatch.setattr(mpgpr, "_likelihood", slow_likelihood)
    slow = TrainRequest(skill="pick", n_components=2)
    gone = request_attachment(client.requester, time.time() + 0.5)
    with caplog.at_level(logging.INFO, logger="robocell.services"):
        replies = list(client.session.get(client.keys.train, payload=slow.to_payload(), attachment=gone, timeout=0.5))
        assert only_zenoh_timeouts(replies)  # the learner never answered the requester who gave up
        # The learner gives the search up at its next likelihood evaluation and takes the next request:
        # a quick training (a seed of its own: not the stored one's settings) becomes the next version,
        # and the cancelled one never becomes any.
        quick = client.train(TrainRequest(skill="pick", n_components=2, fit_hyperparameters=False, seed=1))
    assert quick.version == before[-1] + 1
    assert client.model_versions("pick") == [*before, quick.version]
    assert any("deadline passed while training" in record.getMessage() for record in caplog.records)
