"""Hostile and careless input over real Zenoh: out-of-range numbers, odd selectors, forged log lines.

Every case gets a specific ErrorReply naming the field and the value, never ``internal_error``, and the
services keep serving.
"""

from __future__ import annotations

import json
import logging
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robocell.schemas import ErrorReply, RecoveryRequest, StoreAck, TrainReply, TrainRequest, limits
from tests.helpers import synthetic_demonstration, trained_stack


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    """In-process stack with skill 'pick' trained once: yields the client."""
    with trained_stack(tmp_path_factory.mktemp("hostile")) as (_stack, client):
        yield client


def ask(client, key: str, payload: bytes | None = None) -> tuple[bool, bytes]:
    """The one reply to a raw get: (ok, payload bytes)."""
    replies = [(r.ok is not None, (r.ok or r.err).payload.to_bytes()) for r in client.session.get(key, payload=payload)]
    assert len(replies) == 1, replies
    return replies[0]


def demo_payload(demo_id: str, skill: str = "pick", **fields) -> bytes:
    return json.dumps(
        {**synthetic_demonstration(0).model_dump(), "skill": skill, "demo_id": demo_id, **fields}
    ).encode()


OUT_OF_RANGE = [
    ({"times": np.linspace(0.0, 1e12, 40).tolist()}, "times[1]", "25641025641"),
    ({"times": np.linspace(0.0, 2 * limits.MAX_DEMO_DURATION_S, 40).tolist()}, "times", "172800"),
    ({"positions": [[1e308, 0.0, 0.0]] * 40}, "positions[0][0]", "1e+308"),
    ({"positions": [[0.0, -1e308, 0.0]] * 40}, "positions[0][1]", "-1e+308"),
]


@pytest.mark.parametrize("fields, field, value", OUT_OF_RANGE)
def test_out_of_range_demonstrations_are_refused_naming_field_and_value(cell, fields, field, value):
    ok, data = ask(cell, cell.keys.demo_ingest("pick", "huge"), demo_payload("huge", **fields))
    error = ErrorReply.from_payload(data)
    assert not ok and (error.code, error.field) == ("invalid_input", field), error
    assert value in error.value and value in error.message
    assert "huge" not in {s.demo_id for s in cell.list_demos("pick")}


@pytest.mark.parametrize("text", ["\u00b2", "\u0661", "\U0001d7d9", "1\n", "+1", "0"])
def test_a_version_selector_that_is_not_an_ascii_number_is_refused(cell, text):
    ok, data = ask(cell, cell.keys.model("pick") + "?version=" + text)
    error = ErrorReply.from_payload(data)
    assert not ok and (error.code, error.field) == ("invalid_input", "version"), error
    assert cell.get_model("pick", 1).version == 1


def test_a_newline_in_a_key_cannot_forge_a_log_line(cell, caplog):
    forged = "FORGED robocell.services INFO everything is fine"
    with caplog.at_level(logging.INFO, logger="robocell"):
        ask(cell, cell.keys.demo("pick", "x\n" + forged))
        ask(cell, cell.keys.recovery, b'{"skill": "x\\n' + forged.encode() + b'"}')
    messages = [record.getMessage() for record in caplog.records if record.name.startswith("robocell")]
    assert messages and any("FORGED" in m for m in messages)
    assert not any("\n" in m for m in messages), messages


# Mostly ordinary numbers (so that pairs get stored and trained on), some of any finite size.
finite = st.one_of(st.floats(-3.0, 3.0), st.floats(allow_nan=False, allow_infinity=False))
samples = st.integers(min_value=2, max_value=12)


@st.composite
def generated_demo(draw, index: int):
    """A demonstration of any finite numbers, in range or not: increasing times, 2-D positions."""
    n = draw(samples)
    times = sorted(set(draw(st.lists(finite, min_size=n, max_size=n))))
    positions = draw(st.lists(st.lists(finite, min_size=2, max_size=2), min_size=len(times), max_size=len(times)))
    return {"times": times, "positions": positions, "index": index}


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(first=generated_demo(0), second=generated_demo(1), fit=st.booleans())
def test_storing_and_training_on_generated_demonstrations_never_fails_internally(cell, first, second, fit):
    skill = f"gen{abs(hash((json.dumps(first), json.dumps(second)))) % 10**12}"
    stored = 0
    for demo in (first, second):
        demo_id = f"d{demo['index']}"
        payload = demo_payload(demo_id, skill, times=demo["times"], positions=demo["positions"])
        ok, data = ask(cell, cell.keys.demo_ingest(skill, demo_id), payload)
        if ok:
            StoreAck.from_payload(data)
            stored += 1
        else:
            assert ErrorReply.from_payload(data).code != "internal_error", data
    if stored == 2:
        request = TrainRequest(skill=skill, n_components=1, n_points=10, fit_hyperparameters=fit)
        ok, data = ask(cell, cell.keys.train, request.to_payload())
        if ok:
            TrainReply.from_payload(data)
        else:
            assert ErrorReply.from_payload(data).code != "internal_error", data
    assert cell.recover(RecoveryRequest(skill="pick", n_points=5, learned_path=True)).model_version == 1


def test_a_flood_of_demonstration_puts_leaves_the_store_answering(cell, caplog):
    # 6,000 plain puts in a burst: each is a durable write, and they ran on Zenoh's thread, where the queries
    # are admitted too, so the store answered nothing for seconds (a peer's 12,000 puts: 25 s). Now they queue
    # on a bounded lane of their own; what finds no room is dropped and logged.
    from robocell.services.client import RobocellClient

    client = RobocellClient(cell.session, cell.keys.cell, timeout=5.0)
    payload = json.loads(demo_payload("x", skill="flood"))
    with caplog.at_level(logging.WARNING, logger="robocell"):
        for i in range(6000):
            key = client.keys.demo("flood", f"f{i:05d}")
            client.session.put(key, json.dumps({**payload, "demo_id": f"f{i:05d}"}).encode())
        assert client.skills().skills  # answered within its 5 s while the puts are written
        stored = {s.demo_id for s in client.list_demos("flood")}
        for _ in range(100):  # the queued puts drain
            time.sleep(0.05)
            now = {s.demo_id for s in client.list_demos("flood")}
            if now == stored:
                break
            stored = now
    assert 0 < len(stored) < 6000
    assert any("dropped put samples" in r.getMessage() for r in caplog.records)
    assert client.put_demo(synthetic_demonstration(0, "flood")).demo_id  # the acknowledged path still serves
