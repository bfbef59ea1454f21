"""`robocell bench latency` (and `bench load`): RecoveryRequest round trips over real loopback Zenoh.

The embedded router runs in the benchmark process, the three services as their own processes
(`robocell serve`), and every client in a process of its own, so that no Python GIL is shared between
a client and a service. Beside the recovery figures stands the raw Zenoh round trip of an empty query
to an echo queryable in another process: what the transport alone costs.
"""
from __future__ import annotations

import json
import multiprocessing
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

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
    p.add_argument("--method", default="mpgpr", choices=("mpgpr", "promp", "kmp", "gmr"))
    p.set_defaults(func=run_latency)


# -- pieces run in child processes --------------------------------------------------------------------
def _echo_server(endpoint: str, ready, stop) -> None:
    import zenoh

    from services.zenoh_session import zenoh_config

    session = zenoh.open(zenoh_config(connect=[endpoint]))

    def reply(query):
        with query:
            query.reply(query.key_expr, b"")

    queryable = session.declare_queryable(ECHO_KEY, reply)
    ready.set()
    stop.wait()
    queryable.undeclare()
    session.close()


def _client_worker(endpoint: str, payload: bytes | None, kind: str, n_requests: int, start_at: float, out) -> None:
    """Send ``n_requests`` queries one after another; put (latencies s, errors, t_first, t_last) on ``out``."""
    import zenoh

    from schemas import RecoveryPath
    from services.client import RobocellClient
    from services.zenoh_session import zenoh_config

    session = zenoh.open(zenoh_config(connect=[endpoint]))
    client = RobocellClient(session)
    key = ECHO_KEY if kind == "echo" else client.keys.recovery
    for _ in range(20):  # warm up: routes, caches
        list(session.get(key, payload=payload, timeout=10))
    while time.time() < start_at:
        time.sleep(0.001)
    latencies, errors = np.empty(n_requests), 0
    first = time.perf_counter()
    for i in range(n_requests):
        started = time.perf_counter()
        replies = list(session.get(key, payload=payload, timeout=10))
        if kind == "recovery":  # a real client decodes and validates the path
            if len(replies) != 1 or replies[0].ok is None:
                errors += 1
            else:
                RecoveryPath.from_payload(replies[0].ok.payload.to_bytes())
        elif len(replies) != 1:
            errors += 1
        latencies[i] = time.perf_counter() - started
    last = time.perf_counter()
    session.close()
    out.put((latencies.tolist(), errors, first, last))


def run_clients(endpoint: str, payload: bytes | None, kind: str, n_clients: int, n_requests: int) -> dict:
    """Latency figures of ``n_clients`` processes each sending ``n_requests`` queries."""
    context = multiprocessing.get_context("spawn")
    out = context.Queue()
    start_at = time.time() + 2.0 + 0.5 * n_clients  # all clients start together, after their warm-up
    workers = [context.Process(target=_client_worker, args=(endpoint, payload, kind, n_requests, start_at, out))
               for _ in range(n_clients)]
    for worker in workers:
        worker.start()
    results = [out.get(timeout=600) for _ in workers]
    for worker in workers:
        worker.join()
    latencies = np.concatenate([np.asarray(r[0]) for r in results]) * 1e3
    wall = max(r[3] for r in results) - min(r[2] for r in results)
    return {"clients": n_clients, "requests": int(latencies.size), "errors": int(sum(r[1] for r in results)),
            "p50_ms": float(np.percentile(latencies, 50)), "p99_ms": float(np.percentile(latencies, 99)),
            "mean_ms": float(latencies.mean()), "qps": float(latencies.size / wall)}


def bench_request(client, n_via: int, n_points: int, method: str):
    """A RecoveryRequest with ``n_via`` via-points 1 cm off the prior mean, on an ``n_points`` grid."""
    from lfd.skill import plan
    from schemas import RecoveryRequest, ViaPoint
    from services.convert import skill_of

    model = client.get_model(SKILL)
    grid = np.linspace(*model.time_range, n_points)
    prior = plan(skill_of(model), "gmr", grid).mean
    index = np.linspace(0.05 * (n_points - 1), 0.95 * (n_points - 1), n_via).astype(int)
    via = [ViaPoint(t=grid[i], position=prior[i] + 0.01) for i in index]
    return RecoveryRequest(skill=SKILL, via_points=via, n_points=n_points, method=method)


def prepared_stack(data_dir: Path, progress=print):
    """An embedded stack (services as processes) with the RAIL 'reaching' demos imported and trained."""
    import zenoh

    from lfd.demos import RAIL_P01_DIR
    from schemas import TrainRequest
    from services.client import RobocellClient
    from services.importer import demonstrations_from_path
    from services.launcher import launch_stack

    progress("starting the router and the three services ...")
    stack = launch_stack(data_dir)
    session = zenoh.open(stack.client_config())
    client = RobocellClient(session)
    demos = demonstrations_from_path(RAIL_P01_DIR / SKILL, SKILL)[:5]
    for demo in demos:
        client.put_demo(demo)
    progress(f"imported {len(demos)} RAIL demos; training {SKILL} ...")
    client.train(TrainRequest(skill=SKILL))
    return stack, session, client


def run_latency(args) -> int:
    import zenoh  # noqa: F401  (fail early when zenoh is missing)

    def progress(text):
        print(text, file=sys.stderr, flush=True)

    with tempfile.TemporaryDirectory(prefix="robocell-bench-") as tmp:
        stack, session, client = prepared_stack(Path(tmp), progress)
        context = multiprocessing.get_context("spawn")
        ready, stop = context.Event(), context.Event()
        echo = context.Process(target=_echo_server, args=(stack.endpoint, ready, stop))
        echo.start()
        try:
            ready.wait(30)
            request = bench_request(client, args.via, args.points, args.method)
            payload = request.to_payload()
            client.recover(request)  # the service caches the model
            figures = {"n_points": args.points, "n_via": args.via, "method": args.method,
                       "cpu_count": os.cpu_count(), "empty_query": {}, "recovery": {}}
            for n in args.clients:
                progress(f"{n} client(s): empty query x {args.requests} ...")
                figures["empty_query"][str(n)] = run_clients(stack.endpoint, None, "echo", n, args.requests)
                progress(f"{n} client(s): RecoveryRequest x {args.requests} ...")
                figures["recovery"][str(n)] = run_clients(stack.endpoint, payload, "recovery", n, args.requests)
        finally:
            stop.set()
            echo.join(10)
            session.close()
            stack.stop()
    print_latency(figures)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(figures, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def print_latency(figures: dict) -> None:
    print(f"RecoveryRequest over loopback Zenoh: {figures['n_points']}-point grid, {figures['n_via']} via-points, "
          f"{figures['method']}; services and clients in separate processes on {figures['cpu_count']} cores")
    header = f"{'clients':>7} | {'what':<16} | {'p50 ms':>7} | {'p99 ms':>7} | {'qps':>7} | {'errors':>6}"
    print(header)
    print("-" * len(header))
    for n in figures["recovery"]:
        for what, row in (("empty query", figures["empty_query"][n]), ("RecoveryRequest", figures["recovery"][n])):
            print(f"{n:>7} | {what:<16} | {row['p50_ms']:>7.3f} | {row['p99_ms']:>7.3f} | {row['qps']:>7.0f} | "
                  f"{row['errors']:>6}")
    print(f"targets: p50 <= {TARGETS['p50_ms_1_client']} ms and p99 <= {TARGETS['p99_ms_1_client']} ms from one "
          f"client, >= {TARGETS['qps_4_clients']:.0f} qps from four")
