"""Zenoh sessions: configuration (files loaded with their password references resolved), the embedded
router, and every key expression of a cell in one place. The rights on those keys live in
services.security."""

from __future__ import annotations

import json
import os
import re
import socket
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import zenoh

from robocell.lfd.errors import InputError
from robocell.schemas.errors import ServiceUnavailableError
from robocell.schemas.limits import MAX_MESSAGE_BYTES

#: How a client config refers to its password instead of containing it.
PASSWORD_FILE_PREFIX = "file:"
PASSWORD_ENV_PREFIX = "env:"
PASSWORD_FIELD = "transport/auth/usrpwd/password"

DEFAULT_CELL = "cell1"
#: Port of the router `robocell up` runs and clients connect to by default (Zenoh's own default).
DEFAULT_PORT = 7447
#: The services, by the name their liveliness token and `robocell serve` use.
SERVICE_NAMES = ("skill_store", "learner", "recovery")


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


#: The Zenoh setting that caps the size of a message a session reassembles from fragments.
MAX_MESSAGE_SIZE_KEY = "transport/link/rx/max_message_size"


def zenoh_config(
    config_file: str | Path | None = None,
    connect: Iterable[str] = (),
    listen: Iterable[str] = (),
    mode: str | None = None,
) -> zenoh.Config:
    """A zenoh.Config from an optional JSON5 file, overridden by explicit endpoints and mode.

    A file is loaded with :func:`load_zenoh_config` (password references resolved).
    Without a file, multicast scouting is off so that sessions only meet the routers they are told
    about (several cells or test runs on one machine must not discover each other), and no message
    larger than MAX_MESSAGE_BYTES is reassembled (a larger one is dropped by the transport before any
    service buffers or parses it); the mode defaults
    to ``client`` when ``connect`` is given, else ``peer``. A client session needs its router at
    open time: use :func:`open_session` to wait for it.
    """
    connect, listen = list(connect), list(listen)
    if config_file is not None:
        config = load_zenoh_config(config_file)
    else:
        config = zenoh.Config()
        config.insert_json5("scouting/multicast/enabled", "false")
        mode = mode or ("client" if connect else "peer")
        config.insert_json5(MAX_MESSAGE_SIZE_KEY, str(MAX_MESSAGE_BYTES))
        # Reconnect within a second when the router comes back (default backoff grows to 4 s).
        config.insert_json5(
            "connect/retry", '{"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}'
        )
    if mode is not None:
        config.insert_json5("mode", json.dumps(mode))
    for name, endpoints in (("connect", connect), ("listen", listen)):
        if endpoints:
            _insert_endpoints(config, name, endpoints)
    return config


def _insert_endpoints(config: zenoh.Config, name: str, endpoints: list[str]) -> None:
    """``config``'s ``name``/endpoints set to ``endpoints``; one Zenoh does not read is refused by name
    (InputError, field ``name``) instead of Zenoh's parse error of the whole list."""
    try:
        config.insert_json5(f"{name}/endpoints", json.dumps(endpoints))
    except zenoh.ZError as exc:
        for endpoint in endpoints:
            try:
                zenoh.Config().insert_json5(f"{name}/endpoints", json.dumps([endpoint]))
            except zenoh.ZError:
                raise InputError(
                    f"--{name} {endpoint!r} is not a Zenoh endpoint: PROTOCOL/ADDRESS:PORT, e.g. tcp/127.0.0.1:7447",
                    field=name,
                    value=endpoint,
                ) from None
        raise InputError(f"--{name} {endpoints!r}: {exc}", field=name, value=endpoints) from None


def resolve_password(reference: str) -> str:
    """The password a config refers to: ``file:PATH`` (first line of PATH), ``env:NAME``, or literal."""
    if reference.startswith(PASSWORD_FILE_PREFIX):
        path = Path(reference[len(PASSWORD_FILE_PREFIX) :])
        try:
            password = path.read_text().strip()
        except OSError as exc:
            raise InputError(
                f"cannot read the password file {str(path)!r}: {exc.strerror}", field=PASSWORD_FIELD, value=str(path)
            ) from exc
    elif reference.startswith(PASSWORD_ENV_PREFIX):
        name = reference[len(PASSWORD_ENV_PREFIX) :]
        password = os.environ.get(name, "")
    else:
        return reference
    if not password:
        raise InputError(
            f"the password {reference!r} refers to is empty or unset", field=PASSWORD_FIELD, value=reference
        )
    return password


def zenoh_reason(error: Exception) -> str:
    """A Zenoh error's text without the source locations it carries (they say nothing to the user)."""
    return re.sub(r"\s*at /\S+", "", str(error)).strip().rstrip(".")


