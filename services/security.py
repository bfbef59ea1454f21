"""Zenoh authentication, TLS and access control for the robocell processes.

One place defines who may do what on the bus: :func:`grants`, which :func:`access_control` renders
into the router's ACL for every cell of a layout, with the router/client configs built around it.

Every process authenticates twice to the router: a client certificate signed by the local CA (mTLS,
its common name is the identity) and a user/password (``transport.auth.usrpwd``). The access control
matches both (a subject lists the username *and* the certificate common name), so a stolen password
without the key, or a key without the password, gets nothing through.

An identity is one role (:data:`IDENTITIES`) of one cell, named ``<cell>.<role>`` (:func:`identity_name`).
Its secrets live in a directory of their own, ``<secrets>/<cell>/<role>/`` (mode 700, files 600,
made by ``deploy/make-certs.sh``): ``ca.pem``, ``<role>.pem``, ``<role>.key``, ``<role>.password`` and
its Zenoh config ``<role>.json5``, written here. Only the process running that identity is given the
directory. The router's files are in ``<secrets>/router/``, the CA's in ``<secrets>/ca/``.

The client configs are plain Zenoh configs (the password is in the file, which is why the file is a
secret and lives only in the identity's directory): zenohd, the zenoh CLI and every binding load them
as they are. The router's config holds no secret (it names its dictionary file); the compose layout's
is committed in ``deploy/zenoh/router.json5``, kept in sync by a test and by
``python -m robocell.services.security write-deploy``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import zenoh

from robocell.lfd.errors import InputError, RobocellError, describe
from robocell.schemas.limits import MAX_MESSAGE_BYTES, is_name
from robocell.services.zenoh_session import DEFAULT_CELL, DEFAULT_PORT, Keys, load_zenoh_config

#: The roles of a cell; each cell has one identity per role (:func:`identity_name`).
IDENTITIES = ("store", "learner", "recovery", "cell", "recorder")
#: An identity's certificate names it <cell>.<role> in its common name, which X.509 caps at 64 characters
#: (deploy/make-certs.sh refuses a longer cell id too).
MAX_SECURE_CELL_CHARS = 64 - 1 - max(len(role) for role in IDENTITIES)
#: The service each service role runs (the name of its liveliness token and tap); the cell and the
#: recorder run none.
SERVICE_OF_IDENTITY = {"store": "skill_store", "learner": "learner", "recovery": "recovery"}
#: Every config file of one cell's layout: the router's plus one per role.
CONFIG_NAMES = ("router",) + IDENTITIES
#: The docker-compose layout: each container mounts its own secrets directory here.
DEPLOY_SECRETS_DIR = "/etc/robocell/secrets"
DEPLOY_ROUTER_HOST = "router"
DEPLOY_DIR = Path(__file__).resolve().parents[1] / "deploy"
DEPLOY_CONFIG_DIR = DEPLOY_DIR / "zenoh"
#: The config that lets the CLI on the compose host talk to the cell (as the cell identity).
HOST_CONFIG_NAME = "host.json5"
MAKE_CERTS_SCRIPT = DEPLOY_DIR / "make-certs.sh"
ROUTER_DIR, CA_DIR = "router", "ca"

INGRESS, EGRESS = "ingress", "egress"
LIVELINESS_WATCH_MESSAGES = ("declare_liveliness_subscriber", "liveliness_query")


@dataclass(frozen=True)
class Grant:
    """One allowed flow through the router for one identity.

    ``flow`` is seen from the router: ``ingress`` is what the identity sends, ``egress`` what the
    router delivers to it. Key expressions are absolute.
    """

    flow: str
    messages: tuple[str, ...]
    keys: tuple[str, ...]


@dataclass(frozen=True)
class Share:
    """Cell ``owner`` lets cell ``reader`` plan with its skill ``skill``: the reader's recovery
    service may read that skill's models from the owner's store (and nothing else of the owner's)."""

    owner: str
    skill: str
    reader: str

    @classmethod
    def parse(cls, text: str, owner: str) -> Share:
        """``SKILL:READER`` (as ``robocell up --share-skill`` takes it), shared by ``owner``."""
        skill, sep, reader = str(text).partition(":")
        if not sep:
            raise InputError(
                f"a shared skill is SKILL:CELL (the cell that may plan with it), got {describe(text)}",
                field="share_skill",
                value=text,
            )
        share = cls(checked_cell(owner), checked_chunk(skill, "share_skill"), checked_cell(reader))
        if share.reader == share.owner:
            raise InputError(f"cell {owner!r} shares {skill!r} with itself", field="share_skill", value=text)
        return share


def _publish(keys: tuple[str, ...]) -> list[Grant]:
    """The identity puts on ``keys`` and learns of the subscribers there."""
    return [Grant(INGRESS, ("put",), keys), Grant(EGRESS, ("declare_subscriber",), keys)]


def _subscribe(keys: tuple[str, ...]) -> list[Grant]:
    """The identity subscribes to ``keys`` and receives the puts there."""
    return [Grant(INGRESS, ("declare_subscriber",), keys), Grant(EGRESS, ("put",), keys)]


def _ask(keys: tuple[str, ...]) -> list[Grant]:
    """The identity queries ``keys``, learns of the queryables there and receives their replies."""
    return [Grant(INGRESS, ("query",), keys), Grant(EGRESS, ("declare_queryable", "reply"), keys)]


def _serve(keys: tuple[str, ...]) -> list[Grant]:
    """The identity declares queryables on ``keys``, receives the queries and sends replies."""
    return [Grant(INGRESS, ("declare_queryable", "reply"), keys), Grant(EGRESS, ("query",), keys)]


def grants(cell: str = DEFAULT_CELL, shares: Iterable[Share] = ()) -> dict[str, list[Grant]]:
    """What each role of ``cell`` may do; anything not granted here is denied (``default_permission: deny``).

    - cell: put demonstrations (plain on ``demos/<skill>/<id>``, or acknowledged as a get with payload
      on ``ingest/demos/<skill>/<id>``) and anomalies, read demonstrations, watch its anomalies (a
      monitor shows an event crossed the router), ask for training and recovery and for the store's
      index of skills; the importer runs as the cell;
    - store: subscribe to and serve demonstrations and skill models, serve both ingest keys and the index
      of skills;
    - learner: serve training, read demonstrations and models, put models (plain on
      ``skills/<skill>/model``, or acknowledged on ``ingest/models/<skill>``): the only one that may;
    - recovery: serve recovery plans (the shared key and each replica's own), read and subscribe to
      models; read the models of another cell's
      skill that cell shares with this one (``shares``);
    - recorder: subscribe to the tap keys (``tap/**``) and nothing else;
    - every service: put on its own tap keys (``tap/<service>/**``), and ask the key its health probe
      asks (`robocell health` inside its container runs as the service's identity);
    - everyone but the recorder: watch and query the liveliness tokens under ``alive/**``; each service
      identity declares only its own tokens (``alive/<service>`` and its replicas'
      ``alive/<service>/<replica>``, :data:`SERVICE_OF_IDENTITY`).

    Access control matches key expressions and message kinds, never payloads, so an acknowledged
    write is a query on an ingest key of its own: "may read a key" never implies "may write there".
    The store refuses a payload on a read key, which closes the last path (a read query with a
    payload). The keys come from services.zenoh_session.Keys.
    """
    keys = Keys(checked_cell(cell))
    demos, models = (keys.all_demos,), (keys.model(),)
    demo_ingest, model_ingest = (keys.demo_ingest(),), (keys.model_ingest(),)
    anomalies = (keys.anomaly("**"),)
    train, plan, skills = (keys.train,), (keys.recovery, keys.recovery_replica()), (keys.skills,)
    shared_models = tuple(sorted(Keys(s.owner).model(s.skill) for s in shares if s.reader == cell))
    return {
        "cell": (
            _publish(demos + anomalies)
            + _subscribe(anomalies)
            + _ask(demos + demo_ingest + plan + train + skills)
            + _liveliness(keys, "cell")
        ),
        "store": _subscribe(demos + models)
        + _serve(demos + models + demo_ingest + model_ingest + skills)
        + _ask(skills)
        + _tap(keys, "store")
        + _liveliness(keys, "store"),
        "learner": _serve(train)
        + _ask(demos + models + model_ingest + train)
        + _publish(models)
        + _tap(keys, "learner")
        + _liveliness(keys, "learner"),
        "recovery": _serve(plan)
        + _ask(models + plan + shared_models)
        + _subscribe(models)
        + _tap(keys, "recovery")
        + _liveliness(keys, "recovery"),
        "recorder": _subscribe((keys.tap(),)),
    }


def _tap(keys: Keys, role: str) -> list[Grant]:
    """A service puts copies of what it received and answered on its own tap keys (runtime.Tap), and
    learns of the subscribers to every tap key: a recorder's ``tap/**`` is not inside the service's own
    keys, and a service copies only while a subscriber matches them."""
    return _publish((f"{keys.root}/tap/{SERVICE_OF_IDENTITY[role]}/**",)) + [
        Grant(EGRESS, ("declare_subscriber",), (keys.tap(),))
    ]


def _liveliness(keys: Keys, role: str) -> list[Grant]:
    """Watch and query the tokens under ``alive/**``; a service's identity declares only its own
    tokens (``alive/<service>``, ``alive/<service>/<replica>``), so no identity can pose as another
    service or one of its replicas."""
    everyone = (keys.alive("**"),)
    watch = [
        Grant(INGRESS, LIVELINESS_WATCH_MESSAGES, everyone),
        Grant(EGRESS, ("liveliness_token", "reply"), everyone),
    ]
    service = SERVICE_OF_IDENTITY.get(role)
    if service is None:
        return watch
    return [Grant(INGRESS, ("liveliness_token",), (keys.alive(service), keys.replica_alive(service)))] + watch


def identity_name(cell: str, role: str) -> str:
    """An identity's certificate common name and Zenoh username: ``<cell>.<role>``."""
    if role not in IDENTITIES:
        raise InputError(f"role must be one of {IDENTITIES}, got {describe(role)}", field="identity", value=role)
    return f"{checked_cell(cell)}.{role}"


def layout_cells(cell: str = DEFAULT_CELL, shares: Iterable[Share] = ()) -> list[str]:
    """Every cell a router's access control and secrets cover: ``cell`` first, then the others the
    shares name."""
    cells = [checked_cell(cell)]
    for share in shares:
        cells += [c for c in (share.owner, share.reader) if c not in cells]
    return cells


def access_control(cells: str | Sequence[str] = DEFAULT_CELL, shares: Iterable[Share] = ()) -> dict:
    """The router's ``access_control`` block (Zenoh 1.x ACL: rules, subjects, policies).

    Parameters
    ----------
    cells : str or sequence of str
        Cell ids whose identities (:func:`identity_name`, one per role) the router admits.
    shares : Share
        Skills a cell lets another cell plan with.

    Returns
    -------
    dict
        JSON-serialisable block: default deny, one allow rule per (identity, flow, messages), a
        deny of ``delete`` on stored demonstrations for every subject (an explicit deny wins over
        any allow), and one subject per identity matching its username *and* certificate name.
    """
    cells = [checked_cell(c) for c in ([cells] if isinstance(cells, str) or cells is None else cells)]
    shares = tuple(shares)
    unknown = sorted({c for s in shares for c in (s.owner, s.reader)} - set(cells))
    if unknown:
        raise InputError(f"shares name cells {unknown} outside the layout {cells}", field="share_skill", value=unknown)
    rules, policies, subjects = [], [], []
    for cell in cells:
        for role, role_grants in grants(cell, shares).items():
            name = identity_name(cell, role)
            rule_ids = []
            for index, grant in enumerate(role_grants):
                rule_id = f"{name}-{grant.flow}-{index}"
                rules.append(
                    {
                        "id": rule_id,
                        "permission": "allow",
                        "flows": [grant.flow],
                        "messages": list(grant.messages),
                        "key_exprs": list(grant.keys),
                    }
                )
                rule_ids.append(rule_id)
            policies.append({"id": name, "rules": rule_ids, "subjects": [name]})
            subjects.append({"id": name, "usernames": [name], "cert_common_names": [name]})
    rules.append(
        {
            "id": "no-demo-delete",
            "permission": "deny",
            "flows": [INGRESS, EGRESS],
            "messages": ["delete"],
            "key_exprs": [Keys(cell).all_demos for cell in cells],
        }
    )
    policies.append({"id": "no-demo-delete", "rules": ["no-demo-delete"], "subjects": ["anyone"]})
    subjects.append({"id": "anyone"})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def checked_chunk(value: str, field: str) -> str:
    """Raise InputError unless ``value`` is one plain key-expression chunk."""
    if not isinstance(value, str) or not value or any(c in value for c in "/*$?#"):
        raise InputError(
            f"{field} must be a non-empty key-expression chunk without / * $ ? #, got {describe(value)}",
            field=field,
            value=value,
        )
    return value


def checked_cell(cell: str) -> str:
    """Raise InputError unless ``cell`` is one plain key-expression chunk (and not a directory name
    the secrets layout uses for itself)."""
    checked_chunk(cell, "cell")
    if cell in (ROUTER_DIR, CA_DIR) or ":" in cell or not is_name(cell):
        raise InputError(
            f"cell id must be a name (1-64 letters, digits, '_', '.' or '-', starting with a letter or digit) other "
            f"than {ROUTER_DIR!r} and {CA_DIR!r}, got {cell!r}",
            field="cell",
            value=cell,
        )
    return cell


def _tls_node(mode: str, endpoints: dict, tls: dict, usrpwd: dict) -> dict:
    """A config that speaks TLS only and never scouts: every endpoint is explicit, so nothing
    unplanned is discovered or joins. No message above MAX_MESSAGE_BYTES is reassembled."""
    return {
        "mode": mode,
        **endpoints,
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {"protocols": ["tls"], "tls": tls, "rx": {"max_message_size": MAX_MESSAGE_BYTES}},
            "auth": {"usrpwd": usrpwd},
        },
    }


