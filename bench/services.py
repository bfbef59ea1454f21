"""Recovery latency and load over real loopback Zenoh: the harness behind `robocell bench latency` and
`robocell bench load`.

The embedded router runs in the benchmark process, the three services as their own processes
(`robocell serve`), and every client in a process of its own, so that no Python GIL is shared between
a client and a service. Every session is a Zenoh client of that one router, as under `robocell up`:
each query and reply crosses the router (two loopback hops each way), and the router's work is counted
in the benchmark process's CPU. Beside the recovery figures stands the raw Zenoh round trip of an empty
query to an echo queryable in another process: what the transport alone costs, back to back and with
each client idle 1 ms before each query (on this machine a core left idle wakes slower and cold, which
back-to-back queries never show and every recovery answer pays). One client's RobocellClient requests
are also timed with a long gap between them (half a second by default): what a cell waits for a recovery
path when an anomaly comes after a while of nominal work, with every process on the path idle before it
(no target is set for it). Each phase also reports
the CPU ms every process used per answer (``cpu_ms_per_answer``): on two cores, N answers a second leave
2000 / N CPU ms for each, summed over the clients, the router and the service.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robocell.lfd.errors import InputError, RobocellError
from robocell.services.cpu_latency import checked_cpu_latency, cpu_latency_held, current_cpu_latency_us
from robocell.services.zenoh_session import DEFAULT_CELL

#: The latency targets printed beside the figures (met or not), never asserted: one client's round trip
#: p50 and p99, and the recovery answers per second of four clients together.
TARGETS = {"p50_ms_1_client": 1.0, "p99_ms_1_client": 3.0, "qps_4_clients": 1500.0}
ECHO_KEY = "robocell/bench/echo"
SKILL = "reaching"


def _stderr(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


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
    queries per client or for ``seconds``; each client sleeps ``pause_s`` before each query (not timed)."""

    kind: str
    payloads: tuple[bytes | None, ...]
    n_requests: int | None = None
    seconds: float | None = None
    pause_s: float = 0.0


#: Phase kinds that ask through RobocellClient: ``client`` (recover: one replica per request) and
#: ``client_every`` (every replica asked, the first good reply taken).
CLIENT_KINDS = ("client", "client_every")


def _run_phase(session, keys, phase: Phase) -> tuple[list[float], list[float], int, float, float, dict[str, int]]:
    """Run ``phase``: (latencies s, server plan times ms, errors, t_first, t_last, errors by code)."""
    from robocell.schemas import RecoveryPath
    from robocell.services.admission import request_attachment
    from robocell.services.client import RobocellClient, error_of

    key = ECHO_KEY if phase.kind == "echo" else keys.recovery
    client = RobocellClient(session, keys.cell, timeout=10.0)
    latencies, plan_ms, codes = [], [], {}
    first = time.perf_counter()
    stop_at = None if phase.seconds is None else first + phase.seconds
    i = 0
    while (phase.n_requests is not None and i < phase.n_requests) or (
        stop_at is not None and time.perf_counter() < stop_at
    ):
        if phase.pause_s:
            time.sleep(phase.pause_s)
        started = time.perf_counter()
        payload = phase.payloads[i % len(phase.payloads)]
        error = None
        if phase.kind in CLIENT_KINDS:
            try:
                if phase.kind == "client":  # RobocellClient.recover: one live replica asked, another if it fails
                    path = client.recover(payload)
                else:  # every replica asked on the shared key, the first good reply taken
                    path = client.query_one(key, RecoveryPath, payload, service="recovery")
                plan_ms.append(path.compute_time_ms)
            except RobocellError as exc:
                error = exc.code
        elif phase.kind == "recovery":  # a plain Zenoh get that says who asks, as an honest client does
            attachment = request_attachment(client.requester, time.time() + 10.0)
            replies = list(session.get(key, payload=payload, timeout=10, attachment=attachment))
            if len(replies) != 1:
                error = "replies" if replies else "no_reply"
            elif replies[0].ok is None:
                error = error_of(replies[0].err, key, 10.0).code
            else:  # a real client decodes and validates the path
                plan_ms.append(RecoveryPath.from_payload(replies[0].ok.payload.to_bytes()).compute_time_ms)
        elif len(list(session.get(key, payload=payload, timeout=10))) != 1:
            error = "no_reply"
        latencies.append(time.perf_counter() - started)
        if error is not None:
            codes[error] = codes.get(error, 0) + 1
        i += 1
    return latencies, plan_ms, sum(codes.values()), first, time.perf_counter(), codes


