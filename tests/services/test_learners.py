"""Two learners for one cell over real Zenoh: a training request is trained into one version only."""

from __future__ import annotations

import pytest

from robocell.schemas import TrainReply, TrainRequest
from robocell.services.client import TRAIN_TIMEOUT_S, RobocellClient
from robocell.services.learner import LearnerService
from tests.helpers import client_session, running_stack, synthetic_demonstration

QUICK = {"skill": "pick", "n_components": 2, "fit_hyperparameters": False}


@pytest.fixture(scope="module")
def two_learners(tmp_path_factory):
    """The stack (with its learner) and a second learner on its own session: yields (stack, client)."""
    with (
        running_stack(tmp_path_factory.mktemp("learners"), processes=False) as (stack, client),
        client_session(stack.endpoint) as session,
        LearnerService(session, stack.cell),
    ):
        for i in range(3):
            client.put_demo(synthetic_demonstration(i))
        yield stack, client


def test_a_request_both_learners_train_becomes_one_version(two_learners):
    _stack, client = two_learners
    request = TrainRequest(**QUICK, request_id="train-once")
    # Both learners answer (every queryable gets the query); each answer names the one stored version.
    replies = client.query(client.keys.train, TrainReply, request, timeout=TRAIN_TIMEOUT_S, service="learner")
    assert len(replies) == 2
    assert {reply.version for reply in replies} == {1}
    assert client.model_versions("pick") == [1]
    # Asked again with the same id (a retry), the request is not trained into another version either.
    assert client.train(request).version == 1
    assert client.model_versions("pick") == [1]


def test_every_training_call_is_its_own_request(two_learners):
    _stack, client = two_learners
    before = client.model_versions("pick")
    # Other seeds (identical settings are answered with the stored version: the next test).
    first, second = client.train(TrainRequest(**QUICK, seed=1)), client.train(TrainRequest(**QUICK, seed=2))
    assert (first.version, second.version) == (before[-1] + 1, before[-1] + 2)
    assert client.model_versions("pick") == [*before, first.version, second.version]


def test_a_training_identical_to_the_latest_version_is_answered_with_it(two_learners):
    stack, client = two_learners
    first = client.train(TrainRequest(**QUICK, seed=7))
    # Another call (its own request id) with the same settings on the same demonstrations: both
    # learners answer with the stored version, and nothing is trained or stored. It comes from
    # another requester: this client's pacing (one waiting training each, a few a second) may still
    # hold it at the learner that answered ``first`` second, which would refuse it as busy.
    with client_session(stack.endpoint) as session:
        same_again = TrainRequest(**QUICK, seed=7, request_id="same-again")
        other_requester = RobocellClient(session, stack.cell)
        again = other_requester.query(client.keys.train, TrainReply, same_again, timeout=TRAIN_TIMEOUT_S)
    assert not first.already_trained and len(again) == 2
    assert {(r.version, r.already_trained, r.train_time_s, tuple(r.demo_ids)) for r in again} == {
        (first.version, True, 0.0, tuple(first.demo_ids))
    }
    assert client.model_versions("pick")[-1] == first.version
    # Other settings, other demonstrations (the same ids in another order, a new one) train anew.
    other = client.train(TrainRequest(**QUICK, seed=8))
    reordered = client.train(TrainRequest(**QUICK, seed=8, demo_ids=list(reversed(other.demo_ids))))
    client.put_demo(synthetic_demonstration(3))
    more = client.train(TrainRequest(**QUICK, seed=8))
    assert [r.version for r in (other, reordered, more)] == [first.version + i for i in (1, 2, 3)]
    assert not any(r.already_trained for r in (other, reordered, more))
