"""Honest latency under floods: the harness behind `robocell bench abuse`.

The services run as their own processes on an embedded router (bench.services.prepared_stack: RAIL
'reaching' trained). An honest client in this process asks for recovery paths, one at a time, first
on a quiet cell, then while an attacker process floods one endpoint:

* ``plan_flood``: thousands of RecoveryRequests outstanding at once from one session;
* ``full_listing_flood``: ``demos/<skill>/*?full`` listings of large demonstrations, back to back;
* ``train_flood``: TrainRequests, many outstanding, each within the training bounds;
* ``oversized_request``: RecoveryRequests far above the transport's message cap.

For each it reports the honest client's p99 latency and errors, the peak resident memory of the
service under attack, and whether the attack met the targets (:func:`verdict`): honest p99 within
``P99_FACTOR_TARGET`` x the quiet p99, no honest error, and the target's peak memory within
``FLAT_MEMORY_MB`` of its quiet peak.

A quiet phase follows every attack too, and the quiet p99 is that of all quiet phases' requests
together: on a machine shared with other work the load drifts over the run, and consecutive quiet
phases of one run gave p99 from 3.3 to 30 ms, so a single quiet phase made every ratio depend on that
one phase's luck. The first phase's p99 alone and each quiet phase's are reported beside it.
"""

from __future__ import annotations

import multiprocessing
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from robocell.bench.services import SKILL, bench_request, prepared_stack

BULK_SKILL = "bulk"
ATTACKS = ("plan_flood", "full_listing_flood", "train_flood", "oversized_request")
#: The service each attack aims at (its memory is reported).
TARGET = {
    "plan_flood": "recovery",
    "full_listing_flood": "skill_store",
    "train_flood": "learner",
    "oversized_request": "recovery",
}


#: Targets per attack: honest p99 within this factor of the quiet p99 ...
P99_FACTOR_TARGET = 3.0
#: ... and the service's peak resident memory within this many MB of its quiet peak ("flat").
FLAT_MEMORY_MB = 50.0


def verdict(quiet_p99_ms: float, quiet_rss_mb: float, attack: dict) -> dict:
    """The targets of one attack's figures and whether each is met (p99, errors, memory, all)."""
    p99_target, rss_target = P99_FACTOR_TARGET * quiet_p99_ms, quiet_rss_mb + FLAT_MEMORY_MB
    met = {
        "p99": attack["honest_p99_ms"] <= p99_target,
        "errors": attack["honest_errors"] == 0,
        "memory": attack["service_rss_mb"] <= rss_target,
    }
    return {"target_p99_ms": p99_target, "target_rss_mb": rss_target, "met": met | {"all": all(met.values())}}


def _stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _attacker(endpoint: str, attack: str, outstanding: int, started, stop, counts) -> None:
    """Child process: keep ``outstanding`` queries of ``attack`` in flight until ``stop`` is set."""
    import zenoh

    from robocell.schemas import RecoveryRequest, TrainRequest
    from robocell.services.zenoh_session import Keys, zenoh_config

    keys = Keys()
    session = zenoh.open(zenoh_config(connect=[endpoint]))
    if attack == "plan_flood":
        key, payload = keys.recovery, RecoveryRequest(skill=SKILL, n_points=100, learned_path=True).to_payload()
    elif attack == "full_listing_flood":
        key, payload = keys.demos(BULK_SKILL) + "?full", None
    elif attack == "train_flood":
        key, payload = keys.train, TrainRequest(skill=SKILL, fit_hyperparameters=False).to_payload()
    else:
        key, payload = keys.recovery, b'{"skill": "x", "pad": "' + b"x" * (64 * 2**20) + b'"}'
    lock = threading.Condition()
    state = {"in_flight": 0, "sent": 0, "ok": 0, "err": 0}

    def on_reply(reply) -> None:
        with lock:
            state["ok" if reply.ok is not None else "err"] += 1

    def on_done() -> None:
        with lock:
            state["in_flight"] -= 1
            lock.notify()

    started.set()
    while not stop.is_set():
        with lock:
            while state["in_flight"] >= outstanding and not stop.is_set():
                lock.wait(0.05)
            state["in_flight"] += 1
            state["sent"] += 1
        session.get(key, zenoh.handlers.Callback(on_reply, on_done), payload=payload, timeout=30)
    counts.update(state)
    session.close()


def _percentile_ms(latencies: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(latencies) * 1e3, q)) if latencies else float("nan")


def _honest_run(client, request, seconds: float) -> tuple[list[float], int]:
    latencies, errors = [], 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        started = time.perf_counter()
        try:
            client.recover(request)
            latencies.append(time.perf_counter() - started)
        except Exception:  # an honest request that failed is the figure, whatever the cause
            errors += 1
        time.sleep(0.005)
    return latencies, errors


