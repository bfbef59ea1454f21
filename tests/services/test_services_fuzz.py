"""Generated bad input to every queryable and subscriber of the three services (services as processes).

At least 2,000 hypothesis-generated payloads per endpoint: random bytes, JSON of the wrong shape, valid
messages with hostile values (NaN, infinities, huge numbers and arrays, deep nesting, unicode keys).
Every query gets exactly one reply, an ErrorReply that is not an internal error or a valid message;
afterwards every service is alive and answers a valid request exactly as before.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robocell.schemas import ErrorReply, RecoveryPath, RecoveryRequest, StoreAck, TrainReply, TrainRequest, ViaPoint
from robocell.schemas.errors import ServiceError
from robocell.services.client import RobocellClient
from robocell.services.launcher import start_stack
from robocell.services.zenoh_session import Keys
from tests.helpers import synthetic_demonstration

EXAMPLES_PER_ENDPOINT = 2000
KEYS = Keys()
VALID_REQUEST = RecoveryRequest(skill="pick", via_points=[ViaPoint(t=1.0, position=[0.2, 0.1, 0.22])])


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    with start_stack(tmp_path_factory.mktemp("fuzz")) as stack:
        session = zenoh.open(stack.client_config())
        client = RobocellClient(session, timeout=10.0)
        for i in range(3):
            client.put_demo(synthetic_demonstration(i))
        client.train(TrainRequest(skill="pick", n_components=2, fit_hyperparameters=False))
        before = client.recover(VALID_REQUEST.model_copy(update={"model_version": 1}))
        try:
            yield stack, client, before
        finally:
            session.close()


# -- payloads ---------------------------------------------------------------------------------------
hostile_numbers = st.sampled_from(
    ["NaN", "Infinity", "-Infinity", "1e999", "-1e999", "1" + "0" * 400, "1e-400", "-0.0", "9007199254740993"]
)
unicode_text = st.text(max_size=12)
json_trees = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | unicode_text,
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(unicode_text, inner, max_size=5),
    max_leaves=25,
)

VALID = {
    "recovery": VALID_REQUEST.model_dump(),
    "demo": synthetic_demonstration(900, n=5).model_dump(),
    "model": {
        "skill": "fuzz",
        "version": 1,
        "created_unix": 0.0,
        "demo_ids": ["a"],
        "n_components": 1,
        "dim": 3,
        "kernels": ["se"],
        "lengthscales": [0.1],
        "noise": [1e-6, 1e-6, 1e-6],
        "time_range": [0.0, 1.0],
        "n_points": 10,
        "parameters": {"duration": 1.0},
    },
    "train": TrainRequest(skill="no-demos-here").model_dump(),
}
REPLY_TYPE = {"recovery": RecoveryPath, "demo": StoreAck, "model": StoreAck, "train": TrainReply}


@st.composite
def mutated(draw, endpoint: str) -> bytes:
    """A valid message of the endpoint with one field replaced, dropped or added, as JSON text."""
    message = dict(VALID[endpoint])
    field = draw(st.sampled_from(sorted(message)))
    action = draw(st.sampled_from(["hostile", "tree", "drop", "unicode-key", "deep", "huge", "nested-hostile"]))
    parts = {k: json.dumps(v) for k, v in message.items()}
    if action == "hostile":
        parts[field] = draw(hostile_numbers)
    elif action == "tree":
        parts[field] = json.dumps(draw(json_trees))
    elif action == "drop":
        del parts[field]
    elif action == "unicode-key":
        parts[draw(unicode_text)] = json.dumps(draw(json_trees))
    elif action == "deep":
        depth = draw(st.integers(50, 20_000))
        parts[field] = "[" * depth + "]" * depth
    elif action == "huge":
        parts[field] = "[" + ",".join(["0.5"] * draw(st.integers(1000, 400_000))) + "]"
    else:  # a hostile number deep inside an otherwise valid value
        text = parts[field]
        digits = [i for i, ch in enumerate(text) if ch.isdigit()]
        if digits:
            i = draw(st.sampled_from(digits))
            text = text[:i] + draw(hostile_numbers) + text[i + 1 :]
        parts[field] = text
    return ("{" + ",".join(f"{json.dumps(k)}:{v}" for k, v in parts.items()) + "}").encode("utf-8", "surrogatepass")


def payloads(endpoint: str):
    return st.one_of(st.binary(max_size=500), json_trees.map(lambda v: json.dumps(v).encode()), mutated(endpoint))


def check_reply(replies: list, endpoint: str) -> None:
    assert len(replies) == 1, f"{len(replies)} replies"
    reply = replies[0]
    if reply.ok is not None:
        REPLY_TYPE[endpoint].from_payload(reply.ok.payload.to_bytes())
    else:
        error = ErrorReply.from_payload(reply.err.payload.to_bytes())
        assert error.code != "internal_error", error


def query(client, key: str, endpoint: str, payload: bytes) -> None:
    check_reply(list(client.session.get(key, payload=payload, timeout=10)), endpoint)


def put(client, key: str, _endpoint: str, payload: bytes) -> None:
    """Store (demos, models) and recovery (models) subscribe; a put has no reply, only survival counts."""
    client.session.put(key, payload)


# (send, message type, key, test id): every queryable (reads with a payload are refused; acknowledged writes go
# to the ingest keys) and every subscriber.
ENDPOINTS = [
    (query, "recovery", KEYS.recovery, "query-recovery"),
    (query, "demo", KEYS.demo("fuzz", "d1"), "query-demo"),
    (query, "model", KEYS.model("fuzz"), "query-model"),
    (query, "train", KEYS.train, "query-train"),
    (query, "demo", KEYS.demo_ingest("fuzz", "d1"), "ingest-demo"),
    (query, "model", KEYS.model_ingest("fuzz"), "ingest-model"),
    (put, "demo", KEYS.demo("fuzz", "p1"), "put-demo"),
    (put, "model", KEYS.model("fuzz"), "put-model"),
]


@pytest.mark.slow
@pytest.mark.parametrize("send, endpoint, key", [e[:3] for e in ENDPOINTS], ids=[e[3] for e in ENDPOINTS])
def test_generated_payloads_to_every_endpoint(cell, send, endpoint, key):
    _stack, client, _before = cell
    count = 0

    @settings(max_examples=EXAMPLES_PER_ENDPOINT, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(payload=payloads(endpoint))
    def generated(payload):
        nonlocal count
        count += 1
        send(client, key, endpoint, payload)

    generated()
    assert count >= EXAMPLES_PER_ENDPOINT


def test_every_service_is_alive_and_correct_afterwards(cell):
    stack, client, before = cell
    time.sleep(0.5)  # let the last puts land
    assert client.alive_services() == {"skill_store", "learner", "recovery"}
    assert all(process.poll() is None for process in stack.processes.values())
    for name in stack.processes:  # bad samples are logged as dropped, never as an internal error
        log = (stack.log_dir / f"{name}.log").read_text(errors="replace")
        assert "internal error" not in log and "Traceback" not in log, stack.log_tail(name)
    after = client.recover(VALID_REQUEST.model_copy(update={"model_version": 1}))
    assert np.array_equal(after.mean, before.mean) and np.array_equal(after.covariance, before.covariance)
    assert sorted(s.demo_id for s in client.list_demos("pick")) == ["d0000", "d0001", "d0002"]
    assert client.model_versions("pick") == [1]
    for summary in client.list_demos("fuzz"):  # whatever was accepted is readable and what its summary says
        demo = client.get_demo("fuzz", summary.demo_id)
        assert (demo.skill, demo.demo_id, len(demo.times), demo.dim) == (
            "fuzz",
            summary.demo_id,
            summary.n_samples,
            summary.dim,
        )
    try:
        versions = client.model_versions("fuzz")
    except ServiceError as exc:
        assert exc.code == "not_found"
        versions = []
    for version in versions:  # likewise for any model that was accepted
        model = client.get_model("fuzz", version)
        assert (model.skill, model.version) == ("fuzz", version)
