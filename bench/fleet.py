"""A fleet of cells over linked Zenoh routers: the harness behind `robocell bench fleet`.

Layout of one run (``cells`` cells, ``routers`` routers, ``replicas`` recovery replicas per cell):

- the routers are Zenoh sessions in router mode in this process, on loopback; router ``k > 0`` connects
  to router 0, so that they form one network;
- cell ``i`` (``cell01``, ``cell02``, ...) belongs to router group ``g = i mod routers``; one service
  host process per group runs the skill store, the learner and the first recovery replica of every
  cell of the group (one Zenoh session, one service object per cell and service, on router ``g``);
  each further replica ``j = 1 .. replicas - 1`` is a process of its own running a recovery service
  for every cell of the group, on router ``(g + j) mod routers``, so that with two or more replicas
  requests also cross the link between routers;
- one client process per cell connects to its group's router, stores a few small demonstrations
  (bench.faults.varied_demonstrations), trains once (two components, no hyperparameter fit), then asks
  its own cell for recovery paths in a loop with RobocellClient.recover (each request to one live
  replica, taken in turn: services.replicas), all clients together for ``seconds``; the baseline
  ``ask="every"`` sends each request to every replica at once and takes the first good reply.

Services of several cells share a process to keep the fleet light (the machine has few cores):
``cells`` client processes plus ``routers x replicas`` service processes per run. Each run also
reports the CPU seconds the service processes, the client processes and the routers (this process)
spent while measured (psutil and the clients' own process time) and the machine's load average,
which say whether the cores, not the replicas, bound the throughput.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import psutil

from robocell.bench.services import SKILL, ClientProcesses, Phase, bench_request, summarize

#: Demonstrations each simulated cell stores before it trains.
DEMOS_PER_CELL = 3
#: Seconds a service host or client may take to start (imports, router links) on a loaded machine.
START_TIMEOUT_S = 300.0


def _stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def cell_names(n_cells: int) -> list[str]:
    """``cell01``, ``cell02``, ... (two digits at least, so that names sort in order)."""
    width = max(2, len(str(n_cells)))
    return [f"cell{i + 1:0{width}d}" for i in range(n_cells)]


# -- pieces run in child processes --------------------------------------------------------------------
def _service_host(endpoint: str, cells: list[str], services: tuple[str, ...], data_dir: str, ready, stop) -> None:
    """One process serving ``services`` for every cell of ``cells`` on one session (stores under
    ``data_dir/<cell>``); sets ``ready`` once every liveliness token is declared, serves until ``stop``."""
    from threadpoolctl import threadpool_limits

    from robocell.services.launcher import make_service
    from robocell.services.zenoh_session import open_session, zenoh_config

    threadpool_limits(limits=1)  # small matrices served concurrently: BLAS threads would only contend
    session = open_session(zenoh_config(connect=[endpoint]), timeout=START_TIMEOUT_S)
    running = [make_service(name, session, cell, Path(data_dir) / cell).start() for cell in cells for name in services]
    ready.set()
    stop.wait()
    for service in running:
        service.close()
    session.close()


def prepare_cell(session, cell: str) -> tuple[bytes, ...]:
    """What a simulated cell does before it asks for paths: wait for its services, store its
    demonstrations, train once; returns the RecoveryRequest payloads it then sends."""
    from robocell.bench.faults import varied_demonstrations
    from robocell.schemas import TrainRequest
    from robocell.services.client import RobocellClient

    client = RobocellClient(session, cell, timeout=60.0)
    client.wait_for_services(timeout=START_TIMEOUT_S)
    seed = int("".join(c for c in cell if c.isdigit()) or 0)
    for demo in varied_demonstrations(DEMOS_PER_CELL, SKILL, seed=seed):
        client.put_demo(demo)
    client.train(TrainRequest(skill=SKILL, n_components=2, fit_hyperparameters=False))
    # Distinct requests, so that nothing but the model is reused between them.
    return tuple(bench_request(client, 5, 50, "mpgpr", offset=0.002 * (k - 4)).to_payload() for k in range(8))


def _cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of a process so far (every thread)."""
    times = psutil.Process(pid).cpu_times()
    return times.user + times.system


# -- one run ------------------------------------------------------------------------------------------
#: How a client asks the replicas: ``one`` live replica per request (RobocellClient.recover), or
#: ``every`` replica at once on the shared key, the first good reply taken (the baseline).
ASK_PHASE = {"one": "client", "every": "client_every"}