def _client_worker(endpoint: str, phases: list[Phase], ready, starts, out, cell: str, prepare) -> None:
    """One client process of ``cell``: ``prepare(session, cell)`` (when given) returns the payloads of
    every phase; then for each phase, warm up, report ready, wait for the common start, measure,
    put (latencies s, server plan times ms, errors, t_first, t_last, cell, errors by code, CPU s of this
    process while measuring) on ``out``."""
    import zenoh

    from robocell.services.zenoh_session import Keys, zenoh_config

    session = zenoh.open(zenoh_config(connect=[endpoint]))
    keys = Keys(cell)
    if prepare is not None:
        payloads = prepare(session, cell)
        phases = [dataclasses.replace(phase, payloads=payloads) for phase in phases]
    for phase, start in zip(phases, starts):
        # Warm up routes and caches, back to back (a phase of long pauses would otherwise wait through 20 of them).
        _run_phase(session, keys, dataclasses.replace(phase, n_requests=20, seconds=None, pause_s=0.0))
        ready.put(True)
        start.wait()
        cpu = time.process_time()
        *figures, codes = _run_phase(session, keys, phase)
        out.put((*figures, cell, codes, time.process_time() - cpu))
    session.close()


class ClientProcesses:
    """``n_clients`` client processes that run the given phases together; ``next_phase()`` runs one and
    returns its figures (the caller may measure the services between phases), ``last_results`` the raw
    results of each client (see ``_client_worker``).

    ``endpoint`` is one router for every client or a list with one per client; ``cells`` the cell of
    each client (default: the default cell); ``prepare`` a picklable ``(session, cell) -> payloads``
    each client runs first (e.g. import and train), replacing the phases' payloads.
    """

    def __init__(
        self,
        endpoint: str | list[str],
        n_clients: int,
        phases: list[Phase],
        cells: list[str] | None = None,
        prepare: Callable | None = None,
        ready_timeout: float = 120.0,
    ):
        context = multiprocessing.get_context("spawn")
        self.n_clients = n_clients
        self.last_results: list = []
        self._ready_timeout = ready_timeout
        self._ready, self._out = context.Queue(), context.Queue()
        self._starts = [context.Event() for _ in phases]
        self._phase = 0
        self._ready_for = -1  # the last phase every client reported ready for
        endpoints = [endpoint] * n_clients if isinstance(endpoint, str) else list(endpoint)
        cells = cells or [DEFAULT_CELL] * n_clients
        self._workers = [
            context.Process(
                target=_client_worker,
                args=(endpoints[i], phases, self._ready, self._starts, self._out, cells[i], prepare),
            )
            for i in range(n_clients)
        ]
        for worker in self._workers:
            worker.start()

    def wait_ready(self) -> None:
        """Block until every client is ready for the next phase (prepared and warmed up)."""
        if self._ready_for < self._phase:
            for _ in self._workers:
                self._ready.get(timeout=self._ready_timeout)
            self._ready_for = self._phase

    def next_phase(self) -> dict:
        self.wait_ready()  # all clients start together, after their warm-up
        self._starts[self._phase].set()
        self._phase += 1
        self.last_results = [self._out.get(timeout=900) for _ in self._workers]
        if self._phase == len(self._starts):
            for worker in self._workers:
                worker.join(30)
        return summarize(self.last_results, self.n_clients)

    def terminate(self) -> None:
        """Stop every client still running (after a failure)."""
        for worker in self._workers:
            if worker.is_alive():
                worker.terminate()
                worker.join(10)


def summarize(results: list, n_clients: int) -> dict:
    latencies = np.concatenate([np.asarray(r[0]) for r in results]) * 1e3
    plan_ms = np.concatenate([np.asarray(r[1]) for r in results])
    wall = max(r[4] for r in results) - min(r[3] for r in results)
    figures = {
        "clients": n_clients,
        "requests": int(latencies.size),
        "errors": int(sum(r[2] for r in results)),
        "error_codes": {
            code: sum(r[6].get(code, 0) for r in results) for code in sorted({c for r in results for c in r[6]})
        },
        "p50_ms": float(np.percentile(latencies, 50)),
        "p99_ms": float(np.percentile(latencies, 99)),
        "mean_ms": float(latencies.mean()),
        "qps": float(latencies.size / wall),
        "seconds": float(wall),
    }
    if plan_ms.size:
        figures["server_plan_p50_ms"] = float(np.percentile(plan_ms, 50))
    return figures


