"""The live replicas of a service, as Zenoh liveliness tells them, and the order to ask them in.

Each recovery replica (services.recovery) serves the shared key ``robocell/<cell>/recovery/plan`` and a
key of its own, ``recovery/plan/<replica>``, and declares the liveliness token
``alive/recovery/<replica>`` (``<replica>`` is its Zenoh session id). A client keeps one
:class:`LiveReplicas` per session: a liveliness subscriber (with history, so that it also learns the
replicas already up) adds a replica when its token appears and drops it when the token goes, which
happens when the replica closes and when its session dies (a router drops the tokens of a link that
closes). RobocellClient.recover sends each request to one of them in turn and moves on to the next
when it does not answer.
"""

from __future__ import annotations

import random
import threading
import time

import zenoh

from robocell.services.zenoh_session import Keys, is_wild


class LiveReplicas:
    """Replicas of ``service`` whose token is declared, asked in a round-robin that starts at a place
    drawn from ``rng`` (clients spread over the replicas instead of all starting with the first)."""

    def __init__(self, session: zenoh.Session, keys: Keys, service: str, rng: random.Random):
        self._prefix = keys.replica_alive(service, "")
        self._live: list[str] = []
        self._shunned: set[str] = set()
        self._slow_until: dict[str, float] = {}  # replica -> monotonic time until which it is passed over
        self._lock = threading.Lock()
        self._turn = rng.randrange(1 << 30)
        self._subscriber = session.liveliness().declare_subscriber(
            keys.replica_alive(service, "*"), self._on_token, history=True
        )

    def _on_token(self, sample: zenoh.Sample) -> None:
        replica = str(sample.key_expr)[len(self._prefix) :]
        if not replica or is_wild(replica):  # a token on a wildcard names no one replica
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                if replica not in self._live:
                    self._live.append(replica)
            elif replica in self._live:
                self._live.remove(replica)
                self._shunned.discard(replica)
                self._slow_until.pop(replica, None)

    def alive(self) -> list[str]:
        """The replicas whose token is declared, in the order they appeared."""
        with self._lock:
            return list(self._live)

    def order(self) -> list[str]:
        """The live replicas neither shunned nor passed over as slow, each once, the first being the next
        one's turn."""
        now = time.monotonic()
        with self._lock:
            live = [
                replica
                for replica in self._live
                if replica not in self._shunned and self._slow_until.get(replica, 0.0) <= now
            ]
            self._turn += 1
            turn = self._turn
        if not live:
            return []
        start = turn % len(live)
        return live[start:] + live[:start]

    def pass_over(self, replica: str, seconds: float) -> None:
        """Leave ``replica`` out of :meth:`order` for ``seconds``: it did not answer a try in time (hung, or
        stopped while its session lives on); the shared key still reaches it."""
        with self._lock:
            self._slow_until[replica] = time.monotonic() + seconds

    def shun(self, replica: str) -> None:
        """Ask ``replica`` no more while its token lives: it answered as something else than the service."""
        with self._lock:
            self._shunned.add(replica)

    def close(self) -> None:
        self._subscriber.undeclare()