def router_config(
    router_dir: str, listen: Sequence[str], cells: str | Sequence[str] = DEFAULT_CELL, shares: Iterable[Share] = ()
) -> dict:
    """The router's config: TLS only, mutual TLS, user/password dictionary, access control.

    Parameters
    ----------
    router_dir : str
        The router's secrets directory (``<secrets>/router`` of ``deploy/make-certs.sh``: ca.pem,
        router.pem, router.key, credentials.txt) as seen by the router process.
    listen : sequence of str
        Endpoints, e.g. ``["tls/0.0.0.0:7447"]``.
    cells, shares : see :func:`access_control`.
    """
    tls = {
        "root_ca_certificate": f"{router_dir}/ca.pem",
        "listen_certificate": f"{router_dir}/router.pem",
        "listen_private_key": f"{router_dir}/router.key",
        "enable_mtls": True,
    }
    config = _tls_node(
        "router", {"listen": {"endpoints": list(listen)}}, tls, {"dictionary_file": f"{router_dir}/credentials.txt"}
    )
    return config | {"access_control": access_control(cells, shares)}


def client_config(cell: str, role: str, identity_dir: str, connect: Sequence[str], password: str) -> dict:
    """One identity's client config: TLS to the router with its certificate, its username and its
    password (literally: the config is a plain Zenoh config, and a secret).

    ``identity_dir`` is the identity's secrets directory as seen by the process that runs it.
    """
    name = identity_name(cell, role)
    tls = {
        "root_ca_certificate": f"{identity_dir}/ca.pem",
        "connect_certificate": f"{identity_dir}/{role}.pem",
        "connect_private_key": f"{identity_dir}/{role}.key",
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }
    return _tls_node(
        "client", {"connect": {"endpoints": list(connect)}}, tls, {"user": name, "password": str(password)}
    )