def bench_request(client, n_via: int, n_points: int, method: str, offset: float = 0.01, reply_encoding: str = "json"):
    """A RecoveryRequest with ``n_via`` via-points ``offset`` m off the prior mean, on an ``n_points`` grid,
    asking for its reply in ``reply_encoding``."""
    from robocell.lfd.skill import plan
    from robocell.schemas import RecoveryRequest, ViaPoint
    from robocell.services.convert import skill_of

    model = client.get_model(SKILL)
    grid = np.linspace(*model.time_range, n_points)
    prior = plan(skill_of(model), "gmr", grid).mean
    index = np.linspace(0.05 * (n_points - 1), 0.95 * (n_points - 1), n_via).astype(int)
    via = [ViaPoint(t=grid[i], position=prior[i] + offset) for i in index]
    return RecoveryRequest(skill=SKILL, via_points=via, n_points=n_points, method=method, reply_encoding=reply_encoding)


def prepared_stack(data_dir: Path, progress: Callable[[str], None] = _stderr, services=None, orientation: bool = True):
    """An embedded stack (``services`` as processes, default all three) with the RAIL 'reaching' demos
    imported and trained (with its orientation model unless ``orientation`` is false: positions only).

    The caller closes the session and stops the stack; when preparing fails, both are done here.
    """
    import zenoh

    from robocell.data import RAIL_P01_DIR
    from robocell.schemas import TrainRequest
    from robocell.services.client import RobocellClient
    from robocell.services.importer import demonstrations_from_path
    from robocell.services.launcher import launch_stack

    progress("starting the router and the services ...")
    stack = launch_stack(data_dir) if services is None else launch_stack(data_dir, services=services)
    session = None
    try:
        session = zenoh.open(stack.client_config())
        client = RobocellClient(session)
        demos = demonstrations_from_path(RAIL_P01_DIR / SKILL, SKILL)[:5]
        for demo in demos:
            client.put_demo(demo)
        progress(f"imported {len(demos)} RAIL demos; training {SKILL} ...")
        client.train(TrainRequest(skill=SKILL, orientation=orientation))
    except BaseException:  # the service processes must not outlive a failed benchmark
        if session is not None:
            session.close()
        stack.stop()
        raise
    return stack, session, client