class PeakMemory:
    """Samples the resident memory (MB) of the stack's service processes every 0.1 s, and counts the
    CPU seconds they, this process (router and honest client) and ``others`` (the attacker) use."""

    def __init__(self, stack, others: dict[str, int] | None = None):
        import os

        import psutil

        self._processes = {name: psutil.Process(p.pid) for name, p in stack.processes.items()}
        self._cpu_of = self._processes | {"bench": psutil.Process(os.getpid())}
        self._cpu_of |= {name: psutil.Process(pid) for name, pid in (others or {}).items()}
        self.peak = {name: 0.0 for name in self._processes}
        self.cpu_s: dict[str, float] = {}
        self._cpu_start = {name: self._cpu(name) for name in self._cpu_of}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)

    def _sample(self) -> None:
        while not self._stop.wait(0.1):
            for name, process in self._processes.items():
                try:
                    self.peak[name] = max(self.peak[name], process.memory_info().rss / 2**20)
                except Exception:  # a process that died has no memory left to report
                    pass

    def __enter__(self) -> PeakMemory:
        self._thread.start()
        return self

    def _cpu(self, name: str) -> float:
        try:
            times = self._cpu_of[name].cpu_times()
            return times.user + times.system
        except Exception:  # gone
            return float("nan")

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.cpu_s = {name: self._cpu(name) - start for name, start in self._cpu_start.items()}


def bulk_demonstrations(n_demos: int, n_samples: int, dim: int = 16):
    """Large demonstrations for the full-listing flood (seeded)."""
    from robocell.schemas import Demonstration

    rng = np.random.default_rng(0)
    times = np.linspace(0.0, 10.0, n_samples)
    return [
        Demonstration(skill=BULK_SKILL, demo_id=f"b{i:03d}", times=times, positions=rng.normal(size=(n_samples, dim)))
        for i in range(n_demos)
    ]


def abuse(
    seconds: float = 8.0,
    attacks: tuple[str, ...] = ATTACKS,
    outstanding: int = 2000,
    bulk_demos: int = 6,
    bulk_samples: int = 10_000,
    progress: Callable[[str], None] = _stderr,
) -> dict:
    """Quiet honest p99, then honest p99, honest errors and the target's peak memory during each attack."""
    with tempfile.TemporaryDirectory(prefix="robocell-abuse-") as tmp:
        stack, session, client = prepared_stack(Path(tmp), progress)
        try:
            if "full_listing_flood" in attacks:
                progress(f"storing {bulk_demos} demonstrations of {bulk_samples} x 16 for the listing flood ...")
                for demo in bulk_demonstrations(bulk_demos, bulk_samples):
                    client.put_demo(demo)
            request = bench_request(client, n_via=3, n_points=100, method="mpgpr")
            client.recover(request)
            progress(f"quiet: honest RecoveryRequests for {seconds:g} s ...")
            with PeakMemory(stack) as memory:
                latencies, quiet_errors = _honest_run(client, request, seconds)
            quiet_phases = [latencies]
            figures = {
                "seconds": seconds,
                "outstanding": outstanding,
                "quiet_p99_first_ms": _percentile_ms(latencies, 99),
                "quiet_rss_mb": memory.peak,
                "quiet_cpu_s": memory.cpu_s,
                "targets": {"p99_factor": P99_FACTOR_TARGET, "flat_memory_mb": FLAT_MEMORY_MB},
                "attacks": {},
            }
            context = multiprocessing.get_context("spawn")
            for attack in attacks:
                progress(f"{attack}: attacker floods {TARGET[attack]}, honest client measures for {seconds:g} s ...")
                started, stop = context.Event(), context.Event()
                counts = context.Manager().dict()
                attacker = context.Process(
                    target=_attacker, args=(stack.endpoint, attack, outstanding, started, stop, counts)
                )
                attacker.start()
                try:
                    started.wait(30)
                    time.sleep(0.5)  # the flood builds up
                    with PeakMemory(stack, {"attacker": attacker.pid}) as memory:
                        latencies, errors = _honest_run(client, request, seconds)
                finally:
                    stop.set()
                    attacker.join(60)
                    if attacker.is_alive():
                        attacker.kill()
                figures["attacks"][attack] = result = {
                    "target": TARGET[attack],
                    "honest_p99_ms": _percentile_ms(latencies, 99),
                    "honest_p50_ms": _percentile_ms(latencies, 50),
                    "honest_requests": len(latencies),
                    "honest_errors": errors,
                    "service_rss_mb": memory.peak[TARGET[attack]],
                    "attacker": dict(counts),
                    "cpu_s": memory.cpu_s,
                }
                time.sleep(1.0)  # let the queues drain before the quiet phase
                progress(f"quiet again: honest RecoveryRequests for {seconds:g} s ...")
                latencies, errors = _honest_run(client, request, seconds)
                quiet_phases.append(latencies)
                quiet_errors += errors
            pooled = [latency for phase in quiet_phases for latency in phase]
            figures |= {
                "quiet_p99_ms": _percentile_ms(pooled, 99),
                "quiet_p50_ms": _percentile_ms(pooled, 50),
                "quiet_requests": len(pooled),
                "quiet_errors": quiet_errors,
                "quiet_p99_per_phase_ms": [_percentile_ms(phase, 99) for phase in quiet_phases],
            }
            for attack, result in figures["attacks"].items():
                result |= verdict(figures["quiet_p99_ms"], figures["quiet_rss_mb"][TARGET[attack]], result)
        finally:
            session.close()
            stack.stop()
    return figures
