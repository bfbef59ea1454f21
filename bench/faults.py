"""Fault scenarios against the embedded cell with its services as processes.

Each scenario starts its own stack (``services.launcher.start_stack``) under a data directory, does
real harm to it (kill -9 a service, close the router) and returns a dict of measured figures:

- ``acknowledged``: records (demonstrations, model versions) the cell acknowledged around the fault;
- ``found_after_restart`` / ``intact``: how many of them it serves afterwards / with unchanged content;
- ``lost``: acknowledged but not served afterwards (must be 0);
- ``seconds_to_serve_again``: from the restart (new process spawned, or router reopened) until the
  first request is answered; a service's process start (Python imports) is included.

Nothing here asserts: ``tests/bench/test_faults.py`` checks the figures, ``robocell bench faults``
prints them. Only liveness has bounds (a service that never answers again raises
ServiceUnavailableError after a generous timeout).
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import psutil
import zenoh

from robocell.data import RAIL_P01_DIR
from robocell.lfd.demos import Demo, load_demo_dir
from robocell.lfd.errors import RobocellError
from robocell.schemas import Demonstration, RecoveryRequest, SkillModel, TrainRequest, ViaPoint
from robocell.schemas.errors import ServiceError, ServiceUnavailableError
from robocell.services.client import RobocellClient
from robocell.services.convert import demonstration_of
from robocell.services.importer import demonstrations_from_path
from robocell.services.launcher import Stack, start_stack
from robocell.services.storage import unfinished_writes
from robocell.services.zenoh_session import open_router

Progress = Callable[[str], None]

#: Skill of the vendored RAIL demonstrations the scenarios learn from.
RAIL_SKILL = "reaching"
#: Skill trained quickly (no hyperparameter fit) in the trained stack.
QUICK_SKILL = "pick"
#: Per-request timeout of the scenario clients (s): store and recovery answer in milliseconds.
REQUEST_TIMEOUT_S = 2.0
#: Liveness bound (s): a service that has not answered again by then is reported as unavailable.
SERVE_AGAIN_TIMEOUT_S = 60.0
#: A training slow enough to be killed in the middle: the largest grid the training bounds allow for
#: 3-D demos (schemas.limits.MAX_TRAIN_GRID_X_DIM) and a hyperparameter fit.
SLOW_TRAINING = TrainRequest(skill=RAIL_SKILL, n_points=200)
QUICK_TRAINING = TrainRequest(skill=QUICK_SKILL, n_components=2, fit_hyperparameters=False)


def _quiet(_text: str) -> None:
    pass


# -- inputs -----------------------------------------------------------------------------------------
def varied_demonstrations(count: int, skill: str, n_samples: int = 20, seed: int = 0) -> list[Demonstration]:
    """``count`` distinct demonstrations derived from the vendored RAIL 'reaching' demos.

    Demo ``i`` is RAIL demo ``i mod 6`` resampled to ``n_samples`` samples and shifted by a seeded
    offset (a few mm), so every demonstration's content differs and a mix-up is detectable.
    Ids are ``s00000``, ``s00001``, ...
    """
    rail = load_demo_dir(RAIL_P01_DIR / RAIL_SKILL)
    offsets = np.random.default_rng(seed).normal(0.0, 0.003, (count, 3))
    demos = []
    for i in range(count):
        base = rail[i % len(rail)]
        rows = np.linspace(0, len(base.times) - 1, n_samples).round().astype(int)
        demo = Demo(base.times[rows], base.positions[rows] + offsets[i], base.name)
        demos.append(demonstration_of(demo, skill, demo_id=f"s{i:05d}", source="faults"))
    return demos


# -- bookkeeping ------------------------------------------------------------------------------------
@dataclass
class Acknowledged:
    """What the cell acknowledged: demonstrations by (skill, id), model versions by (skill, version)."""

    demos: dict[tuple[str, str], Demonstration] = field(default_factory=dict)
    models: dict[tuple[str, int], SkillModel] = field(default_factory=dict)

    def put_demo(self, client: RobocellClient, demo: Demonstration) -> None:
        client.put_demo(demo)
        self.demos[(demo.skill, demo.demo_id)] = demo

    def train(self, client: RobocellClient, request: TrainRequest) -> int:
        version = client.train(request, timeout=SERVE_AGAIN_TIMEOUT_S).version
        self.models[(request.skill, version)] = client.get_model(request.skill, version)
        return version

    def check(self, client: RobocellClient) -> dict:
        """Figures of what is still served: found (listed / answered) and intact (same content)."""
        found = intact = 0
        for skill in {skill for skill, _ in self.demos}:
            listed = {summary.demo_id for summary in client.list_demos(skill)}
            for (demo_skill, demo_id), sent in self.demos.items():
                if demo_skill == skill and demo_id in listed:
                    found += 1
                    intact += client.get_demo(skill, demo_id) == sent
        for (skill, version), stored in self.models.items():
            with contextlib.suppress(ServiceError):
                served = client.get_model(skill, version)
                found += 1
                intact += served == stored
        acknowledged = len(self.demos) + len(self.models)
        return {
            "acknowledged": acknowledged,
            "found_after_restart": found,
            "lost": acknowledged - found,
            "intact": intact,
            "corrupted": found - intact,
        }


def serve_again_seconds(probe: Callable[[], object], timeout: float = SERVE_AGAIN_TIMEOUT_S) -> float:
    """Seconds until ``probe()`` returns; RobocellErrors while the service is away are retried.

    Raises ServiceUnavailableError (with the last error) when it has not succeeded after ``timeout`` s.
    """
    started = time.monotonic()
    while True:
        try:
            probe()
            return time.monotonic() - started
        except RobocellError as exc:
            if time.monotonic() - started > timeout:
                raise ServiceUnavailableError(
                    f"not serving again after {timeout} s; last error: {exc}",
                    field="service",
                    value=getattr(exc, "code", None),
                ) from exc
            time.sleep(0.02)


def answered(call: Callable[[], object]) -> bool:
    """Whether ``call()`` got an answer (False when no service answered: ServiceUnavailableError)."""
    try:
        call()
    except ServiceUnavailableError:
        return False
    return True


@contextlib.contextmanager
def stack_with_client(data_dir: Path, **options) -> Iterator[tuple[Stack, RobocellClient]]:
    """``start_stack`` (services as processes) plus a client session with short request timeouts."""
    with start_stack(data_dir, **options) as stack:
        session = zenoh.open(stack.client_config())
        try:
            yield stack, RobocellClient(session, stack.cell, timeout=REQUEST_TIMEOUT_S)
        finally:
            session.close()


@contextlib.contextmanager
def trained_stack(
    data_dir: Path, progress: Progress = _quiet, **options
) -> Iterator[tuple[Stack, RobocellClient, Acknowledged]]:
    """All three services (``options`` of start_stack); skill ``pick`` from 3 demos, trained twice
    (versions 1 and 2)."""
    progress("starting the router and the three services ...")
    with stack_with_client(data_dir, **options) as (stack, client):
        acked = Acknowledged()
        for demo in varied_demonstrations(3, QUICK_SKILL, n_samples=40):
            acked.put_demo(client, demo)
        for n_components in (2, 3):
            acked.train(client, QUICK_TRAINING.model_copy(update={"n_components": n_components}))
        yield stack, client, acked


# -- the scenarios ----------------------------------------------------------------------------------
def store_kill_during_stream(
    data_dir: str | Path,
    n_demos: int = 1000,
    kill_after: int | None = None,
    senders: int = 4,
    progress: Progress = _quiet,
) -> dict:
    """kill -9 the skill store while ``n_demos`` demonstrations stream in, each sent until acknowledged.

    ``senders`` threads (recorders) share the stream, so that requests are always waiting and the kill
    finds the store at work. The store is killed once ``kill_after`` (default 30 %) are acknowledged
    and restarted at once; each sender retries like a real one. After the stream, the store is stopped
    cleanly and started again, and everything is read back from what it rebuilt from disk.

    Returns the figures of :class:`Acknowledged` plus ``killed_after`` (acks before the kill),
    ``failed_requests`` (requests that got no ack within the client's timeout: RobocellClient asks again
    while nothing serves the key, so a store back within it leaves none), ``duplicate_acks`` (re-sent
    demos the store already had: written before the kill, acked after), ``temp_files_at_kill`` (writes
    the kill cut short, found on disk before the restart), ``quarantined`` (files the
    rebuild set aside), ``temp_files_left`` (half-written files still in the store's folders) and
    ``unexpected`` (served demos that were never sent).
    """
    data_dir = Path(data_dir)
    kill_after = n_demos * 3 // 10 if kill_after is None else kill_after
    skill = "stream"
    demos = varied_demonstrations(n_demos, skill)
    ack_times: list[float] = []
    duplicates, failures, sender_error = [], [], []
    progress(f"store: streaming {n_demos} demos with acknowledgements, kill -9 after {kill_after} ...")
    with stack_with_client(data_dir, services=("skill_store",)) as (stack, client):
        acked = Acknowledged()

        def stream(share: list[Demonstration]):
            try:
                for demo in share:
                    deadline = time.monotonic() + SERVE_AGAIN_TIMEOUT_S
                    while True:  # a real sender retries until acknowledged
                        try:
                            duplicates.append(client.put_demo(demo).duplicate)
                            break
                        except RobocellError:
                            failures.append(time.monotonic())
                            if time.monotonic() > deadline:
                                raise
                            time.sleep(0.05)
                    acked.demos[(skill, demo.demo_id)] = demo
                    ack_times.append(time.monotonic())
            except RobocellError as exc:
                sender_error.append(exc)

        threads = [
            threading.Thread(target=stream, args=(demos[k::senders],), name=f"demo-stream-{k}") for k in range(senders)
        ]
        for thread in threads:
            thread.start()
        try:
            while len(ack_times) < kill_after and all(thread.is_alive() for thread in threads):
                time.sleep(0.002)
            killed_after = len(ack_times)
            stack.kill_service("skill_store", signal.SIGKILL)
            temp_files_at_kill = len(unfinished_writes(data_dir / "store"))
            restarted_at = time.monotonic()
            stack.start_service("skill_store")
        finally:
            for thread in threads:
                thread.join(timeout=SERVE_AGAIN_TIMEOUT_S * 2)
        if sender_error or any(thread.is_alive() for thread in threads):
            raise ServiceUnavailableError(
                f"the stream stopped after {len(ack_times)} of {n_demos} acks: "
                f"{sender_error or 'a sender is still waiting'}",
                field="service",
                value="skill_store",
            )
        after_restart = [t for t in ack_times if t > restarted_at]
        progress("store: clean restart, reading every acknowledged demo back ...")
        stack.kill_service("skill_store", signal.SIGTERM)
        stack.start_service("skill_store")
        stack.wait_ready(("skill_store",))
        figures = acked.check(client)
        listed = {summary.demo_id for summary in client.list_demos(skill)}
    store_dir = data_dir / "store"
    figures.update(
        scenario="store_kill_during_stream",
        n_demos=n_demos,
        senders=senders,
        killed_after=killed_after,
        failed_requests=len(failures),
        duplicate_acks=sum(duplicates),
        temp_files_at_kill=temp_files_at_kill,
        quarantined=len(list((store_dir / "quarantine").glob("*.reason.txt"))),
        temp_files_left=len(unfinished_writes(store_dir)),
        unexpected=len(listed - {demo.demo_id for demo in demos}),
        seconds_to_serve_again=after_restart[0] - restarted_at if after_restart else None,
    )
    return figures


def recovery_restart(data_dir: str | Path, progress: Progress = _quiet) -> dict:
    """kill -9 the recovery service of a trained stack and restart it.

    Returns the :class:`Acknowledged` figures plus ``latest_version`` (the store's newest model),
    ``served_while_down`` (whether a request was answered with the service killed: must be False) and
    ``version_served_after_restart`` (the model version of the first answer after the restart).
    """
    with trained_stack(Path(data_dir), progress) as (stack, client, acked):
        latest = max(version for _, version in acked.models)
        request = RecoveryRequest(skill=QUICK_SKILL, via_points=[ViaPoint(t=1.0, position=[0.5, -0.2, 0.3])])
        client.recover(request.model_copy(update={"model_version": latest}))  # cached before the kill
        progress("recovery: kill -9 and restart ...")
        stack.kill_service("recovery", signal.SIGKILL)
        served_while_down = answered(lambda: client.recover(request))
        stack.start_service("recovery")
        first: list = []
        seconds = serve_again_seconds(lambda: first.append(client.recover(request)))
        figures = acked.check(client)
    figures.update(
        scenario="recovery_restart",
        latest_version=latest,
        served_while_down=served_while_down,
        version_served_after_restart=first[0].model_version,
        seconds_to_serve_again=seconds,
    )
    return figures


def recover_until_answered(client: RobocellClient, request: RecoveryRequest, deadline_s: float) -> float | None:
    """Ask until a path comes back or ``deadline_s`` s have passed (the same request id each time: a retry
    is harmless); the seconds it took, or None when it stayed unanswered."""
    started = time.monotonic()
    while True:
        remaining = deadline_s - (time.monotonic() - started)
        if remaining <= 0:
            return None
        try:
            client.recover(request, timeout=remaining)
            return time.monotonic() - started
        except ServiceUnavailableError:
            time.sleep(0.01)


def recovery_replica_kill(
    data_dir: str | Path,
    n_requests: int = 1000,
    clients: int = 4,
    replicas: int = 2,
    deadline_s: float = REQUEST_TIMEOUT_S,
    progress: Progress = _quiet,
) -> dict:
    """kill -9 one of ``replicas`` recovery processes while ``clients`` clients (own sessions, threads)
    send ``n_requests`` recovery requests between them, each asked until answered within ``deadline_s``.

    Returns the :class:`Acknowledged` figures plus ``unanswered`` (requests with no path by their
    deadline: must be 0), ``failovers`` (tries a replica left without a path, so that the client asked
    another: RobocellClient.failovers), ``killed_after`` (answers before the kill), latency percentiles over all
    requests and over those started within a second of the kill (``p99_during_fault_ms``), and whether
    the surviving replicas still answer afterwards.
    """
    with trained_stack(Path(data_dir), progress, recovery_replicas=replicas) as (stack, client, acked):
        via = [ViaPoint(t=1.0, position=[0.5, -0.2, 0.3])]
        latencies: list[tuple[float, float | None]] = []  # (start, seconds or None)
        lock = threading.Lock()
        sessions = [zenoh.open(stack.client_config()) for _ in range(clients)]
        own_clients = [RobocellClient(session, stack.cell, timeout=deadline_s) for session in sessions]

        def ask(k: int) -> None:
            own = own_clients[k]
            for i in range(k, n_requests, clients):
                request = RecoveryRequest(skill=QUICK_SKILL, via_points=via, n_points=50, request_id=f"c{k}-r{i}")
                started = time.monotonic()
                seconds = recover_until_answered(own, request, deadline_s)
                with lock:
                    latencies.append((started, seconds))

        progress(f"recovery: {n_requests} requests from {clients} clients, kill -9 of one of {replicas} replicas ...")
        threads = [threading.Thread(target=ask, args=(k,), name=f"recovery-client-{k}") for k in range(clients)]
        try:
            for thread in threads:
                thread.start()
            while len(latencies) < n_requests // 2 and any(thread.is_alive() for thread in threads):
                time.sleep(0.002)
            killed_after = len(latencies)
            killed_at = time.monotonic()
            stack.kill_service("recovery", signal.SIGKILL)
            for thread in threads:
                thread.join(timeout=SERVE_AGAIN_TIMEOUT_S * 2)
        finally:
            for session in sessions:
                session.close()
        answered_after = answered(lambda: client.recover(RecoveryRequest(skill=QUICK_SKILL, via_points=via)))
        figures = acked.check(client)
    answered_ms = np.array([1e3 * s for _, s in latencies if s is not None])
    during = np.array([1e3 * s for t, s in latencies if s is not None and abs(t - killed_at) <= 1.0])
    figures.update(
        scenario="recovery_replica_kill",
        replicas=replicas,
        clients=clients,
        requests=n_requests,
        killed_after=killed_after,
        unanswered=sum(s is None for _, s in latencies) + (n_requests - len(latencies)),
        failovers=sum(own.failovers for own in own_clients),
        p50_ms=float(np.percentile(answered_ms, 50)) if answered_ms.size else None,
        p99_ms=float(np.percentile(answered_ms, 99)) if answered_ms.size else None,
        requests_during_fault=int(during.size),
        p99_during_fault_ms=float(np.percentile(during, 99)) if during.size else None,
        answered_after_kill=answered_after,
        seconds_to_serve_again=0.0,  # the survivors answered throughout: nothing had to come back
    )
    return figures


def router_restart(data_dir: str | Path, down_seconds: float = 1.0, progress: Progress = _quiet) -> dict:
    """Close the embedded router for ``down_seconds``, reopen it on the same endpoint, and wait until
    every service answers again by itself (nothing is restarted but the router).

    "Serving again" is one answered request to each service: the store (latest model), the recovery
    service (a path) and the learner (a quick training). Returns the :class:`Acknowledged` figures
    (including a demo put and a model trained after the restart) plus ``served_while_down`` (must be
    False) and ``version_served_after_restart`` (the recovery service's model version).
    """
    with trained_stack(Path(data_dir), progress) as (stack, client, acked):
        request = RecoveryRequest(skill=QUICK_SKILL, learned_path=True)
        progress(f"router: closed for {down_seconds:g} s, then reopened ...")
        stack.router.close()
        served_while_down = answered(lambda: client.recover(request))
        time.sleep(down_seconds)
        stack.router = open_router(stack.endpoint)
        first: list = []

        def every_service_answers():
            client.get_model(QUICK_SKILL)
            first.append(client.recover(request))
            acked.train(client, QUICK_TRAINING)

        seconds = serve_again_seconds(every_service_answers)
        acked.put_demo(client, varied_demonstrations(4, QUICK_SKILL, n_samples=40)[3])
        figures = acked.check(client)
    figures.update(
        scenario="router_restart",
        down_seconds=down_seconds,
        served_while_down=served_while_down,
        version_served_after_restart=first[-1].model_version,
        seconds_to_serve_again=seconds,
    )
    return figures


def _cpu_seconds(process: subprocess.Popen) -> float:
    times = psutil.Process(process.pid).cpu_times()
    return times.user + times.system


def learner_kill_mid_training(data_dir: str | Path, busy_cpu_seconds: float = 0.3, progress: Progress = _quiet) -> dict:
    """kill -9 the learner while it trains on the RAIL demos, then restart it.

    The store's taps show when the learner has fetched the demonstrations (the last Demonstration of
    its full listing) and whether it asked the store to take a model (a query on
    ``ingest/models/<skill>``). Once the learner has spent ``busy_cpu_seconds`` of CPU after the
    listing (it is training), it is stopped (SIGSTOP: it cannot get any further), and killed with
    SIGKILL. Returns the :class:`Acknowledged` figures plus ``killed_mid_training`` (the training got
    no reply and the learner never offered the store a model: must be True),
    ``training_seconds_before_kill`` (from the listing to the stop), the places a partial model would
    show (``models_served_by_store``, ``paths_served_by_recovery``, ``model_files``, each must be 0)
    and ``version_after_retrain`` (the first training after the restart: must be 1).
    """
    with trained_stack(Path(data_dir), progress) as (stack, client, acked):
        rail = demonstrations_from_path(RAIL_P01_DIR / RAIL_SKILL, RAIL_SKILL)[:5]
        for demo in rail:
            acked.put_demo(client, demo)
        learner = stack.processes["learner"]
        fetched, offered = threading.Semaphore(0), threading.Event()
        tap = f"{client.keys.root}/tap/skill_store"

        def on_listed(sample: zenoh.Sample) -> None:
            if str(sample.encoding).endswith("robocell.Demonstration"):
                fetched.release()

        taps = [
            client.session.declare_subscriber(f"{tap}/reply/demos/{RAIL_SKILL}/*", on_listed),
            client.session.declare_subscriber(f"{tap}/query/ingest/models/{RAIL_SKILL}", lambda _s: offered.set()),
        ]
        time.sleep(0.5)  # the store sees the subscribers (it copies only while someone listens)
        outcome: list = []

        def train():
            try:
                outcome.append(client.train(SLOW_TRAINING, timeout=SERVE_AGAIN_TIMEOUT_S))
            except RobocellError as exc:
                outcome.append(exc)

        progress("learner: slow training, kill -9 in the middle ...")
        pending = threading.Thread(target=train, name="slow-training")
        pending.start()
        listed = all(fetched.acquire(timeout=SERVE_AGAIN_TIMEOUT_S) for _ in rail)
        started, listed_cpu = time.monotonic(), _cpu_seconds(learner)
        while listed and pending.is_alive() and _cpu_seconds(learner) - listed_cpu < busy_cpu_seconds:
            time.sleep(0.01)
        learner.send_signal(signal.SIGSTOP)
        training_seconds = time.monotonic() - started
        time.sleep(0.3)  # a model offered just before the stop would be on the store's tap by now
        offered_before_kill = offered.is_set()
        stack.kill_service("learner", signal.SIGKILL)
        pending.join(SERVE_AGAIN_TIMEOUT_S + 10)
        for subscriber in taps:
            subscriber.undeclare()
        killed_mid_training = (
            listed and not offered_before_kill and bool(outcome) and isinstance(outcome[0], ServiceUnavailableError)
        )
        model_files = list((stack.data_dir / "store" / "models").glob(f"{RAIL_SKILL}/*"))
        models_served = answered_not_found(lambda: client.get_model(RAIL_SKILL))
        paths_served = answered_not_found(lambda: client.recover(RecoveryRequest(skill=RAIL_SKILL, learned_path=True)))
        progress("learner: restart, train again ...")
        stack.start_service("learner")
        retrain = TrainRequest(skill=RAIL_SKILL, fit_hyperparameters=False)
        versions: list = []
        seconds = serve_again_seconds(lambda: versions.append(acked.train(client, retrain)))
        figures = acked.check(client)
    figures.update(
        scenario="learner_kill_mid_training",
        killed_mid_training=killed_mid_training,
        training_seconds_before_kill=training_seconds,
        models_served_by_store=models_served,
        paths_served_by_recovery=paths_served,
        model_files=len(model_files),
        version_after_retrain=versions[0],
        seconds_to_serve_again=seconds,
    )
    return figures


def answered_not_found(call: Callable[[], object]) -> int:
    """1 when ``call()`` is answered with something, 0 when with a ``not_found`` ErrorReply."""
    try:
        call()
    except ServiceError as exc:
        if exc.code == "not_found":
            return 0
        raise
    return 1


#: Every scenario by name, in the order ``robocell bench faults`` runs them.
SCENARIOS = {
    "store_kill_during_stream": store_kill_during_stream,
    "recovery_restart": recovery_restart,
    "recovery_replica_kill": recovery_replica_kill,
    "router_restart": router_restart,
    "learner_kill_mid_training": learner_kill_mid_training,
}