def latency(
    n_requests: int = 1000,
    client_counts: tuple[int, ...] = (1, 4),
    n_via: int = 10,
    n_points: int = 100,
    method: str = "mpgpr",
    progress: Callable[[str], None] = _stderr,
    reply_encoding: str = "packed",
    positions_only: bool = False,
    idle_requests: int = 20,
    idle_gap_s: float = 0.5,
    cpu_latency_us: int | None = None,
) -> dict:
    """Empty-query and RecoveryRequest round trips, ``n_requests`` per client, for each of ``client_counts``
    concurrent client processes, in one run. Returns the figures by client count: ``empty_query`` (back to
    back), ``empty_query_paced`` (each client IDLE_GAP_S idle before each query, as the router and the service
    are between one client's recovery requests), ``recovery`` (a plain Zenoh get with the request attachment,
    the path parsed and validated, the reply in ``reply_encoding``), ``recovery_json`` (the same with the default
    JSON reply) and ``robocell_client`` (RobocellClient.recover: one replica asked, the reply's responder
    checked, in ``reply_encoding``). With one client (when 1 is among ``client_counts``) also
    ``robocell_client_idle``: ``idle_requests`` RobocellClient requests ``idle_gap_s`` apart, as a cell asks
    when an anomaly comes after a while of nominal work, and ``empty_query_idle``, as many empty queries as
    far apart (0 requests: neither is run).
    With ``positions_only`` the skill is learned without its orientation model (paths of positions only).
    With ``cpu_latency_us`` every phase runs a second time, for each client count right after the first,
    while this process holds the CPUs' wake-up latency at that many microseconds (services.cpu_latency, as
    ``robocell up --cpu-latency-us`` does): those figures, by the same keys, under ``cpu_latency`` (with
    ``us``, ``held``, their ``targets`` and ``limit_before_us``, the system's limit before: one another process
    held, when below the kernel's default)."""
    checked_cpu_latency(cpu_latency_us)
    if not idle_requests >= 0:
        raise InputError(
            f"--idle-requests must be 0 or more, got {idle_requests}", field="--idle-requests", value=idle_requests
        )
    if not 0 <= idle_gap_s < float("inf"):  # also NaN
        raise InputError(
            f"--idle-gap must be a finite number of seconds >= 0, got {idle_gap_s}",
            field="--idle-gap",
            value=idle_gap_s,
        )
    with tempfile.TemporaryDirectory(prefix="robocell-bench-") as tmp:
        stack, session, client = prepared_stack(Path(tmp), progress, orientation=not positions_only)
        context = multiprocessing.get_context("spawn")
        ready, stop = context.Event(), context.Event()
        echo = context.Process(target=_echo_server, args=(stack.endpoint, ready, stop))
        echo.start()
        try:
            ready.wait(30)
            request = bench_request(client, n_via, n_points, method, reply_encoding=reply_encoding)
            payload = request.to_payload()
            json_payload = request.model_copy(update={"reply_encoding": "json"}).to_payload()
            client.recover(request)  # the service caches the model
            progress("the budget of one answer, in this process ...")
            steps = budget(client.get_model(SKILL), request)
            figures = {
                "n_points": n_points,
                "n_via": n_via,
                "method": method,
                "reply_encoding": reply_encoding,
                "positions_only": positions_only,
                "cpu_count": os.cpu_count(),
                **{kind: {} for kind in MEASURED_KINDS},
                "idle_gap_s": idle_gap_s,
            }
            phases = [
                Phase("echo", (None,), n_requests=n_requests),
                Phase("echo", (None,), n_requests=n_requests, pause_s=IDLE_GAP_S),
                Phase("recovery", (payload,), n_requests=n_requests),
                Phase("recovery", (json_payload,), n_requests=n_requests),
                Phase("client", (payload,), n_requests=n_requests),
            ]
            idle = [
                Phase("echo", (None,), n_requests=idle_requests, pause_s=idle_gap_s),
                Phase("client", (payload,), n_requests=idle_requests, pause_s=idle_gap_s),
            ]

            def measure_pass(clients: ClientProcesses, n: int, out: dict, with_idle: bool) -> None:
                """The clients' next phases, in the order above, into ``out[kind][str(n)]``."""
                progress(f"{n} client(s): empty query x {n_requests} each ...")
                out["empty_query"][str(n)] = cpu_measured(clients, stack, echo.pid)
                progress(f"{n} client(s): empty query x {n_requests} each, {IDLE_GAP_S * 1e3:g} ms apart ...")
                out["empty_query_paced"][str(n)] = cpu_measured(clients, stack, echo.pid)
                progress(f"{n} client(s): RecoveryRequest x {n_requests} each, plain Zenoh get, {reply_encoding} ...")
                out["recovery"][str(n)] = cpu_measured(clients, stack, echo.pid)
                progress(f"{n} client(s): RecoveryRequest x {n_requests} each, plain Zenoh get, json ...")
                out["recovery_json"][str(n)] = cpu_measured(clients, stack, echo.pid)
                progress(f"{n} client(s): RecoveryRequest x {n_requests} each, RobocellClient, {reply_encoding} ...")
                out["robocell_client"][str(n)] = cpu_measured(clients, stack, echo.pid)
                if with_idle:  # no CPU per answer: over these seconds the processes' own background work swamps it
                    progress(f"1 client: empty query x {idle_requests}, {idle_gap_s:g} s apart ...")
                    out["empty_query_idle"]["1"] = clients.next_phase()
                    progress(f"1 client: RecoveryRequest x {idle_requests}, RobocellClient, {idle_gap_s:g} s apart ...")
                    out["robocell_client_idle"]["1"] = clients.next_phase()

            held = None
            if cpu_latency_us is not None:  # another holder's lower limit would hold for the rows without too
                figures["cpu_latency"] = {
                    "us": cpu_latency_us,
                    "limit_before_us": current_cpu_latency_us(),
                    **{kind: {} for kind in MEASURED_KINDS},
                }
            for n in client_counts:
                with_idle = n == 1 and idle_requests > 0
                passes = 2 if cpu_latency_us is not None else 1
                clients = ClientProcesses(stack.endpoint, n, passes * ([*phases, *idle] if with_idle else phases))
                measure_pass(clients, n, figures, with_idle)
                if cpu_latency_us is not None:
                    with cpu_latency_held(cpu_latency_us) as held:
                        progress(f"{n} client(s), the CPUs' wake-up latency held at {cpu_latency_us} us:")
                        measure_pass(clients, n, figures["cpu_latency"], with_idle)
            if cpu_latency_us is not None:
                figures["cpu_latency"]["held"] = bool(held)
        finally:
            stop.set()
            echo.join(10)
            session.close()
            stack.stop()
    figures["targets"] = targets_met(figures)
    if cpu_latency_us is not None:
        figures["cpu_latency"]["targets"] = targets_met(figures["cpu_latency"])
    figures["budget_ms"] = steps
    return figures


