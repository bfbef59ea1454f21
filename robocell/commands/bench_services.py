"""`robocell bench latency` (and `bench load`): RecoveryRequest round trips over real loopback Zenoh.

The embedded router runs in the benchmark process, the three services as their own processes
(`robocell serve`), and every client in a process of its own, so that no Python GIL is shared between
a client and a service. Beside the recovery figures stands the raw Zenoh round trip of an empty query
to an echo queryable in another process: what the transport alone costs.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robocell.commands.output import write_json
from robocell.schemas import METHOD_NAMES

#: Targets of issue 3 (printed beside the figures, never asserted).
TARGETS = {"p50_ms_1_client": 2.0, "p99_ms_1_client": 10.0, "qps_4_clients": 500.0}
ECHO_KEY = "robocell/bench/echo"
SKILL = "reaching"


def register_bench(sub) -> None:
    p = sub.add_parser("latency", help="RecoveryRequest round trips from 1 and 4 clients over loopback Zenoh")
    p.add_argument("--json", type=Path, help="write the figures as JSON here")
    p.add_argument("--requests", type=int, default=1000, help="requests per client (default 1000)")
    p.add_argument("--clients", type=int, nargs="+", default=[1, 4], help="client counts to run (default 1 4)")
    p.add_argument("--via", type=int, default=10, help="via-points per request (default 10)")
    p.add_argument("--points", type=int, default=100, help="query grid length (default 100)")
    p.add_argument("--method", default="mpgpr", choices=METHOD_NAMES)
    p.set_defaults(func=run_latency)
    load = sub.add_parser("load", help="concurrent recovery clients for S seconds: throughput, latency, errors, memory")
    load.add_argument("--clients", type=int, default=4, help="concurrent client processes (default 4)")
    load.add_argument("--seconds", type=float, default=10.0, help="measured duration (default 10)")
    load.add_argument("--via", type=int, default=10, help="via-points per request (default 10)")
    load.add_argument("--points", type=int, default=100, help="query grid length (default 100)")
    load.add_argument("--method", default="mpgpr", choices=METHOD_NAMES)
    load.add_argument("--json", type=Path, help="write the figures as JSON here")
    load.set_defaults(func=run_load)


# -- pieces run in child processes --------------------------------------------------------------------
def _echo_server(endpoint: str, ready, stop) -> None:
    import zenoh

    from robocell.services.zenoh_session import zenoh_config

    session = zenoh.open(zenoh_config(connect=[endpoint]))

    def reply(query):
        with query:
            query.reply(query.key_expr, b"")

    queryable = session.declare_queryable(ECHO_KEY, reply)
    ready.set()
    stop.wait()
    queryable.undeclare()
    session.close()


@dataclass(frozen=True)
class Phase:
    """One measured run: ``kind`` "echo" or "recovery", cycling through ``payloads``, for ``n_requests``
    queries per client or for ``seconds``."""

    kind: str
    payloads: tuple[bytes | None, ...]
    n_requests: int | None = None
    seconds: float | None = None


def _run_phase(session, keys, phase: Phase) -> tuple[list[float], list[float], int, float, float]:
    from robocell.schemas import RecoveryPath

    key = ECHO_KEY if phase.kind == "echo" else keys.recovery
    latencies, plan_ms, errors = [], [], 0
    first = time.perf_counter()
    stop_at = None if phase.seconds is None else first + phase.seconds
    i = 0
    while (phase.n_requests is not None and i < phase.n_requests) or (
        stop_at is not None and time.perf_counter() < stop_at
    ):
        started = time.perf_counter()
        replies = list(session.get(key, payload=phase.payloads[i % len(phase.payloads)], timeout=10))
        if phase.kind == "recovery":  # a real client decodes and validates the path
            if len(replies) != 1 or replies[0].ok is None:
                errors += 1
            else:
                plan_ms.append(RecoveryPath.from_payload(replies[0].ok.payload.to_bytes()).compute_time_ms)
        elif len(replies) != 1:
            errors += 1
        latencies.append(time.perf_counter() - started)
        i += 1
    return latencies, plan_ms, errors, first, time.perf_counter()


def _client_worker(endpoint: str, phases: list[Phase], ready, starts, out) -> None:
    """One client process: for each phase, warm up, report ready, wait for the common start, measure,
    put (latencies s, server plan times ms, errors, t_first, t_last) on ``out``."""
    import zenoh

    from robocell.services.zenoh_session import Keys, zenoh_config

    session = zenoh.open(zenoh_config(connect=[endpoint]))
    keys = Keys()
    for phase, start in zip(phases, starts):
        _run_phase(session, keys, Phase(phase.kind, phase.payloads, n_requests=20))  # warm up routes, caches
        ready.put(True)
        start.wait()
        out.put(_run_phase(session, keys, phase))
    session.close()


class ClientProcesses:
    """``n_clients`` client processes that run the given phases together; ``next_phase()`` runs one and
    returns its figures (the caller may measure the services between phases)."""

    def __init__(self, endpoint: str, n_clients: int, phases: list[Phase]):
        context = multiprocessing.get_context("spawn")
        self.n_clients = n_clients
        self._ready, self._out = context.Queue(), context.Queue()
        self._starts = [context.Event() for _ in phases]
        self._phase = 0
        self._workers = [
            context.Process(target=_client_worker, args=(endpoint, phases, self._ready, self._starts, self._out))
            for _ in range(n_clients)
        ]
        for worker in self._workers:
            worker.start()

    def next_phase(self) -> dict:
        for _ in self._workers:  # all clients start together, after their warm-up
            self._ready.get(timeout=120)
        self._starts[self._phase].set()
        self._phase += 1
        results = [self._out.get(timeout=900) for _ in self._workers]
        if self._phase == len(self._starts):
            for worker in self._workers:
                worker.join(30)
        return summarize(results, self.n_clients)


def summarize(results: list, n_clients: int) -> dict:
    latencies = np.concatenate([np.asarray(r[0]) for r in results]) * 1e3
    plan_ms = np.concatenate([np.asarray(r[1]) for r in results])
    wall = max(r[4] for r in results) - min(r[3] for r in results)
    figures = {
        "clients": n_clients,
        "requests": int(latencies.size),
        "errors": int(sum(r[2] for r in results)),
        "p50_ms": float(np.percentile(latencies, 50)),
        "p99_ms": float(np.percentile(latencies, 99)),
        "mean_ms": float(latencies.mean()),
        "qps": float(latencies.size / wall),
        "seconds": float(wall),
    }
    if plan_ms.size:
        figures["server_plan_p50_ms"] = float(np.percentile(plan_ms, 50))
    return figures


def bench_request(client, n_via: int, n_points: int, method: str, offset: float = 0.01):
    """A RecoveryRequest with ``n_via`` via-points ``offset`` m off the prior mean, on an ``n_points`` grid."""
    from robocell.lfd.skill import plan
    from robocell.schemas import RecoveryRequest, ViaPoint
    from robocell.services.convert import skill_of

    model = client.get_model(SKILL)
    grid = np.linspace(*model.time_range, n_points)
    prior = plan(skill_of(model), "gmr", grid).mean
    index = np.linspace(0.05 * (n_points - 1), 0.95 * (n_points - 1), n_via).astype(int)
    via = [ViaPoint(t=grid[i], position=prior[i] + offset) for i in index]
    return RecoveryRequest(skill=SKILL, via_points=via, n_points=n_points, method=method)


def progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def prepared_stack(data_dir: Path):
    """An embedded stack (services as processes) with the RAIL 'reaching' demos imported and trained.

    The caller closes the session and stops the stack; when preparing fails, both are done here.
    """
    import zenoh

    from robocell.data import RAIL_P01_DIR
    from robocell.schemas import TrainRequest
    from robocell.services.client import RobocellClient
    from robocell.services.importer import demonstrations_from_path
    from robocell.services.launcher import launch_stack

    progress("starting the router and the three services ...")
    stack = launch_stack(data_dir)
    session = None
    try:
        session = zenoh.open(stack.client_config())
        client = RobocellClient(session)
        demos = demonstrations_from_path(RAIL_P01_DIR / SKILL, SKILL)[:5]
        for demo in demos:
            client.put_demo(demo)
        progress(f"imported {len(demos)} RAIL demos; training {SKILL} ...")
        client.train(TrainRequest(skill=SKILL))
    except BaseException:  # the service processes must not outlive a failed benchmark
        if session is not None:
            session.close()
        stack.stop()
        raise
    return stack, session, client


def run_latency(args) -> int:
    with tempfile.TemporaryDirectory(prefix="robocell-bench-") as tmp:
        stack, session, client = prepared_stack(Path(tmp))
        context = multiprocessing.get_context("spawn")
        ready, stop = context.Event(), context.Event()
        echo = context.Process(target=_echo_server, args=(stack.endpoint, ready, stop))
        echo.start()
        try:
            ready.wait(30)
            request = bench_request(client, args.via, args.points, args.method)
            payload = request.to_payload()
            client.recover(request)  # the service caches the model
            figures = {
                "n_points": args.points,
                "n_via": args.via,
                "method": args.method,
                "cpu_count": os.cpu_count(),
                "empty_query": {},
                "recovery": {},
            }
            phases = [
                Phase("echo", (None,), n_requests=args.requests),
                Phase("recovery", (payload,), n_requests=args.requests),
            ]
            for n in args.clients:
                clients = ClientProcesses(stack.endpoint, n, phases)
                progress(f"{n} client(s): empty query x {args.requests} each ...")
                figures["empty_query"][str(n)] = clients.next_phase()
                progress(f"{n} client(s): RecoveryRequest x {args.requests} each ...")
                figures["recovery"][str(n)] = clients.next_phase()
        finally:
            stop.set()
            echo.join(10)
            session.close()
            stack.stop()
    print_latency(figures)
    write_json(args.json, figures)
    return 0


def resident_mb(stack) -> dict[str, float]:
    """Resident memory (MB) of each service process."""
    import psutil

    return {name: psutil.Process(p.pid).memory_info().rss / 2**20 for name, p in sorted(stack.processes.items())}


def run_load(args) -> int:
    with tempfile.TemporaryDirectory(prefix="robocell-load-") as tmp:
        stack, session, client = prepared_stack(Path(tmp))
        try:
            # Distinct requests, so that nothing but the model is reused between them.
            payloads = [
                bench_request(client, args.via, args.points, args.method, offset=0.002 * (k - 8)).to_payload()
                for k in range(16)
            ]
            warm_up = max(1.0, args.seconds / 5)
            clients = ClientProcesses(
                stack.endpoint,
                args.clients,
                [
                    Phase("recovery", tuple(payloads), seconds=warm_up),
                    Phase("recovery", tuple(payloads), seconds=args.seconds),
                    Phase("recovery", tuple(payloads), seconds=args.seconds),
                ],
            )
            progress(f"warm-up: {args.clients} clients for {warm_up:g} s ...")
            clients.next_phase()
            before = resident_mb(stack)
            progress(f"load: {args.clients} clients for {args.seconds:g} s ...")
            figures = clients.next_phase()
            after = resident_mb(stack)
            progress(f"again: {args.clients} clients for {args.seconds:g} s (memory must not keep growing) ...")
            again = clients.next_phase()
            after_again = resident_mb(stack)
        finally:
            session.close()
            stack.stop()
    figures.update(
        method=args.method,
        n_via=args.via,
        n_points=args.points,
        second_run=again,
        rss_mb={"before": before, "after": after, "after_second_run": after_again},
    )
    print(
        f"load: {args.clients} clients x {args.seconds:g} s, {args.method}, {args.via} via-points, "
        f"{args.points}-point grid"
    )
    for label, row in (("run 1", figures), ("run 2", again)):
        print(
            f"  {label}: {row['requests']} requests, {row['qps']:.0f} qps, p50 {row['p50_ms']:.2f} ms, "
            f"p99 {row['p99_ms']:.2f} ms, errors {row['errors']}"
        )
    print(f"  {'service':<12} {'RSS before MB':>14} {'after run 1':>12} {'after run 2':>12}")
    for name in before:
        print(f"  {name:<12} {before[name]:>14.1f} {after[name]:>12.1f} {after_again[name]:>12.1f}")
    write_json(args.json, figures)
    return 0


def print_latency(figures: dict) -> None:
    print(
        f"RecoveryRequest over loopback Zenoh: {figures['n_points']}-point grid, {figures['n_via']} via-points, "
        f"{figures['method']}; services and clients in separate processes on {figures['cpu_count']} cores"
    )
    header = (
        f"{'clients':>7} | {'what':<16} | {'p50 ms':>7} | {'p99 ms':>7} | {'qps':>7} | {'errors':>6} | "
        f"{'plan p50 ms':>11}"
    )
    print(header)
    print("-" * len(header))
    for n in figures["recovery"]:
        for what, row in (("empty query", figures["empty_query"][n]), ("RecoveryRequest", figures["recovery"][n])):
            plan = f"{row['server_plan_p50_ms']:>11.3f}" if "server_plan_p50_ms" in row else f"{'':>11}"
            print(
                f"{n:>7} | {what:<16} | {row['p50_ms']:>7.3f} | {row['p99_ms']:>7.3f} | {row['qps']:>7.0f} | "
                f"{row['errors']:>6} | {plan}"
            )
    print(
        "plan p50 ms: time inside lfd.skill.plan on the service (RecoveryPath.compute_time_ms); the rest of a "
        "round trip is validation, JSON and Zenoh"
    )
    print(
        f"targets: p50 <= {TARGETS['p50_ms_1_client']} ms and p99 <= {TARGETS['p99_ms_1_client']} ms from one "
        f"client, >= {TARGETS['qps_4_clients']:.0f} qps from four"
    )
