"""Recovery replicas over real Zenoh: each request goes to one live replica (liveliness names them),
and a client fails over to another when its replica stops answering or dies (real processes, kill -9)."""

from __future__ import annotations

import random
import signal
import threading
import time
from collections import Counter

import pytest
import zenoh

from robocell.schemas import RecoveryRequest, ViaPoint
from robocell.services.replicas import LiveReplicas
from robocell.services.zenoh_session import Keys
from tests.helpers import trained_stack, wait_until

REQUEST = RecoveryRequest(skill="pick", via_points=[ViaPoint(t=1.0, position=[0.3, 0.05, 0.2])], n_points=20)


@pytest.fixture(scope="module")
def replicated(tmp_path_factory):
    """Two recovery replicas as processes beside the store and the learner, skill 'pick' trained."""
    with trained_stack(tmp_path_factory.mktemp("replicas"), processes=True, recovery_replicas=2) as (stack, client):
        assert wait_until(lambda: len(client.recovery_replicas().alive()) == 2)
        yield stack, client


def test_each_request_goes_to_one_replica_and_the_replicas_take_turns(replicated):
    stack, client = replicated
    keys = Keys(stack.cell)
    # Every service copies each query it receives to its tap: count them by the key they came on.
    received = Counter()
    lock = threading.Lock()

    def count(sample: zenoh.Sample) -> None:
        with lock:
            received[str(sample.key_expr).rsplit("recovery/plan", 1)[1]] += 1

    subscriber = stack.router.declare_subscriber(f"{keys.root}/tap/recovery/query/recovery/plan/**", count)
    try:
        time.sleep(0.3)  # the subscriber reaches the replicas' sessions
        before = client.failovers
        for i in range(20):
            assert client.recover(REQUEST.model_copy(update={"request_id": f"turns-{i}"})).request_id == f"turns-{i}"
        assert wait_until(lambda: sum(received.values()) >= 20)
        time.sleep(0.2)
    finally:
        subscriber.undeclare()
    replicas = {f"/{replica}" for replica in client.recovery_replicas().alive()}
    assert set(received) == replicas, received  # only the replicas' own keys: never the shared one
    assert sorted(received.values()) == [10, 10] and client.failovers == before


def test_a_stopped_replica_costs_a_failover_and_a_killed_one_ends_its_query_at_once(replicated):
    stack, client = replicated
    replicas = client.recovery_replicas()
    survivors = set(replicas.alive())
    stopped = stack.processes["recovery"]
    stopped.send_signal(signal.SIGSTOP)
    try:
        # Two requests at once take two turns: one of them is sent to the stopped replica first.
        timeout, results = 30.0, {}

        def ask(name: str) -> None:
            results[name] = client.recover(REQUEST.model_copy(update={"request_id": name}), timeout=timeout)

        threads = [threading.Thread(target=ask, args=(name,)) for name in ("a", "b")]
        before = client.failovers
        started = time.monotonic()
        for thread in threads:
            thread.start()
        assert wait_until(lambda: len(results) == 1)
        time.sleep(0.3)
        assert len(results) == 1, "a request sent to a stopped replica came back"
    finally:
        stack.kill_service("recovery", signal.SIGKILL)
    for thread in threads:
        thread.join(timeout)
    # Its query ended when the replica died, long before the try's own timeout (a quarter of 30 s).
    assert sorted(results) == ["a", "b"] and time.monotonic() - started < timeout / 2
    assert client.failovers == before + 1
    assert all(path.request_id == name for name, path in results.items())
    # The dead replica's token goes: the client stops asking it.
    assert wait_until(lambda: len(replicas.alive()) == 1)
    assert set(replicas.alive()) < survivors
    before = client.failovers
    for _ in range(4):
        client.recover(REQUEST)
    assert client.failovers == before


def test_replicas_that_never_answer_cost_tries_not_the_call(replicated):
    # A peer declares twenty replica tokens and queryables that hold every query unanswered. Each try halved
    # the time left, so the tries of the fakes used it all and the shared key got 1 ms: the call failed.
    stack, client = replicated
    keys = Keys(stack.cell)
    held = []
    with zenoh.open(stack.client_config()) as impostor:
        liveliness = impostor.liveliness()
        fakes = [f"fake{i:02d}" for i in range(20)]
        tokens = [liveliness.declare_token(keys.replica_alive("recovery", fake)) for fake in fakes]
        queryables = [impostor.declare_queryable(keys.recovery_replica(fake), held.append) for fake in fakes]
        queryables.append(impostor.declare_queryable(keys.recovery, held.append))  # the shared key too
        try:
            assert wait_until(lambda: len(client.recovery_replicas().alive()) >= 21)
            for i in range(3):
                started = time.monotonic()
                path = client.recover(REQUEST.model_copy(update={"request_id": f"fakes-{i}"}), timeout=4.0)
                assert path.request_id == f"fakes-{i}" and time.monotonic() - started < 4.0
        finally:
            for entity in (*tokens, *queryables):
                entity.undeclare()
            for query in held:
                query.drop()


def test_a_replica_that_does_not_answer_in_time_is_passed_over_for_a_while(replicated):
    # A hung replica whose session lives on kept its turn: every client paid a try's timeout on it once per
    # round (a quarter of a 10 s timeout). Now a try that times out leaves it out of the turns for 10 s.
    stack, client = replicated
    keys = Keys(stack.cell)
    held = []
    with zenoh.open(stack.client_config()) as impostor:
        token = impostor.liveliness().declare_token(keys.replica_alive("recovery", "hung"))
        queryable = impostor.declare_queryable(keys.recovery_replica("hung"), held.append)
        try:
            assert wait_until(lambda: "hung" in client.recovery_replicas().alive())
            for i in range(12):  # at least one round over the three
                assert client.recover(REQUEST.model_copy(update={"request_id": f"hung-{i}"}), timeout=2.0)
        finally:
            queryable.undeclare()
            token.undeclare()
            for query in held:
                query.drop()
    assert len(held) == 1, len(held)  # asked once, then passed over


def test_live_replicas_follow_tokens_and_rotate(router):
    session_router, _endpoint = router
    keys = Keys("turns")
    replicas = LiveReplicas(session_router, keys, "recovery", random.Random(0))
    tokens = [session_router.liveliness().declare_token(keys.replica_alive("recovery", name)) for name in "ab"]
    wildcard = session_router.liveliness().declare_token(keys.replica_alive("recovery", "*"))
    try:
        assert wait_until(lambda: replicas.alive() == ["a", "b"])
        firsts = [replicas.order()[0] for _ in range(4)]
        assert sorted(firsts) == ["a", "a", "b", "b"] and firsts[0] != firsts[1]
        replicas.shun("a")
        assert replicas.order() == ["b"]
        tokens[0].undeclare()
        assert wait_until(lambda: replicas.alive() == ["b"])
    finally:
        for token in (*tokens[1:], wildcard):
            token.undeclare()
        replicas.close()
