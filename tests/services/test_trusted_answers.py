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


#: What an impostor answers: an error, a path without the responder attachment, junk signed as the
#: recovery service, a path signed as another service; as a replica also nothing at all.
IMPOSTOR_ANSWERS = {
    "errors": lambda q: q.reply_err(ErrorReply(code="not_found", message="no such skill").to_payload(), encoding=JSON),
    "unsigned-path": lambda q: q.reply(q.key_expr, fake_path(), encoding=JSON),
    "junk": lambda q: q.reply(q.key_expr, b"not json", encoding=JSON, attachment=b'{"service": "recovery"}'),
    "other-service": lambda q: q.reply(q.key_expr, fake_path(), encoding=JSON, attachment=b'{"service": "learner"}'),
}


@pytest.mark.parametrize("answer", IMPOSTOR_ANSWERS.values(), ids=IMPOSTOR_ANSWERS.keys())
def test_an_impostor_next_to_the_recovery_service_never_decides_the_answer(cell, answer):
    stack, client = cell
    real = client.recover(REQUEST)
    with client_session(stack.endpoint) as fake:
        queryable = impostor(fake, client.keys.recovery, answer)
        try:
            time.sleep(0.3)  # the router learns of the impostor
            for _ in range(20):
                path = client.recover(REQUEST)
                assert path.model_version == 1 and path.mean.tolist() == real.mean.tolist()
        finally:
            queryable.undeclare()


@pytest.mark.parametrize(
    "answer", [*IMPOSTOR_ANSWERS.values(), lambda q: None], ids=[*IMPOSTOR_ANSWERS.keys(), "silent"]
)
def test_an_impostor_posing_as_a_recovery_replica_never_decides_the_answer(cell, answer):
    """A token under alive/recovery/ and a queryable on the replica key it names: the client asks it in
    its turn, and still returns only the real service's paths."""
    stack, client = cell
    real = client.recover(REQUEST)
    with client_session(stack.endpoint) as fake:
        queryable = impostor(fake, client.keys.recovery_replica("impostor"), answer)
        token = fake.liveliness().declare_token(client.keys.replica_alive("recovery", "impostor"))
        try:
            deadline = time.monotonic() + 5
            while "impostor" not in client.recovery_replicas().alive() and time.monotonic() < deadline:
                time.sleep(0.02)
            assert "impostor" in client.recovery_replicas().alive()
            for _ in range(10):
                path = client.recover(REQUEST)
                assert path.model_version == 1 and path.mean.tolist() == real.mean.tolist()
        finally:
            token.undeclare()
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
    # Without the stored version's training request: a model for that request is acknowledged as
    # the version already stored for it, whatever version it carries.
    jump = model.model_copy(update={"version": 999_999_999, "train_request": None})
    with pytest.raises(ServiceError) as caught:
        client.put_model(jump)
    assert (caught.value.code, caught.value.field, caught.value.value) == ("conflict", "version", "999999999")
    assert "next version 2" in caught.value.message
    # The plain put on the announcement key: the store refuses it, recovery does not take it.
    client.session.put(client.keys.model("pick"), jump.to_payload(), encoding=JSON)
    time.sleep(0.5)
    assert client.model_versions("pick") == [1]
    assert client.recover(REQUEST).model_version == 1
    reply = client.train(TrainRequest(skill="pick", n_components=2, fit_hyperparameters=False, seed=1))
    assert reply.version == 2 and client.model_versions("pick") == [1, 2]
    deadline = time.monotonic() + 10
    while client.recover(REQUEST).model_version != 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert client.recover(REQUEST).model_version == 2