def load_zenoh_config(path: str | Path) -> zenoh.Config:
    """Load a Zenoh config file and resolve its password reference.

    Use this, not ``zenoh.Config.from_file``, for every ``--zenoh-config FILE``: it is the same
    call for configs without authentication.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"zenoh config file {str(path)!r} does not exist", field="zenoh_config", value=str(path))
    try:
        config = zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        raise InputError(
            f"zenoh config {str(path)!r} is invalid: {exc}", field="zenoh_config", value=str(path)
        ) from exc
    reference = json.loads(config.get_json(PASSWORD_FIELD))
    if isinstance(reference, str):
        config.insert_json5(PASSWORD_FIELD, json.dumps(resolve_password(reference)))
    return config


def open_session(config: zenoh.Config, timeout: float = 30.0) -> zenoh.Session:
    """``zenoh.open(config)``, retried until the router accepts the connection or ``timeout`` s pass.

    Processes of a cell may start in any order; a client-mode session cannot open before its router.
    """
    deadline = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(config)
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline:
                raise ServiceUnavailableError(
                    f"could not open a Zenoh session within {timeout} s: {zenoh_reason(exc)} (is the router "
                    "running there? on a secure cell: this identity's certificate, user and password)",
                    field="connect",
                    value=zenoh_reason(exc),
                ) from None
            time.sleep(0.1)


def open_router(listen_endpoint: str | Iterable[str], connect: Iterable[str] = ()) -> zenoh.Session:
    """Open a Zenoh session in router mode listening on ``listen_endpoint`` only (e.g. ``tcp/127.0.0.1:7447``,
    or a list of endpoints), linked to the routers at ``connect`` (a fleet's routers form one network).

    This is the embedded router of tests, `robocell up` and the cell demo (the secure one is
    services.security.open_secure_router). Its gossip is on, as rmw_zenohd's: ROS 2 nodes are peers that
    learn of each other only from their router's gossip and then meet directly (robocell's own sessions are
    clients, which always go through the router).
    """
    listen = [listen_endpoint] if isinstance(listen_endpoint, str) else list(listen_endpoint)
    config = zenoh_config(connect=connect, listen=listen, mode="router")
    config.insert_json5("scouting/gossip/enabled", "true")
    return zenoh.open(config)


def loopback_endpoint(port: int) -> str:
    """``tcp/127.0.0.1:PORT``."""
    return f"tcp/127.0.0.1:{port}"


def add_zenoh_arguments(parser) -> None:
    """The Zenoh options every robocell process takes: --zenoh-config, --connect, --listen, --cell."""
    parser.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file")
    parser.add_argument(
        "--connect",
        metavar="ENDPOINT",
        action="append",
        default=[],
        help="endpoint of a Zenoh router to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    parser.add_argument(
        "--listen", metavar="ENDPOINT", action="append", default=[], help="endpoint to listen on (repeatable)"
    )
    parser.add_argument(
        "--cell", default=DEFAULT_CELL, help=f"cell id in every key expression (default {DEFAULT_CELL})"
    )


def config_from_args(args, default_connect: str | None = None) -> zenoh.Config:
    """The zenoh.Config the parsed --zenoh-config/--connect/--listen options describe.

    Without --zenoh-config or --connect, ``default_connect`` (e.g. the `robocell up` router) is used when set.
    With --listen the session is a peer, which both dials those routers and listens (a client would not
    listen; and --listen never stands for a router to dial).
    """
    connect = list(args.connect)
    if not (args.zenoh_config or connect) and default_connect:
        connect = [default_connect]
    mode = "peer" if args.listen and not args.zenoh_config else None
    return zenoh_config(args.zenoh_config, connect=connect, listen=args.listen, mode=mode)


def check_key_matches(key_skill: str, key_id: str | None, skill: str, item_id: str | None, what: str) -> None:
    """Raise InputError unless a message's skill (and demo id) are the ones its key names."""
    if key_skill != skill:
        raise InputError(
            f"{what} for skill {skill!r} sent on the key of skill {key_skill!r}", field="skill", value=skill
        )
    if key_id is not None and key_id != item_id:
        raise InputError(f"{what} {item_id!r} sent on the key of {key_id!r}", field="demo_id", value=item_id)


