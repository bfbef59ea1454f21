"""Where one recovery answer's time goes, step by step, over real loopback Zenoh: the harness behind
`robocell bench steps`.

The router and the skill store and learner run as in `robocell bench latency`; the recovery service runs
in this process, with ``perf_counter`` spans around each step of its query path (admission, the hand-off
to a queue worker, the tap copies, request decode, model lookup, plan, reply encode, reply, final answer),
put in by wrapping those functions for the run only. One client in a process of its own asks with plain
Zenoh gets and times its own steps (the get, the payload copy, the decode). Beside it, the round trip of
an empty reply and of replies of the JSON and packed sizes from a bare queryable in another process:
what the transport alone costs for each size.
"""

from __future__ import annotations

import contextlib
import inspect
import multiprocessing
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from robocell.bench.services import _stderr, bench_request, prepared_stack

#: Steps of the service, in the order a query meets them.
SERVICE_STEPS = (
    "admission (attachment read)",
    "queue submit",
    "queue hand-off to a worker",
    "tap copy of the query",
    "request decode",
    "model lookup",
    "plan",
    "reply encode",
    "reply sent",
    "tap copy of the reply",
    "final answer (query dropped)",
)
#: Key of the bare queryables answering with a payload of a given size.
SIZED_KEY = "robocell/bench/sized"


@contextlib.contextmanager
def _wrapped(owner, name: str, step: str, spans: dict[str, list[float]]) -> Iterator[None]:
    """``owner.name`` (a module's function, a class's method or classmethod) timed into ``spans[step]``
    while the context is open."""
    original = inspect.getattr_static(owner, name)

    def timing(function):
        def timed(*args, **kwargs):
            started = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                spans[step].append(time.perf_counter() - started)

        return timed

    if isinstance(original, classmethod):  # called on the class: the bound classmethod
        replacement = staticmethod(timing(getattr(owner, name)))
    else:  # a function: a method gets its instance as the first argument
        replacement = timing(original)
    setattr(owner, name, replacement)
    try:
        yield
    finally:
        setattr(owner, name, original)


@contextlib.contextmanager
def _timed_queue(spans: dict[str, list[float]]) -> Iterator[None]:
    """FairQueue.submit timed, and each job's wait for a worker and its final answer (the query's drop)."""
    from robocell.services.admission import FairQueue

    submit = FairQueue.submit

    def timed_submit(self, requester, job, refused=None):
        started = time.perf_counter()

        def timed_job():
            spans["queue hand-off to a worker"].append(time.perf_counter() - started)
            final = job()
            if final is None:
                return None

            def timed_final():
                began = time.perf_counter()
                final()
                spans["final answer (query dropped)"].append(time.perf_counter() - began)

            return timed_final

        accepted = submit(self, requester, timed_job, refused)
        spans["queue submit"].append(time.perf_counter() - started)
        return accepted

    FairQueue.submit = timed_submit
    try:
        yield
    finally:
        FairQueue.submit = submit


def _sized_server(endpoint: str, sizes: dict[str, int], ready, stop) -> None:
    import zenoh

    from robocell.services.zenoh_session import zenoh_config

    session = zenoh.open(zenoh_config(connect=[endpoint]))

    def replier(payload: bytes):
        def reply(query):
            with query:
                query.reply(query.key_expr, payload)

        return reply

    queryables = [session.declare_queryable(f"{SIZED_KEY}/{name}", replier(b"x" * n)) for name, n in sizes.items()]
    ready.set()
    stop.wait()
    for queryable in queryables:
        queryable.undeclare()
    session.close()


def _client(endpoint: str, key: str, payload: bytes, sizes: list[str], n_requests: int, out) -> None:
    """Plain gets of ``payload`` on ``key`` (get, payload copy, decode timed), then of each sized reply."""
    import zenoh

    from robocell.schemas import RecoveryPath
    from robocell.services.admission import request_attachment
    from robocell.services.zenoh_session import zenoh_config

    session = zenoh.open(zenoh_config(connect=[endpoint]))
    steps = {"get (until the final answer)": [], "payload copy": [], "decode and validate": [], "round trip": []}
    transport = {name: [] for name in sizes}
    for i in range(n_requests + 50):  # the first 50 warm up
        started = time.perf_counter()
        attachment = request_attachment("bench-steps", time.time() + 10.0)
        replies = list(session.get(key, payload=payload, timeout=10, attachment=attachment))
        got = time.perf_counter()
        data = replies[0].ok.payload.to_bytes()
        copied = time.perf_counter()
        RecoveryPath.from_payload(data)
        done = time.perf_counter()
        for name in sizes:
            began = time.perf_counter()
            list(session.get(f"{SIZED_KEY}/{name}", timeout=10))[0].ok.payload.to_bytes()
            if i >= 50:
                transport[name].append(time.perf_counter() - began)
        if i >= 50:
            for step, value in zip(steps, (got - started, copied - got, done - copied, done - started)):
                steps[step].append(value)
    out.put((steps, transport))
    session.close()