#: The kinds of round trip `latency` measures, each by client count.
MEASURED_KINDS = (
    "empty_query",
    "empty_query_paced",
    "recovery",
    "recovery_json",
    "robocell_client",
    "empty_query_idle",
    "robocell_client_idle",
)


def _cpu_s(pids: dict[str, int]) -> dict[str, float]:
    """CPU seconds (user + system) each process of ``pids`` has used so far."""
    import psutil

    out = {}
    for name, pid in pids.items():
        times = psutil.Process(pid).cpu_times()
        out[name] = times.user + times.system
    return out


def cpu_measured(clients: ClientProcesses, stack, echo_pid: int) -> dict:
    """The figures of ``clients``' next phase, with ``cpu_ms_per_answer``: the CPU ms each process used per
    request while it ran (the services, ``router``: this process, which runs the embedded router and only
    waits otherwise, ``echo``: the empty-query server, ``clients``: all client processes together, and
    ``total``). On two cores, N answers a second need at most 2000 / N CPU ms each, summed over all."""
    pids = {name: process.pid for name, process in stack.processes.items()} | {"router": os.getpid(), "echo": echo_pid}
    clients.wait_ready()
    before = _cpu_s(pids)
    figures = clients.next_phase()
    after = _cpu_s(pids)
    requests = max(figures["requests"], 1)
    per_answer = {name: (after[name] - before[name]) * 1e3 / requests for name in pids}
    per_answer["clients"] = sum(result[7] for result in clients.last_results) * 1e3 / requests
    per_answer["total"] = sum(per_answer.values())
    figures["cpu_ms_per_answer"] = per_answer
    return figures


#: About the gap between two requests of one client asking back to back, which the service and the router
#: spend idle (s): the budget's process sleeps this long before its ``plan_after_idle`` step, and the paced
#: empty queries (``empty_query_paced``) are this far apart. A core left idle that long is slower to wake and
#: has lost its caches, so the back-to-back empty query understates the transport a recovery answer pays.
IDLE_GAP_S = 0.001


def budget(model, request, repeats: int = 300) -> dict[str, float]:
    """Where one answer's CPU time goes, measured in this process with BLAS on one thread: the median ms of
    each step the service and the client do for ``request`` on ``model`` (a SkillModel), the steps timed in
    turn within each of ``repeats`` rounds so that load changes hit them alike.

    ``request_decode``, ``plan`` (services.recovery.planned: via-point arrays, lfd.skill.plan), ``reply_encode``
    (the service's JSON payload) and ``reply_decode`` (RecoveryPath.from_payload, the client) are the path's
    steps, ``reply_encode_packed`` and ``reply_decode_packed`` the same in the packed encoding;
    ``reply_json_floats`` is the JSON decoding alone inside ``reply_decode``; ``reply_encode_lists`` writes the
    same reply through the message's lists and ``orientation_uncached`` plans the learned orientations afresh,
    as the service did before, for the ratios. ``plan_after_idle`` is the plan again, timed after this
    process slept IDLE_GAP_S (as the service does between one client's requests): what a core
    left idle costs the same work.
    """
    import pydantic_core
    from threadpoolctl import threadpool_limits

    from robocell.lfd.checks import checked_query_times
    from robocell.schemas import RecoveryPath, RecoveryRequest
    from robocell.services.convert import recovery_path_of, recovery_path_payload, skill_of
    from robocell.services.recovery import planned, query_times_of

    skill = skill_of(model)
    payload = request.to_payload()
    decoded = RecoveryRequest.from_payload(payload)
    result, fields = planned(decoded, model, skill)
    reply = recovery_path_payload(result, **fields).payload
    packed = recovery_path_payload(result, "packed", **fields).payload
    query = checked_query_times(query_times_of(decoded, skill))
    no_via = (np.empty(0), np.empty((0, 3)), np.empty((0, 3, 3)))
    steps = {
        "request_decode": lambda: RecoveryRequest.from_payload(payload),
        "plan": lambda: planned(decoded, model, skill),
        "reply_encode": lambda: recovery_path_payload(result, **fields),
        "reply_decode": lambda: RecoveryPath.from_payload(reply),
        "reply_encode_packed": lambda: recovery_path_payload(result, "packed", **fields),
        "reply_decode_packed": lambda: RecoveryPath.from_payload(packed),
        "reply_json_floats": lambda: pydantic_core.from_json(reply),
        "reply_encode_lists": lambda: recovery_path_of(result, **fields).to_payload(),
    }
    steps["plan_after_idle"] = steps["plan"]
    if skill.orientation is not None:
        steps["orientation_uncached"] = lambda: skill.orientation.compute(decoded.method, query, *no_via)
    times = {name: [] for name in steps}
    with threadpool_limits(limits=1):
        for _ in range(repeats):
            for name, step in steps.items():
                if name == "plan_after_idle":
                    time.sleep(IDLE_GAP_S)
                started = time.perf_counter()
                step()
                times[name].append(time.perf_counter() - started)
    out = {name: float(np.median(values) * 1e3) for name, values in times.items()}
    out["idle_before_plan_ms"] = IDLE_GAP_S * 1e3
    out["reply_bytes"] = float(len(reply))
    out["reply_bytes_packed"] = float(len(packed))
    return out


