"""Faults with the services as processes: kill -9 the store mid-stream, kill and restart the recovery
service, restart the router, kill the learner mid-training. Nothing acknowledged is lost, nothing partial
becomes visible, everything serves again by itself. Times are printed (-s), never asserted."""
from __future__ import annotations

import signal
import threading
import time

import pytest
import zenoh

from lfd.errors import RobocellError
from schemas import RecoveryRequest, TrainRequest, ViaPoint
from services.client import RobocellClient
from services.errors import ServiceError, ServiceUnavailableError
from services.launcher import start_stack
from services.zenoh_session import open_router
from tests.conftest import RAIL_SKILL, synthetic_demonstration

N_DEMOS = 1000
KILL_AFTER = 300


def test_kill_9_store_during_acknowledged_stream_loses_nothing(tmp_path):
    demos = [synthetic_demonstration(i, skill="stream", n=20) for i in range(N_DEMOS)]
    acked: dict[str, bool] = {}  # demo id -> duplicate flag of its acknowledgement
    failures = []
    with start_stack(tmp_path, services=("skill_store",)) as stack:
        session = zenoh.open(stack.client_config())
        client = RobocellClient(session, timeout=2.0)

        def stream():
            for demo in demos:
                deadline = time.monotonic() + 60
                while True:  # a real sender retries until acknowledged
                    try:
                        acked[demo.demo_id] = client.put_demo(demo).duplicate
                        break
                    except RobocellError as exc:
                        failures.append(exc.code)
                        if time.monotonic() > deadline:
                            raise
                        time.sleep(0.05)

        sender = threading.Thread(target=stream)
        sender.start()
        try:
            while len(acked) < KILL_AFTER:
                assert sender.is_alive()
                time.sleep(0.005)
            stack.kill_service("skill_store", signal.SIGKILL)
            killed_at = len(acked)
            stack.start_service("skill_store")
            stack.wait_ready(("skill_store",))
        finally:
            sender.join(timeout=120)
        assert not sender.is_alive() and len(acked) == N_DEMOS
        assert failures, "the kill went unnoticed: no request failed"
        # Restart once more, cleanly, and read everything back.
        stack.kill_service("skill_store", signal.SIGTERM)
        stack.start_service("skill_store")
        stack.wait_ready(("skill_store",))
        stored = {s.demo_id for s in client.list_demos("stream")}
        assert stored == {d.demo_id for d in demos}
        lost = [d.demo_id for d in demos if client.get_demo("stream", d.demo_id) != d]
        assert lost == []
        session.close()
    quarantine = list((tmp_path / "store" / "quarantine").glob("*.reason.txt"))
    print(f"acknowledged {N_DEMOS}, killed after {killed_at}, failed requests {len(failures)}, "
          f"re-acknowledged as duplicates {sum(acked.values())}, quarantined {len(quarantine)}, lost 0")


def serve_again_seconds(probe, timeout: float = 60.0) -> float:
    """Seconds until ``probe()`` succeeds (RobocellErrors while the service is away are retried)."""
    started = time.monotonic()
    while True:
        try:
            probe()
            return time.monotonic() - started
        except RobocellError:
            assert time.monotonic() - started < timeout, "never served again"
            time.sleep(0.02)


@pytest.fixture
def trained_stack(tmp_path):
    """Services as processes; skill 'pick' trained twice (latest version 2)."""
    with start_stack(tmp_path) as stack:
        session = zenoh.open(stack.client_config())
        client = RobocellClient(session, timeout=2.0)
        for i in range(3):
            client.put_demo(synthetic_demonstration(i))
        for k in (2, 3):
            client.train(TrainRequest(skill="pick", n_components=k, fit_hyperparameters=False))
        try:
            yield stack, client
        finally:
            session.close()


def test_killed_recovery_service_serves_the_latest_model_after_restart(trained_stack):
    stack, client = trained_stack
    request = RecoveryRequest(skill="pick", via_points=[ViaPoint(t=1.0, position=[0.2, 0.1, 0.22])])
    assert client.recover(request.model_copy(update={"model_version": 2})).model_version == 2
    assert client.recover(request).model_version == 2  # the pinned newer version became the latest
    stack.kill_service("recovery", signal.SIGKILL)
    with pytest.raises(ServiceUnavailableError):
        client.recover(request)
    stack.start_service("recovery")
    seconds = serve_again_seconds(lambda: client.recover(request))
    assert client.recover(request).model_version == 2
    print(f"recovery killed and restarted: serving version 2 again after {seconds:.2f} s (process start included)")


def test_services_reconnect_after_a_router_restart(trained_stack):
    stack, client = trained_stack
    request = RecoveryRequest(skill="pick")
    stack.router.close()
    time.sleep(1.0)
    stack.router = open_router(stack.endpoint)
    seconds = serve_again_seconds(lambda: client.recover(request))
    assert client.get_model("pick").version == 2
    assert client.put_demo(synthetic_demonstration(7)).kind == "demo"
    print(f"router restarted: services and client serving again after {seconds:.2f} s")


def test_killing_the_learner_mid_training_leaves_no_partial_model(trained_stack, rail_demos):
    stack, client = trained_stack
    for demo in rail_demos:
        client.put_demo(demo)
    outcome = []

    def train():
        try:  # a fine grid makes the hyperparameter fit take many seconds
            outcome.append(client.train(TrainRequest(skill=RAIL_SKILL, n_points=1000), timeout=60))
        except RobocellError as exc:
            outcome.append(exc)

    pending = threading.Thread(target=train)
    pending.start()
    time.sleep(1.5)
    stack.kill_service("learner", signal.SIGKILL)
    pending.join(90)
    assert isinstance(outcome[0], ServiceUnavailableError), outcome
    with pytest.raises(ServiceError) as caught:
        client.get_model(RAIL_SKILL)
    assert caught.value.code == "not_found"
    assert not list((stack.data_dir / "store" / "models").glob(f"{RAIL_SKILL}/*"))
    stack.start_service("learner")
    stack.wait_ready(("learner",))
    assert client.train(TrainRequest(skill=RAIL_SKILL, fit_hyperparameters=False), timeout=60).version == 1