def dial_endpoint(listen: str) -> str:
    """Where a process on the router's host dials a listen endpoint: a wildcard address becomes the
    loopback one (``tls/0.0.0.0:P`` -> ``tls/127.0.0.1:P``, ``[::]`` -> ``[::1]``)."""
    protocol, sep, address = listen.partition("/")
    host, colon, port = address.rpartition(":")
    if not sep or not colon or not port.isdigit():
        raise InputError(f"endpoint must be PROTOCOL/HOST:PORT, got {describe(listen)}", field="listen", value=listen)
    host = {"0.0.0.0": "127.0.0.1", "[::]": "[::1]"}.get(host, host)
    return f"{protocol}/{host}:{port}"


def render_json5(name: str, config: dict) -> str:
    """A config as the text of a JSON5 file (JSON is valid JSON5), with a header saying its origin."""
    header = (
        f"// robocell Zenoh config: {name}. Generated by services/security.py; edit the generator, not this file.\n"
    )
    return header + json.dumps(config, indent=2) + "\n"


def write_private(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically, readable by its owner only (mode 600)."""
    temp = path.with_name(path.name + ".tmp")
    fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as stream:
        stream.write(text)
    os.chmod(temp, 0o600)
    os.replace(temp, path)
    return path


def identity_dir(secrets_dir: str | Path, cell: str, role: str) -> Path:
    """The secrets directory of ``cell``'s identity ``role``: ``<secrets>/<cell>/<role>``."""
    identity_name(cell, role)
    return Path(secrets_dir) / cell / role


def identity_config_path(secrets_dir: str | Path, cell: str, role: str) -> Path:
    """The identity's Zenoh config in its secrets directory: ``<secrets>/<cell>/<role>/<role>.json5``."""
    return identity_dir(secrets_dir, cell, role) / f"{role}.json5"


def read_password(secrets_dir: str | Path, cell: str, role: str) -> str:
    path = identity_dir(secrets_dir, cell, role) / f"{role}.password"
    try:
        return path.read_text().strip()
    except OSError as exc:
        raise InputError(
            f"cannot read the password {str(path)!r}: {exc.strerror}", field="secrets_dir", value=str(path)
        ) from exc


def write_client_configs(
    secrets_dir: str | Path,
    cells: Sequence[str],
    connect: Sequence[str],
    *,
    seen_as: str | None = None,
    name: str | None = None,
    roles: Sequence[str] = IDENTITIES,
) -> dict[tuple[str, str], Path]:
    """Write each identity's client config into its secrets directory; (cell, role) -> path.

    ``seen_as`` is the identity directory's path inside the process's container (the compose
    layout); None: the real path. ``name`` is the file name (default ``<role>.json5``).
    """
    paths = {}
    for cell in cells:
        for role in roles:
            directory = identity_dir(secrets_dir, cell, role)
            path = directory / (name or f"{role}.json5")
            seen = seen_as or directory.resolve().as_posix()
            config = client_config(cell, role, seen, connect, read_password(secrets_dir, cell, role))
            paths[(cell, role)] = write_private(path, render_json5(identity_name(cell, role), config))
    return paths


def deploy_router_config() -> dict:
    """The docker-compose layout's router: listens on all interfaces, admits the default cell."""
    return router_config(DEPLOY_SECRETS_DIR, [f"tls/0.0.0.0:{DEFAULT_PORT}"], [DEFAULT_CELL])


def missing_secrets(secrets_dir: str | Path, cells: Sequence[str]) -> list[str]:
    """Files ``deploy/make-certs.sh`` makes that ``secrets_dir`` lacks for ``cells`` (relative paths)."""
    root = Path(secrets_dir)
    files = [f"{ROUTER_DIR}/{n}" for n in ("ca.pem", "router.pem", "router.key", "credentials.txt")]
    for cell in cells:
        for role in IDENTITIES:
            files += [f"{cell}/{role}/{n}" for n in ("ca.pem", f"{role}.pem", f"{role}.key", f"{role}.password")]
    return [name for name in files if not (root / name).is_file()]


def secure_configs(
    secrets_dir: str | Path,
    listen: int | Sequence[str],
    *,
    cell: str = DEFAULT_CELL,
    shares: Iterable[Share] = (),
) -> dict[str, Path]:
    """Config files for the embedded secure layout, name -> path (``router`` and each role of ``cell``).

    Writes ``<secrets>/router/router.json5`` (listening on ``listen``: endpoints, or a port on
    127.0.0.1) and every identity's plain client config ``<secrets>/<cell>/<role>/<role>.json5``, for
    ``cell`` and the cells ``shares`` name (:func:`identity_config_path`), dialling the first listen
    endpoint (:func:`dial_endpoint`).

    Parameters
    ----------
    secrets_dir : str or Path
        Directory made by :func:`make_dev_credentials` (``deploy/make-certs.sh``).
    listen : int or sequence of str
        The router's TLS port on 127.0.0.1, or its listen endpoints.
    """
    if isinstance(listen, int) and not isinstance(listen, bool):
        if not 0 < listen < 65536:
            raise InputError(f"port must be an integer in 1..65535, got {listen!r}", field="port", value=listen)
        listen = [f"tls/127.0.0.1:{listen}"]
    listen = list(listen)
    if not listen or any(not str(e).startswith("tls/") for e in listen):
        raise InputError(
            f"the secure router listens on tls/ endpoints only, got {listen}", field="listen", value=listen
        )
    shares = tuple(shares)
    cells = layout_cells(cell, shares)
    root = Path(secrets_dir).resolve()
    missing = missing_secrets(root, cells)
    if missing:
        raise InputError(
            f"secrets_dir {str(root)!r} lacks {missing[:6]}{' ...' if len(missing) > 6 else ''}; run "
            f"deploy/make-certs.sh {' '.join(f'-c {c}' for c in cells)} {root} (or make_dev_credentials)",
            field="secrets_dir",
            value=str(root),
        )
    router_dir = (root / ROUTER_DIR).as_posix()
    paths = {"router": root / ROUTER_DIR / "router.json5"}
    write_private(paths["router"], render_json5("router", router_config(router_dir, listen, cells, shares)))
    written = write_client_configs(root, cells, [dial_endpoint(listen[0])])
    return paths | {role: written[(cell, role)] for role in IDENTITIES}


def make_dev_credentials(
    directory: str | Path, cells: Sequence[str] = (DEFAULT_CELL,), names: Sequence[str] = ()
) -> Path:
    """Make (or extend) a local CA, certificates and passwords in ``directory`` by running
    deploy/make-certs.sh for ``cells``, with ``names`` added to the router certificate.

    An existing CA and existing passwords are kept. Returns the directory. Needs ``openssl`` and the
    source tree's ``deploy/`` (raises RobocellError naming what is missing).
    """
    if not MAKE_CERTS_SCRIPT.is_file():
        raise RobocellError(
            f"certificate script not found at {MAKE_CERTS_SCRIPT}",
            field="make_certs_script",
            value=str(MAKE_CERTS_SCRIPT),
        )
    out = Path(directory)
    options = [arg for cell in cells for arg in ("-c", checked_cell(cell))]
    options += [arg for name in names for arg in ("-n", name)]
    result = subprocess.run(
        ["sh", str(MAKE_CERTS_SCRIPT), *options, str(out)], capture_output=True, text=True, check=False
    )
    if result.returncode != 0:
        raise RobocellError(
            f"make-certs.sh failed ({result.returncode}): {result.stderr.strip()}", field="secrets_dir", value=str(out)
        )
    return out


def open_secure_router(
    secrets_dir: str | Path, listen: int | Sequence[str], *, cell: str = DEFAULT_CELL, shares: Iterable[Share] = ()
) -> tuple[zenoh.Session, dict[str, Path]]:
    """Open the embedded router (a Python Zenoh session in router mode) with the secure config.

    Writes the layout's configs (see :func:`secure_configs`) and returns ``(session, paths)``; the
    caller closes the session.
    """
    paths = secure_configs(secrets_dir, listen, cell=cell, shares=shares)
    return zenoh.open(load_zenoh_config(paths["router"])), paths


def setup_deploy(deploy_dir: str | Path = DEPLOY_DIR, names: Sequence[str] = ()) -> dict[str, Path]:
    """The compose layout's set-up step, in ``deploy_dir`` (the folder of docker-compose.yml): the
    secrets (``certs/``, by deploy/make-certs.sh), every container's client config in its identity's
    directory, the host's CLI config (``certs/<cell>/cell/host.json5``), the store's data directory
    (``data/store``), the sim's outputs (``out``) and ``.env`` (the user id the containers run as:
    the owner of those files). Returns what it made, by name."""
    root = Path(deploy_dir)
    certs = make_dev_credentials(root / "certs", [DEFAULT_CELL], names)
    write_client_configs(
        certs, [DEFAULT_CELL], [f"tls/{DEPLOY_ROUTER_HOST}:{DEFAULT_PORT}"], seen_as=DEPLOY_SECRETS_DIR
    )
    # The host dials the port compose publishes, by a name the router's certificate holds.
    host = write_client_configs(
        certs, [DEFAULT_CELL], [f"tls/localhost:{DEFAULT_PORT}"], name=HOST_CONFIG_NAME, roles=("cell",)
    )
    made = {"certs": certs, "host_config": host[(DEFAULT_CELL, "cell")], "data": root / "data" / "store"}
    made["out"] = root / "out"
    for directory in (made["data"], made["out"]):
        directory.mkdir(parents=True, exist_ok=True)
    # Compose reads .env next to the compose file: the containers run as the owner of the secrets.
    made["env"] = root / ".env"
    made["env"].write_text(f"ROBOCELL_UID={os.getuid()}\nROBOCELL_GID={os.getgid()}\n")
    if os.getuid() == 0:  # the images' own user is unprivileged; the owner of the secrets is what they run as
        print(
            "setup-deploy: run as root, so the containers will run as root (ROBOCELL_UID=0 in .env); run it as "
            "the user who should own the secrets and the data",
            file=sys.stderr,
        )
    return made


def main(argv: list[str] | None = None) -> int:
    """``python -m robocell.services.security write-deploy [DIR]`` regenerates deploy/zenoh/router.json5;
    ``... setup-deploy [--certs DIR] [-n HOST]...`` is the compose layout's set-up step."""
    parser = argparse.ArgumentParser(prog="python -m robocell.services.security")
    sub = parser.add_subparsers(dest="command", required=True)
    write = sub.add_parser("write-deploy", help="regenerate the committed router config of deploy/zenoh/")
    write.add_argument("dir", nargs="?", type=Path, default=DEPLOY_CONFIG_DIR, help="output directory")
    setup = sub.add_parser("setup-deploy", help="secrets, client configs and the data and output dirs of compose")
    setup.add_argument(
        "--deploy-dir", type=Path, default=DEPLOY_DIR, help="folder of docker-compose.yml (default deploy/)"
    )
    setup.add_argument(
        "-n", "--name", action="append", default=[], metavar="HOST_OR_IP", help="another name of the router host"
    )
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if args.command == "write-deploy":
        args.dir.mkdir(parents=True, exist_ok=True)
        path = args.dir / "router.json5"
        path.write_text(render_json5("router", deploy_router_config()))
        print(f"router: {path}")
        return 0
    for what, path in setup_deploy(args.deploy_dir, args.name).items():
        print(f"{what}: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
