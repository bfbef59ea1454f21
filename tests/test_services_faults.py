"""Faults: kill -9 the skill store while acknowledged demonstrations stream in; nothing acknowledged is lost."""
from __future__ import annotations

import signal
import threading
import time

import zenoh

from lfd.errors import RobocellError
from services.client import RobocellClient
from services.launcher import start_stack
from tests.conftest import synthetic_demonstration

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