def run_fleet(
    n_cells: int,
    n_routers: int,
    n_replicas: int,
    seconds: float,
    data_dir: Path,
    progress: Callable[[str], None],
    ask: str = "one",
) -> dict:
    """One measured run (``ask``: a key of :data:`ASK_PHASE`); returns its figures (the ``runs``
    entry of :func:`fleet`)."""
    from robocell.services.zenoh_session import free_tcp_port, loopback_endpoint, open_router

    endpoints = [loopback_endpoint(free_tcp_port()) for _ in range(n_routers)]
    routers = [open_router(endpoints[0])]
    routers += [open_router(endpoint, connect=[endpoints[0]]) for endpoint in endpoints[1:]]
    cells = cell_names(n_cells)
    groups = [cells[g::n_routers] for g in range(n_routers)]
    context = multiprocessing.get_context("spawn")
    stop = context.Event()
    hosts = []  # (process, ready)
    for g, group in enumerate(groups):
        if not group:
            continue
        layout = [(endpoints[g], ("skill_store", "learner", "recovery"))]
        layout += [(endpoints[(g + j) % n_routers], ("recovery",)) for j in range(1, n_replicas)]
        for endpoint, services in layout:
            ready = context.Event()
            process = context.Process(
                target=_service_host, args=(endpoint, group, services, str(data_dir), ready, stop)
            )
            process.start()
            hosts.append((process, ready))
    clients = None
    try:
        for process, ready in hosts:
            if not ready.wait(START_TIMEOUT_S) or not process.is_alive():
                raise RuntimeError(f"a service host did not start (exit code {process.exitcode})")
        progress(
            f"  {len(hosts)} service processes up; {n_cells} cells import {DEMOS_PER_CELL} demos each and train ..."
        )
        client_endpoints = [endpoints[cells.index(cell) % n_routers] for cell in cells]
        clients = ClientProcesses(
            client_endpoints,
            n_cells,
            [Phase(ASK_PHASE[ask], (b"",), seconds=seconds)],
            cells=cells,
            prepare=prepare_cell,
            ready_timeout=START_TIMEOUT_S,
        )
        clients.wait_ready()
        progress(f"  {n_cells} cells ask for recovery paths for {seconds:g} s ...")
        cpu_before = [_cpu_seconds(process.pid) for process, _ready in hosts]
        router_cpu = _cpu_seconds(os.getpid())  # the routers run in this process, which only waits meanwhile
        total = clients.next_phase()
        router_cpu = _cpu_seconds(os.getpid()) - router_cpu
        host_cpu = [_cpu_seconds(process.pid) - before for (process, _ready), before in zip(hosts, cpu_before)]
        service_cpu = sum(host_cpu)
        load = os.getloadavg()[0]
        per_cell = {r[5]: summarize([r], 1) for r in clients.last_results}
        client_cpu = sum(r[7] for r in clients.last_results)
    finally:
        if clients is not None:
            clients.terminate()
        stop.set()
        for process, _ready in hosts:
            process.join(30)
            if process.is_alive():
                process.kill()
                process.join()
        for router in routers:
            router.close()
    return {
        "cells": n_cells,
        "routers": n_routers,
        "replicas": n_replicas,
        "ask": ask,
        "qps": total["qps"],
        "p50_ms": total["p50_ms"],
        "p99_ms": total["p99_ms"],
        "errors": total["errors"],
        "requests": total["requests"],
        "seconds": total["seconds"],
        "service_processes": len(hosts),
        "cpu": {
            "service_processes_s": service_cpu,
            "per_service_process_s": host_cpu,
            "client_processes_s": client_cpu,
            "routers_s": router_cpu,
            "cores_busy": (service_cpu + client_cpu + router_cpu) / total["seconds"],
            "service_ms_per_request": 1e3 * service_cpu / max(total["requests"], 1),
            "cores": os.cpu_count(),
            "load_average_1min": load,
        },
        "per_cell": {
            cell: {key: figures[key] for key in ("qps", "p50_ms", "p99_ms", "errors", "requests")}
            for cell, figures in sorted(per_cell.items())
        },
    }


def fleet(
    n_cells: int = 16,
    n_routers: int = 2,
    replica_counts: tuple[int, ...] = (1, 2, 4),
    seconds: float = 20.0,
    progress: Callable[[str], None] = _stderr,
    asks: tuple[str, ...] = ("one",),
) -> dict:
    """One run per entry of ``replica_counts`` and of ``asks`` (keys of :data:`ASK_PHASE`), each on a
    fresh fleet: ``{"runs": [...]}``."""
    runs = []
    for n_replicas in replica_counts:
        for ask in asks:
            progress(
                f"fleet: {n_cells} cells, {n_routers} routers, {n_replicas} recovery replica(s) per cell, "
                f"{ask} asked per request ..."
            )
            with tempfile.TemporaryDirectory(prefix="robocell-fleet-") as tmp:
                runs.append(run_fleet(n_cells, n_routers, n_replicas, seconds, Path(tmp), progress, ask))
            run = runs[-1]
            progress(
                f"  {run['qps']:.0f} qps, p50 {run['p50_ms']:.1f} ms, p99 {run['p99_ms']:.1f} ms, "
                f"errors {run['errors']}"
            )
    return {"runs": runs}
