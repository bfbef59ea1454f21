"""The embedded cell: a Zenoh router on loopback and the three services, for `robocell up`, tests and the demo.

``start_stack`` opens the router in this process and starts each service as a subprocess
(``robocell serve SERVICE --connect ...``), or in this process with ``processes=False``; it returns
once every service has declared its liveliness token. With ``connect`` the services join a router that is
already running (rmw_zenohd, another cell's) instead of an embedded one.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from robocell.lfd.errors import InputError
from robocell.schemas.errors import ServiceUnavailableError
from robocell.services.client import RobocellClient
from robocell.services.security import SERVICE_OF_IDENTITY, Share
from robocell.services.zenoh_session import (
    DEFAULT_CELL,
    SERVICE_NAMES,
    free_tcp_port,
    load_zenoh_config,
    loopback_endpoint,
    open_router,
    open_session,
    zenoh_config,
    zenoh_reason,
)

#: Identity (services.security) of each service in the secure layout.
SECURE_IDENTITY = {service: identity for identity, service in SERVICE_OF_IDENTITY.items()}
STOP_TIMEOUT_S = 10.0
START_TIMEOUT_S = 60.0
#: How long launch_stack(connect=...) waits for the router it joins to accept a session (s).
JOIN_TIMEOUT_S = 10.0


def instance_names(service: str, replicas: int = 1) -> list[str]:
    """Names of ``replicas`` processes of one service: ``recovery``, ``recovery-2``, ... (logs, restarts)."""
    if int(replicas) != replicas or replicas < 1:
        raise InputError(f"replicas must be an integer >= 1, got {replicas!r}", field="replicas", value=replicas)
    return [service if i == 1 else f"{service}-{i}" for i in range(1, int(replicas) + 1)]


def service_of(instance: str) -> str:
    """The service an instance name of :func:`instance_names` runs."""
    return instance.split("-", 1)[0]


@dataclass
class Stack:
    """A running embedded cell. ``endpoint`` is where clients on this host connect (``tcp/127.0.0.1:PORT``
    by default, ``tls/...`` when secure)."""

    data_dir: Path
    cell: str
    port: int
    endpoint: str
    #: The embedded router's session, or with ``connect`` a client session of the router joined.
    router: zenoh.Session
    secure_configs: dict[str, Path] | None = None
    processes: dict[str, subprocess.Popen] = field(default_factory=dict)
    in_process: dict[str, tuple[zenoh.Session, object]] = field(default_factory=dict)
    log_dir: Path | None = None
    service_options: dict[str, list[str]] = field(default_factory=dict)

    def client_config(self, identity: str = "cell") -> zenoh.Config:
        """A zenoh.Config that connects to this stack's router; when secure, as ``identity``
        (services.security.IDENTITIES: the cell's by default)."""
        if self.secure_configs is not None:
            return load_zenoh_config(self.secure_configs[identity])
        return zenoh_config(connect=[self.endpoint])

    def service_args(self, instance: str) -> list[str]:
        """Command-line of ``robocell serve SERVICE`` for one instance (:func:`instance_names`) of this stack."""
        name = service_of(instance)
        if self.secure_configs is not None:
            zenoh_args = ["--zenoh-config", str(self.secure_configs[SECURE_IDENTITY[name]])]
        else:
            zenoh_args = ["--connect", self.endpoint]
        args = [sys.executable, "-m", "robocell.cli", "serve", name, *zenoh_args, "--cell", self.cell]
        args += ["--parent-pid", str(os.getpid())]  # the services stop when this process dies
        if name == "skill_store":
            args += ["--data-dir", str(self.data_dir / "store")]
        return args + self.service_options.get(name, [])

    def start_service(self, instance: str) -> subprocess.Popen:
        """Start (or restart) one service instance (a service name, or a replica's name of
        :func:`instance_names`) as a subprocess; its stderr goes to ``log_dir/INSTANCE.log``."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = (self.log_dir / f"{instance}.log").open("ab")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        process = subprocess.Popen(self.service_args(instance), stdout=log, stderr=subprocess.STDOUT, env=env)
        log.close()
        self.processes[instance] = process
        return process

    def kill_service(self, name: str, sig: int = signal.SIGKILL) -> None:
        """Send ``sig`` to a service process and wait for it to exit (for fault tests)."""
        process = self.processes.pop(name)
        process.send_signal(sig)
        process.wait(timeout=STOP_TIMEOUT_S)

    def wait_ready(self, services=SERVICE_NAMES, timeout: float = START_TIMEOUT_S) -> None:
        """Wait for the liveliness tokens; raise with the service's log tail when one died or never came."""
        client = RobocellClient(self.router, self.cell)
        deadline = time.monotonic() + timeout
        while True:
            missing = set(services) - client.alive_services(timeout=1.0)
            if not missing:
                return
            for name in missing:
                process = self.processes.get(name)
                if process is not None and process.poll() is not None:
                    raise ServiceUnavailableError(
                        f"service {name} exited with code {process.returncode}:\n{self.log_tail(name)}",
                        field="service",
                        value=name,
                    )
            if time.monotonic() > deadline:
                tails = "\n".join(f"--- {n}:\n{self.log_tail(n)}" for n in sorted(missing))
                raise ServiceUnavailableError(
                    f"services not alive after {timeout} s: {sorted(missing)}\n{tails}",
                    field="service",
                    value=sorted(missing),
                )
            time.sleep(0.05)

    def log_tail(self, name: str, lines: int = 30) -> str:
        path = self.log_dir / f"{name}.log" if self.log_dir else None
        if path is None or not path.exists():
            return "(no log)"
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])

    def stop(self) -> None:
        """SIGINT every service (they shut down cleanly), kill any that linger, close the router."""
        for process in self.processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for process in self.processes.values():
            try:
                process.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        self.processes.clear()
        for session, service in self.in_process.values():
            service.close()
            session.close()
        self.in_process.clear()
        if not self.router.is_closed():
            self.router.close()