def _medians(spans: dict[str, list[float]]) -> dict[str, float]:
    return {step: float(np.median(values) * 1e3) for step, values in spans.items() if values}


def answer_steps(
    n_requests: int = 1000,
    n_via: int = 10,
    n_points: int = 100,
    method: str = "mpgpr",
    reply_encoding: str = "packed",
    progress: Callable[[str], None] = _stderr,
) -> dict:
    """The median ms of each step of ``n_requests`` recovery answers to one client (see the module
    docstring): ``service`` (SERVICE_STEPS), ``client`` and ``transport`` (round trips of bare replies of
    0 bytes and of the request's JSON and packed reply sizes)."""
    from threadpoolctl import threadpool_limits

    import robocell.services.recovery as recovery
    import robocell.services.runtime as runtime
    from robocell.services.convert import recovery_path_payload, skill_of
    from robocell.services.zenoh_session import open_session

    spans: dict[str, list[float]] = {step: [] for step in SERVICE_STEPS}
    context = multiprocessing.get_context("spawn")
    ready, stop = context.Event(), context.Event()
    sized = None
    with tempfile.TemporaryDirectory(prefix="robocell-steps-") as tmp:
        stack, session, client = prepared_stack(Path(tmp), progress, services=("skill_store", "learner"))
        try:
            request = bench_request(client, n_via, n_points, method, reply_encoding=reply_encoding)
            model = client.get_model(request.skill)
            result, fields = recovery.planned(request, model, skill_of(model))
            sizes = {
                "empty": 0,
                "json": len(recovery_path_payload(result, "json", **fields).payload),
                "packed": len(recovery_path_payload(result, "packed", **fields).payload),
            }
            sized = context.Process(target=_sized_server, args=(stack.endpoint, sizes, ready, stop))
            sized.start()
            ready.wait(30)
            with contextlib.ExitStack() as wrapped, threadpool_limits(limits=1):
                for owner, name, step in (
                    (runtime, "request_meta", "admission (attachment read)"),
                    (runtime.Tap, "query", "tap copy of the query"),
                    (runtime.Tap, "reply", "tap copy of the reply"),
                    (recovery.RecoveryRequest, "from_payload", "request decode"),
                    (recovery.RecoveryService, "model_for", "model lookup"),
                    (recovery, "planned", "plan"),
                    (recovery, "recovery_path_payload", "reply encode"),
                ):
                    wrapped.enter_context(_wrapped(owner, name, step, spans))
                wrapped.enter_context(_timed_queue(spans))
                wrapped.enter_context(_timed_reply(spans))
                service_session = wrapped.enter_context(open_session(stack.client_config()))
                service = wrapped.enter_context(recovery.RecoveryService(service_session))
                client.recover(request)  # the service fetches the model
                for values in spans.values():
                    values.clear()
                progress(f"one client: RecoveryRequest x {n_requests} ({reply_encoding} replies), bare replies ...")
                out = context.Queue()
                worker = context.Process(
                    target=_client,
                    args=(stack.endpoint, service.keys.recovery, request.to_payload(), list(sizes), n_requests, out),
                )
                worker.start()
                client_steps, transport = out.get(timeout=900)
                worker.join(30)
        finally:
            stop.set()
            if sized is not None:
                sized.join(10)
            session.close()
            stack.stop()
    return {
        "n_requests": n_requests,
        "n_via": n_via,
        "n_points": n_points,
        "method": method,
        "reply_encoding": reply_encoding,
        "reply_bytes": sizes,
        "load_average": list(os.getloadavg()),
        "service_ms": _medians({step: spans[step][50:] for step in SERVICE_STEPS}),
        "client_ms": _medians(client_steps),
        "transport_ms": _medians(transport),
    }


@contextlib.contextmanager
def _timed_reply(spans: dict[str, list[float]]) -> Iterator[None]:
    """runtime.answer with its ``query.reply`` calls timed (zenoh's Query cannot be wrapped: its handler's
    replies are sent through a proxy of the query that times them)."""
    import robocell.services.runtime as runtime

    original = runtime.answer

    class TimedQuery:
        def __init__(self, query):
            self._query = query

        def __getattr__(self, name):
            return getattr(self._query, name)

        def reply(self, *args, **kwargs):
            started = time.perf_counter()
            try:
                return self._query.reply(*args, **kwargs)
            finally:
                spans["reply sent"].append(time.perf_counter() - started)

    def answer(query, handler, attachment=None, tap=None, *, drop=True):
        return original(TimedQuery(query), handler, attachment, tap, drop=drop)

    runtime.answer = answer
    try:
        yield
    finally:
        runtime.answer = original