def targets_met(figures: dict) -> dict:
    """Each latency target (TARGETS) with the measured figure and whether it was met (never with an error
    reply among the requests), for the plain gets and the RobocellClient; a target whose client count was
    not run is left out."""
    out = {}
    for kind in ("recovery", "recovery_json", "robocell_client"):
        one, four = figures[kind].get("1"), figures[kind].get("4")
        rows = {}
        if one is not None:  # an error reply (busy) is quick: latencies count only when none came
            clean = one["errors"] == 0
            rows["p50_ms_1_client"] = (one["p50_ms"], clean and one["p50_ms"] <= TARGETS["p50_ms_1_client"])
            rows["p99_ms_1_client"] = (one["p99_ms"], clean and one["p99_ms"] <= TARGETS["p99_ms_1_client"])
        if four is not None:
            met = four["qps"] >= TARGETS["qps_4_clients"] and four["errors"] == 0
            rows["qps_4_clients"] = (four["qps"], met)
        out[kind] = {
            name: {"target": TARGETS[name], "measured": value, "met": ok} for name, (value, ok) in rows.items()
        }
    return out


def resident_mb(stack) -> dict[str, float]:
    """Resident memory (MB) of each service process."""
    import psutil

    return {name: psutil.Process(p.pid).memory_info().rss / 2**20 for name, p in sorted(stack.processes.items())}


def load(
    n_clients: int = 4,
    seconds: float = 10.0,
    n_via: int = 10,
    n_points: int = 100,
    method: str = "mpgpr",
    progress: Callable[[str], None] = _stderr,
) -> dict:
    """``n_clients`` client processes send distinct RecoveryRequests for ``seconds`` twice after a warm-up.

    Returns the figures of the first run, plus ``second_run`` and the services' resident memory
    (``rss_mb``: before, after the first run, after the second), which must not keep growing.
    """
    with tempfile.TemporaryDirectory(prefix="robocell-load-") as tmp:
        stack, session, client = prepared_stack(Path(tmp), progress)
        try:
            # Distinct requests, so that nothing but the model is reused between them.
            payloads = tuple(
                bench_request(client, n_via, n_points, method, offset=0.002 * (k - 8)).to_payload() for k in range(16)
            )
            warm_up = max(1.0, seconds / 5)
            clients = ClientProcesses(
                stack.endpoint,
                n_clients,
                [
                    Phase("recovery", payloads, seconds=warm_up),
                    Phase("recovery", payloads, seconds=seconds),
                    Phase("recovery", payloads, seconds=seconds),
                ],
            )
            progress(f"warm-up: {n_clients} clients for {warm_up:g} s ...")
            clients.next_phase()
            before = resident_mb(stack)
            progress(f"load: {n_clients} clients for {seconds:g} s ...")
            figures = clients.next_phase()
            after = resident_mb(stack)
            progress(f"again: {n_clients} clients for {seconds:g} s (memory must not keep growing) ...")
            again = clients.next_phase()
            after_again = resident_mb(stack)
        finally:
            session.close()
            stack.stop()
    figures.update(
        method=method,
        n_via=n_via,
        n_points=n_points,
        second_run=again,
        rss_mb={"before": before, "after": after, "after_second_run": after_again},
    )
    return figures