def _listening(listen: Sequence[str], open_router_session):
    """``open_router_session()``, with a router that cannot listen (its port taken, most often by another
    router) told as ServiceUnavailableError naming the endpoints and the ways out."""
    try:
        return open_router_session()
    except zenoh.ZError as exc:
        reason = zenoh_reason(exc)
        raise ServiceUnavailableError(
            f"cannot start the router on {', '.join(listen)}: {reason}. If another router (robocell up, rmw_zenohd) "
            "holds the port, give another --port, or --connect ENDPOINT to join that router",
            field="listen",
            value=list(listen),
        ) from None


def listen_hosts(listen: Sequence[str]) -> list[str]:
    """The host names and addresses of listen endpoints, wildcards left out (the router's
    certificate must name what clients dial)."""
    hosts = [endpoint.partition("/")[2].rpartition(":")[0].strip("[]") for endpoint in listen]
    return [host for host in hosts if host and host not in ("0.0.0.0", "::")]


def make_service(
    name: str, session: zenoh.Session, cell: str, data_dir: Path | None = None, retrain_interval: float | None = None
):
    """A service object by name (not started)."""
    if name == "skill_store":
        from robocell.services.skill_store import SkillStoreService

        return SkillStoreService(session, data_dir, cell)
    if name == "learner":
        from robocell.services.learner import LearnerService

        return LearnerService(session, cell, retrain_interval=retrain_interval)
    if name == "recovery":
        from robocell.services.recovery import RecoveryService

        return RecoveryService(session, cell)
    raise InputError(f"unknown service {name!r}; use one of {', '.join(SERVICE_NAMES)}", field="service", value=name)


@contextlib.contextmanager
def start_stack(data_dir: str | Path, **options) -> Iterator[Stack]:
    """Run the embedded cell while the context is open (``options`` of :func:`launch_stack`); stops
    everything on exit (even on error)."""
    stack = launch_stack(data_dir, **options)
    try:
        yield stack
    finally:
        stack.stop()


