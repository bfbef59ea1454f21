"""Zenoh authentication, TLS and access control for the robocell processes.

One place defines who may do what on the bus: :func:`grants`, which :func:`access_control` renders
into the router's ACL, with the router/client configs built around it. The same builders render

* the committed files in ``deploy/zenoh/`` (the docker-compose layout: router host ``router``, certs
  mounted at ``/etc/robocell/certs``), kept in sync by a test and by ``python -m robocell.services.security
  write-deploy``;
* the embedded loopback layout of ``robocell up --secure`` (:func:`secure_configs`): the same files
  with the cert directory and the port substituted.

Every process authenticates twice to the router: a client certificate signed by the local CA (mTLS,
its common name is the identity) and a user/password (``transport.auth.usrpwd``). The access control
matches both (a subject lists the username *and* the certificate common name), so a stolen password
without the key, or a key without the password, gets nothing through.

Passwords never sit in a config file: a client config names where to read it, as
``password: "file:/path/to/<identity>.password"`` or ``password: "env:VARIABLE"``, and
services.zenoh_session.load_zenoh_config resolves the reference (the session module loads every config
file; this module only writes them). A config loaded with plain ``zenoh.Config.from_file``
still parses, but its password is the reference string itself, which the router rejects.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import zenoh

from robocell.lfd.errors import InputError, RobocellError, describe
from robocell.schemas.limits import MAX_MESSAGE_BYTES
from robocell.services.zenoh_session import DEFAULT_CELL, DEFAULT_PORT, PASSWORD_FILE_PREFIX, Keys, load_zenoh_config

#: Client identities, each a username, a certificate common name and a config file name.
IDENTITIES = ("store", "learner", "recovery", "cell")
#: The service each service identity runs (the name of its liveliness token); the cell runs none.
SERVICE_OF_IDENTITY = {"store": "skill_store", "learner": "learner", "recovery": "recovery"}
#: Every config file the layouts use: the router's plus one per identity.
CONFIG_NAMES = ("router",) + IDENTITIES
#: The docker-compose layout (deploy/docker-compose.yml mounts the certs and configs here).
DEPLOY_CERT_DIR = "/etc/robocell/certs"
DEPLOY_ROUTER_HOST = "router"
DEPLOY_DIR = Path(__file__).resolve().parents[1] / "deploy"
DEPLOY_CONFIG_DIR = DEPLOY_DIR / "zenoh"
MAKE_CERTS_SCRIPT = DEPLOY_DIR / "make-certs.sh"

INGRESS, EGRESS = "ingress", "egress"
LIVELINESS_WATCH_MESSAGES = ("declare_liveliness_subscriber", "liveliness_query")


@dataclass(frozen=True)
class Grant:
    """One allowed flow through the router for one identity.

    ``flow`` is seen from the router: ``ingress`` is what the identity sends, ``egress`` what the
    router delivers to it. Key expressions are relative to ``robocell/<cell>/``.
    """

    flow: str
    messages: tuple[str, ...]
    keys: tuple[str, ...]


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


def grants() -> dict[str, list[Grant]]:
    """What each identity may do; anything not granted here is denied (``default_permission: deny``).

    - cell: put demonstrations (plain on ``demos/<skill>/<id>``, or acknowledged as a get with payload
      on ``ingest/demos/<skill>/<id>``) and anomalies, read demonstrations, watch its anomalies (a
      monitor shows an event crossed the router), ask for training and recovery and for the store's
      index of skills; the importer runs as the cell;
    - store: subscribe to and serve demonstrations and skill models, serve both ingest keys and the index
      of skills;
    - learner: serve training, read demonstrations and models, put models (plain on
      ``skills/<skill>/model``, or acknowledged on ``ingest/models/<skill>``): the only one that may;
    - recovery: serve recovery plans, read and subscribe to models;
    - everyone: watch and query the liveliness tokens under ``alive/**``; each service identity
      declares only its own token (``alive/<service>``, :data:`SERVICE_OF_IDENTITY`).

    Access control matches key expressions and message kinds, never payloads, so an acknowledged
    write is a query on an ingest key of its own: "may read a key" never implies "may write there".
    The store refuses a payload on a read key, which closes the last path (a read query with a
    payload). The keys come from services.zenoh_session.Keys, relative to ``robocell/<cell>/``.
    """
    keys = Keys()
    demos, models = (keys.relative(keys.all_demos),), (keys.relative(keys.model()),)
    demo_ingest, model_ingest = (keys.relative(keys.demo_ingest()),), (keys.relative(keys.model_ingest()),)
    anomalies = (keys.relative(keys.anomaly("**")),)
    train, plan = (keys.relative(keys.train),), (keys.relative(keys.recovery),)
    skills = (keys.relative(keys.skills),)
    return {
        "cell": (
            _publish(demos + anomalies)
            + _subscribe(anomalies)
            + _ask(demos + demo_ingest + plan + train + skills)
            + _liveliness("cell")
        ),
        "store": _subscribe(demos + models)
        + _serve(demos + models + demo_ingest + model_ingest + skills)
        + _liveliness("store"),
        "learner": _serve(train) + _ask(demos + models + model_ingest) + _publish(models) + _liveliness("learner"),
        "recovery": _serve(plan) + _ask(models) + _subscribe(models) + _liveliness("recovery"),
    }


def _liveliness(identity: str) -> list[Grant]:
    """Everyone watches and queries the tokens under ``alive/**``; a service's identity declares only
    its own token (``alive/<service>``), so no identity can pose as another service."""
    keys = Keys()
    everyone = (keys.relative(keys.alive("**")),)
    watch = [
        Grant(INGRESS, LIVELINESS_WATCH_MESSAGES, everyone),
        Grant(EGRESS, ("liveliness_token", "reply"), everyone),
    ]
    service = SERVICE_OF_IDENTITY.get(identity)
    if service is None:
        return watch
    return [Grant(INGRESS, ("liveliness_token",), (keys.relative(keys.alive(service)),))] + watch


def access_control(cell: str = DEFAULT_CELL) -> dict:
    """The router's ``access_control`` block (Zenoh 1.x ACL: rules, subjects, policies).

    Parameters
    ----------
    cell : str
        Cell id, the second segment of every robocell key expression.

    Returns
    -------
    dict
        JSON-serialisable block: default deny, one allow rule per (identity, flow, messages), a
        deny of ``delete`` on stored demonstrations for every subject (an explicit deny wins over
        any allow), and one subject per identity matching its username *and* certificate name.
    """
    checked_cell(cell)
    prefix = f"robocell/{cell}/"
    rules, policies = [], []
    for identity, identity_grants in grants().items():
        rule_ids = []
        for index, grant in enumerate(identity_grants):
            rule_id = f"{identity}-{grant.flow}-{index}"
            rules.append(
                {
                    "id": rule_id,
                    "permission": "allow",
                    "flows": [grant.flow],
                    "messages": list(grant.messages),
                    "key_exprs": [prefix + key for key in grant.keys],
                }
            )
            rule_ids.append(rule_id)
        policies.append({"id": identity, "rules": rule_ids, "subjects": [identity]})
    rules.append(
        {
            "id": "no-demo-delete",
            "permission": "deny",
            "flows": [INGRESS, EGRESS],
            "messages": ["delete"],
            "key_exprs": [prefix + "demos/**"],
        }
    )
    policies.append({"id": "no-demo-delete", "rules": ["no-demo-delete"], "subjects": ["anyone"]})
    subjects = [{"id": identity, "usernames": [identity], "cert_common_names": [identity]} for identity in IDENTITIES]
    subjects.append({"id": "anyone"})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def checked_cell(cell: str) -> str:
    """Raise InputError unless ``cell`` is one plain key-expression chunk."""
    if not isinstance(cell, str) or not cell or any(c in cell for c in "/*$?#"):
        raise InputError(
            f"cell id must be a non-empty key-expression chunk without / * $ ? #, got {describe(cell)}",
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


def router_config(cert_dir: str, listen_endpoint: str, cell: str = DEFAULT_CELL) -> dict:
    """The router's config: TLS only, mutual TLS, user/password dictionary, access control.

    Parameters
    ----------
    cert_dir : str
        Directory made by ``deploy/make-certs.sh`` (ca.pem, router.pem, router.key, credentials.txt)
        as seen by the router process.
    listen_endpoint : str
        e.g. ``tls/[::]:7447`` or ``tls/127.0.0.1:7447``.
    cell : str
        Cell id the access control is written for.
    """
    tls = {
        "root_ca_certificate": f"{cert_dir}/ca.pem",
        "listen_certificate": f"{cert_dir}/router.pem",
        "listen_private_key": f"{cert_dir}/router.key",
        "enable_mtls": True,
    }
    config = _tls_node(
        "router", {"listen": {"endpoints": [listen_endpoint]}}, tls, {"dictionary_file": f"{cert_dir}/credentials.txt"}
    )
    return config | {"access_control": access_control(cell)}


def client_config(identity: str, cert_dir: str, connect_endpoint: str) -> dict:
    """One identity's client config: TLS to the router with its certificate and its password.

    The password is a ``file:`` reference to ``<cert_dir>/<identity>.password``, resolved by
    services.zenoh_session.load_zenoh_config.
    """
    if identity not in IDENTITIES:
        raise InputError(
            f"identity must be one of {IDENTITIES}, got {describe(identity)}", field="identity", value=identity
        )
    tls = {
        "root_ca_certificate": f"{cert_dir}/ca.pem",
        "connect_certificate": f"{cert_dir}/{identity}.pem",
        "connect_private_key": f"{cert_dir}/{identity}.key",
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }
    return _tls_node(
        "client",
        {"connect": {"endpoints": [connect_endpoint]}},
        tls,
        {"user": identity, "password": f"{PASSWORD_FILE_PREFIX}{cert_dir}/{identity}.password"},
    )


def layout_configs(
    cert_dir: str, host: str, port: int, cell: str = DEFAULT_CELL, listen_host: str | None = None
) -> dict[str, dict]:
    """Every config of one layout, name -> config dict (names: :data:`CONFIG_NAMES`).

    ``listen_host`` is where the router binds (default ``host``); clients dial ``host``.
    """
    if not isinstance(port, int) or isinstance(port, bool) or not 0 < port < 65536:
        raise InputError(f"port must be an integer in 1..65535, got {describe(port)}", field="port", value=port)
    listen = listen_host if listen_host is not None else host
    configs = {"router": router_config(cert_dir, f"tls/{_endpoint_host(listen)}:{port}", cell)}
    for identity in IDENTITIES:
        configs[identity] = client_config(identity, cert_dir, f"tls/{_endpoint_host(host)}:{port}")
    return configs


def _endpoint_host(host: str) -> str:
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


def deploy_configs() -> dict[str, dict]:
    """The docker-compose layout: router listens on all interfaces, clients dial ``router``."""
    return layout_configs(DEPLOY_CERT_DIR, DEPLOY_ROUTER_HOST, DEFAULT_PORT, DEFAULT_CELL, listen_host="0.0.0.0")


def render_json5(name: str, config: dict) -> str:
    """A config as the text of a JSON5 file (JSON is valid JSON5), with a header saying its origin."""
    header = (
        f"// robocell Zenoh config: {name}. Generated by services/security.py "
        f"(python -m robocell.services.security write-deploy); edit the generator, not this file.\n"
    )
    return header + json.dumps(config, indent=2) + "\n"


def write_configs(configs: dict[str, dict], out_dir: str | Path) -> dict[str, Path]:
    """Write ``<name>.json5`` for each config into ``out_dir``; return name -> path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, config in configs.items():
        path = out / f"{name}.json5"
        temp = path.with_suffix(".json5.tmp")
        temp.write_text(render_json5(name, config))
        os.replace(temp, path)
        paths[name] = path
    return paths


def secure_configs(
    cert_dir: str | Path, port: int, *, cell: str = DEFAULT_CELL, host: str = "127.0.0.1"
) -> dict[str, Path]:
    """Config files for the embedded secure layout on loopback, identity -> path.

    The same configs as ``deploy/zenoh/`` with ``cert_dir`` and ``port`` substituted, written to
    ``<cert_dir>/zenoh/<name>.json5``. Keys: ``router``, ``store``, ``learner``, ``recovery``,
    ``cell``. Load the client ones with services.zenoh_session.load_zenoh_config.

    Parameters
    ----------
    cert_dir : str or Path
        Directory made by :func:`make_dev_credentials` (or ``deploy/make-certs.sh``).
    port : int
        TCP port of the router's TLS listener.
    """
    cert_path = Path(cert_dir).resolve()
    missing = [name for name in _required_cert_files() if not (cert_path / name).is_file()]
    if missing:
        raise InputError(
            f"cert_dir {str(cert_path)!r} lacks {missing}; run "
            f"deploy/make-certs.sh {cert_path} (or make_dev_credentials)",
            field="cert_dir",
            value=str(cert_path),
        )
    configs = layout_configs(cert_path.as_posix(), host, port, cell)
    return write_configs(configs, cert_path / "zenoh")


def _required_cert_files() -> list[str]:
    files = ["ca.pem", "router.pem", "router.key", "credentials.txt"]
    for identity in IDENTITIES:
        files += [f"{identity}.pem", f"{identity}.key", f"{identity}.password"]
    return files


def make_dev_credentials(directory: str | Path) -> Path:
    """Make a local CA, certificates and passwords in ``directory`` by running deploy/make-certs.sh.

    Existing passwords are kept. Returns the directory. Needs ``openssl`` and the source tree's
    ``deploy/`` (raises RobocellError naming what is missing).
    """
    if not MAKE_CERTS_SCRIPT.is_file():
        raise RobocellError(
            f"certificate script not found at {MAKE_CERTS_SCRIPT}",
            field="make_certs_script",
            value=str(MAKE_CERTS_SCRIPT),
        )
    out = Path(directory)
    result = subprocess.run(["sh", str(MAKE_CERTS_SCRIPT), str(out)], capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise RobocellError(
            f"make-certs.sh failed ({result.returncode}): {result.stderr.strip()}", field="cert_dir", value=str(out)
        )
    return out


def open_secure_router(
    cert_dir: str | Path, port: int, *, cell: str = DEFAULT_CELL
) -> tuple[zenoh.Session, dict[str, Path]]:
    """Open the embedded router (a Python Zenoh session in router mode) with the secure config.

    Writes the layout's configs (see :func:`secure_configs`) and returns ``(session, paths)``; the
    caller closes the session.
    """
    paths = secure_configs(cert_dir, port, cell=cell)
    return zenoh.open(load_zenoh_config(paths["router"])), paths


def main(argv: list[str] | None = None) -> int:
    """``python -m robocell.services.security write-deploy [DIR]``: regenerate deploy/zenoh/*.json5."""
    args = sys.argv[1:] if argv is None else argv
    if not args or args[0] != "write-deploy" or len(args) > 2:
        print("usage: python -m robocell.services.security write-deploy [DIR]", file=sys.stderr)
        return 2
    out = Path(args[1]) if len(args) == 2 else DEPLOY_CONFIG_DIR
    for name, path in write_configs(deploy_configs(), out).items():
        print(f"{name}: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