@dataclass(frozen=True)
class Keys:
    """Every key expression of one cell (the table in docs/protocol.md, "Key expressions")."""

    cell: str = DEFAULT_CELL

    @property
    def root(self) -> str:
        return f"robocell/{self.cell}"

    def demo(self, skill: str, demo_id: str) -> str:
        """One demonstration: put (the streaming write), get (read; a payload is refused)."""
        return f"{self.root}/demos/{skill}/{demo_id}"

    def demos(self, skill: str = "*") -> str:
        """Every demonstration of a skill (list)."""
        return f"{self.root}/demos/{skill}/*"

    @property
    def all_demos(self) -> str:
        """What the skill store serves and subscribes to for demonstrations."""
        return f"{self.root}/demos/**"

    def model(self, skill: str = "*") -> str:
        """A skill's model: get (latest, or ?version=N, or ?versions; a payload is refused), put (announce)."""
        return f"{self.root}/skills/{skill}/model"

    # Acknowledged writes are gets with a payload. They have keys of their own, apart from the
    # read keys, because the router's access control sees keys and message kinds, never payloads:
    # on its own key, "may write" is a grant that "may read" does not imply.
    def demo_ingest(self, skill: str = "*", demo_id: str = "*") -> str:
        """Acknowledged write of one demonstration: get with a Demonstration payload -> StoreAck."""
        return f"{self.root}/ingest/demos/{skill}/{demo_id}"

    def model_ingest(self, skill: str = "*") -> str:
        """Acknowledged write of a model version: get with a SkillModel payload -> StoreAck."""
        return f"{self.root}/ingest/models/{skill}"

    @property
    def train(self) -> str:
        return f"{self.root}/learner/train"

    @property
    def recovery(self) -> str:
        return f"{self.root}/recovery/plan"

    def recovery_replica(self, replica: str = "*") -> str:
        """One recovery replica's own plan key (services.replicas): the client sends each request to
        one live replica here, and to the shared ``recovery/plan`` only when none answered."""
        return f"{self.root}/recovery/plan/{replica}"

    def anomaly(self, robot: str = "*") -> str:
        return f"{self.root}/anomalies/{robot}"

    @property
    def skills(self) -> str:
        """The store's index of skills: get (no payload) -> SkillIndex."""
        return f"{self.root}/skills"

    def alive(self, service: str = "*") -> str:
        """Liveliness token of a service."""
        return f"{self.root}/alive/{service}"

    def replica_alive(self, service: str = "*", replica: str = "*") -> str:
        """Liveliness token of one replica of a service (its session id), beside the service's own
        ``alive/<service>``: who is alive to take a request of its own."""
        return f"{self.root}/alive/{service}/{replica}"

    def tap(self, service: str = "*", direction: str = "*", key: str = "**") -> str:
        """Where ``service`` copies what it received and answered (runtime.Tap): ``direction`` is
        query | reply | error, ``key`` the query or reply key relative to ``robocell/<cell>/`` (its
        wildcard chunks spelt ``~any``/``~all``, since a put key has none)."""
        if service == "*" and direction == "*" and key == "**":
            return f"{self.root}/tap/**"
        chunks = ["~all" if c == "**" else "~any" if is_wild(c) else c for c in key.split("/")]
        return f"{self.root}/tap/{service}/{direction}/{'/'.join(chunks)}"

    @property
    def everything(self) -> str:
        """All of this cell's traffic (what `robocell record` records by default)."""
        return f"{self.root}/**"

    def relative(self, key: str) -> str:
        """``key`` without the ``robocell/<cell>/`` prefix (how the access control lists keys)."""
        return "/".join(self.chunks(key))

    def chunks(self, key: str) -> list[str]:
        """The chunks of ``key`` after ``robocell/<cell>/``; raises InputError for another cell's key."""
        prefix = self.root + "/"
        if not key.startswith(prefix):
            raise InputError(f"key {key!r} is not under {prefix!r}", field="key", value=key)
        return key[len(prefix) :].split("/")

    def _concrete(self, key: str, pattern: tuple[str | None, ...], shape: str) -> list[str]:
        """Chunks of ``key`` matching ``pattern`` (None: any single chunk without wildcards);
        InputError naming ``shape``."""
        chunks = self.chunks(str(key))
        if len(chunks) != len(pattern) or any(p != c if p is not None else is_wild(c) for p, c in zip(pattern, chunks)):
            raise InputError(f"key {key!r} is not {self.root}/{shape}", field="key", value=str(key))
        return chunks

    def parse_demo(self, key: str) -> tuple[str, str]:
        """(skill, demo_id) of a concrete demo key."""
        _kind, skill, demo_id = self._concrete(key, ("demos", None, None), "demos/<skill>/<demo_id>")
        return skill, demo_id

    def parse_model(self, key: str) -> str:
        """Skill of a concrete model key."""
        return self._concrete(key, ("skills", None, "model"), "skills/<skill>/model")[1]

    def parse_demo_ingest(self, key: str) -> tuple[str, str]:
        """(skill, demo_id) of a concrete demo-ingest key."""
        _ingest, _kind, skill, demo_id = self._concrete(
            key, ("ingest", "demos", None, None), "ingest/demos/<skill>/<demo_id>"
        )
        return skill, demo_id

    def parse_model_ingest(self, key: str) -> str:
        """Skill of a concrete model-ingest key."""
        return self._concrete(key, ("ingest", "models", None), "ingest/models/<skill>")[2]


def is_wild(key: str) -> bool:
    """Whether a key expression (or one chunk) holds a wildcard (``*``, ``**``, ``$*``)."""
    return "*" in key or "$" in key
