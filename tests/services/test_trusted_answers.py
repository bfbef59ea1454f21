"""Only trusted answers reach the cell, over real Zenoh: impostor queryables next to the real services,
replies that name their responder, and model versions that only the store assigns."""

from __future__ import annotations

import time

import numpy as np
import pytest
import zenoh

from robocell.schemas import ErrorReply, RecoveryPath, RecoveryRequest, TrainRequest
from robocell.schemas.errors import ServiceError, UntrustedReplyError
from robocell.services.client import RobocellClient
from robocell.services.runtime import JSON
from tests.helpers import client_session, trained_stack

REQUEST = RecoveryRequest(skill="pick", n_points=20, learned_path=True)


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    """In-process stack with skill 'pick' trained once: yields (stack, client)."""
    with trained_stack(tmp_path_factory.mktemp("trusted")) as pair:
        yield pair


def fake_path(version: int = 7) -> bytes:
    times = np.linspace(0.0, 1.0, 20)
    return RecoveryPath(
        skill="pick",
        method="mpgpr",
        model_version=version,
        times=times,
        mean=np.zeros((20, 3)),
        covariance=np.zeros((20, 3, 3)),
        compute_time_ms=0.0,
    ).to_payload()


def impostor(session: zenoh.Session, key: str, answer):
    """A queryable on ``key`` answering every query with ``answer(query)``, and a wait until the bus knows it."""

    def callback(query: zenoh.Query) -> None:
        answer(query)
        query.drop()

    return session.declare_queryable(key, callback)


@pytest.mark.parametrize(
    "answer",
    [
        lambda q: q.reply_err(ErrorReply(code="not_found", message="no such skill").to_payload(), encoding=JSON),
        lambda q: q.reply(q.key_expr, fake_path(), encoding=JSON),
        lambda q: q.reply(q.key_expr, b"not json", encoding=JSON, attachment=b'{"service": "recovery"}'),
        lambda q: q.reply(q.key_expr, fake_path(), encoding=JSON, attachment=b'{"service": "learner"}'),
    ],
    ids=["errors", "unsigned-path", "junk", "other-service"],
)
def test_an_impostor_next_to_the_recovery_service_never_decides_the_answer(cell, answer):
    stack, client = cell
    real = client.recover(REQUEST)
    with client_session(stack.endpoint) as fake:
        queryable = impostor(fake, client.keys.recovery, answer)
        try:
            time.sleep(0.3)  # the router learns of the impostor
            for _ in range(20):
                path = client.recover(REQUEST)
                assert path.model_version == 1 and path.mean == real.mean
        finally:
            queryable.undeclare()


def test_replies_from_another_responder_alone_are_refused(router):
    _router, endpoint = router
    with client_session(endpoint) as fake, client_session(endpoint) as session:
        client = RobocellClient(session, timeout=2.0)
        queryable = impostor(fake, client.keys.recovery, lambda q: q.reply(q.key_expr, fake_path(), encoding=JSON))
        try:
            time.sleep(0.3)
            with pytest.raises(UntrustedReplyError) as caught:
                client.recover(REQUEST)
            assert (caught.value.code, caught.value.field, caught.value.value) == ("untrusted_reply", "responder", None)
        finally:
            queryable.undeclare()


def test_only_the_store_assigns_model_versions(cell):
    stack, client = cell
    model = client.get_model("pick")
    jump = model.model_copy(update={"version": 999_999_999})
    with pytest.raises(ServiceError) as caught:
        client.put_model(jump)
    assert (caught.value.code, caught.value.field, caught.value.value) == ("conflict", "version", "999999999")
    assert "next version 2" in caught.value.message
    # The plain put on the announcement key: the store refuses it, recovery does not take it.
    client.session.put(client.keys.model("pick"), jump.to_payload(), encoding=JSON)
    time.sleep(0.5)
    assert client.model_versions("pick") == [1]
    assert client.recover(REQUEST).model_version == 1
    reply = client.train(TrainRequest(skill="pick", n_components=2, fit_hyperparameters=False))
    assert reply.version == 2 and client.model_versions("pick") == [1, 2]
    deadline = time.monotonic() + 10
    while client.recover(REQUEST).model_version != 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert client.recover(REQUEST).model_version == 2