def launch_stack(
    data_dir: str | Path,
    *,
    cell: str = DEFAULT_CELL,
    port: int | None = None,
    listen: Sequence[str] = (),
    secure: bool = False,
    secrets_dir: str | Path | None = None,
    shares: Sequence[Share] = (),
    processes: bool = True,
    services=SERVICE_NAMES,
    service_options: dict[str, list[str]] | None = None,
    recovery_replicas: int = 1,
    connect: str | None = None,
) -> Stack:
    """Start the embedded cell and return it; the caller must call ``stop()`` (prefer start_stack).

    Parameters
    ----------
    data_dir : the store's data lives in ``data_dir/store``, service logs in ``data_dir/logs``, the
        secure layout's secrets in ``data_dir/secrets`` unless ``secrets_dir`` is given.
    port : router port on 127.0.0.1 (default: a free one), when ``listen`` is empty.
    listen : the router's endpoints (default ``tcp/127.0.0.1:PORT``, ``tls/...`` when secure); the
        services dial the first one (a wildcard address as loopback: security.dial_endpoint).
    secure : TLS + user/password + access control (services.security), as `robocell up --secure`.
    secrets_dir : where the secure layout's certificates, keys, passwords and client configs are, one
        directory per identity (made there when missing): keeps the secrets out of the data directory.
    shares : skills this cell lets other cells plan with (security.Share); their identities are
        made and admitted too.
    processes : services as subprocesses (default) or as sessions in this process.
    services : which services to start.
    service_options : extra `robocell serve` options per service (subprocesses only).
    recovery_replicas : recovery service processes; each request goes to one live replica and to
        another when it fails, so clients get an answer while one lives (services.replicas).
    connect : the endpoint of a router already running (e.g. rmw_zenohd's ``tcp/127.0.0.1:7447``): no router
        is opened, the services connect there (the open bus only: ``secure`` brings its own router's access
        control). ``port`` and ``listen`` are then not used.

    Raises
    ------
    ServiceUnavailableError when the router cannot listen on its endpoints (another process holds the
    port) or the router at ``connect`` does not accept a session; InputError for ``connect`` with ``secure``.
    """
    from robocell.services.security import dial_endpoint

    data_dir = Path(data_dir)
    data_dir.mkdir(parents=True, exist_ok=True)
    port = port or free_tcp_port()
    secure_paths = None
    if connect is not None:
        if secure:
            raise InputError(
                "connect joins an open router; secure starts its own router with access control",
                field="connect",
                value=connect,
            )
        listen = [connect]
        router = open_session(zenoh_config(connect=[connect]), timeout=JOIN_TIMEOUT_S)
    elif secure:
        from robocell.services.security import layout_cells, make_dev_credentials, missing_secrets, open_secure_router

        listen = list(listen) or [f"tls/127.0.0.1:{port}"]
        secrets_dir = data_dir / "secrets" if secrets_dir is None else Path(secrets_dir)
        cells = layout_cells(cell, shares)
        if missing_secrets(secrets_dir, cells):
            make_dev_credentials(secrets_dir, cells, names=listen_hosts(listen))
        flat = sorted(p.name for p in secrets_dir.glob("*") if p.suffix in (".key", ".password"))
        if flat:  # the layout before one directory per identity: those files are readable and unused
            print(
                f"robocell: {secrets_dir} still holds {flat} of the old flat layout, unused: remove them",
                file=sys.stderr,
            )
        opened = _listening(listen, lambda: open_secure_router(secrets_dir, listen, cell=cell, shares=shares))
        router, secure_paths = opened
    else:
        listen = list(listen) or [loopback_endpoint(port)]
        router = _listening(listen, lambda: open_router(listen))
    endpoint = dial_endpoint(listen[0])
    port = int(endpoint.rsplit(":", 1)[1])
    stack = Stack(
        data_dir=data_dir,
        cell=cell,
        port=port,
        endpoint=endpoint,
        router=router,
        secure_configs=secure_paths,
        log_dir=data_dir / "logs",
        service_options=service_options or {},
    )
    try:
        for name in services:
            for instance in instance_names(name, recovery_replicas if name == "recovery" else 1):
                if processes:
                    stack.start_service(instance)
                else:
                    session = zenoh.open(stack.client_config(SECURE_IDENTITY[name]))
                    service = make_service(name, session, cell, data_dir / "store")
                    stack.in_process[instance] = (session, service.start())
        stack.wait_ready(services)
    except BaseException:
        stack.stop()
        raise
    return stack
