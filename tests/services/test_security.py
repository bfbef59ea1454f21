"""Authentication, TLS and access control on loopback, with real Zenoh sessions.

An embedded router (a Python session in router mode) runs the secure router config that
services/security.py writes; raw client sessions open with each identity's config. Every denial is
checked against a listener that does receive the allowed traffic, so a test fails if the router lets
the denied message through and also if nothing works at all.
"""

from __future__ import annotations

import copy
import json
import threading
import time

import pytest
import zenoh

from robocell.lfd.errors import InputError
from robocell.services import security, zenoh_session
from robocell.services.zenoh_session import Keys, free_tcp_port

CELL = security.DEFAULT_CELL
KEYS = Keys(CELL)
ROOT = KEYS.root
DEMOS = f"{ROOT}/demos/**"
MODELS = f"{ROOT}/skills/*/model"
PLAN = f"{ROOT}/recovery/plan"
#: How long a listener waits for a message that must not come, when no later allowed message from
#: the same session can prove the denied one was dropped rather than late.
QUIET_S = 1.0
ARRIVE_S = 5.0


class Inbox:
    """Thread-safe record of the (key, kind, payload) samples a subscriber received."""

    def __init__(self):
        self._lock = threading.Lock()
        self._items: list[tuple[str, zenoh.SampleKind, bytes]] = []
        self._event = threading.Condition(self._lock)

    def __call__(self, sample: zenoh.Sample) -> None:
        with self._event:
            self._items.append((str(sample.key_expr), sample.kind, sample.payload.to_bytes()))
            self._event.notify_all()

    def items(self) -> list[tuple[str, zenoh.SampleKind, bytes]]:
        with self._lock:
            return list(self._items)

    def keys(self) -> list[str]:
        return [key for key, _, _ in self.items()]

    def wait_for(self, key: str, timeout: float = ARRIVE_S) -> bool:
        deadline = time.monotonic() + timeout
        with self._event:
            while not any(k == key for k, _, _ in self._items):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._event.wait(left)
            return True


@pytest.fixture(scope="module")
def layout(tmp_path_factory):
    """Certificates, the secure router and one open session per identity."""
    cert_dir = security.make_dev_credentials(tmp_path_factory.mktemp("certs"))
    port = free_tcp_port()
    router, paths = security.open_secure_router(cert_dir, port, cell=CELL)
    sessions = {}
    try:
        for identity in security.IDENTITIES:
            sessions[identity] = zenoh.open(zenoh_session.load_zenoh_config(paths[identity]))
        yield {"cert_dir": cert_dir, "port": port, "paths": paths, "sessions": sessions}
    finally:
        for session in sessions.values():
            session.close()
        router.close()


@pytest.fixture(scope="module")
def listeners(layout):
    """The store's subscribers on demos and models, the recovery's on models and its plan queryable."""
    store, recovery, cell = (layout["sessions"][name] for name in ("store", "recovery", "cell"))
    inboxes = {"store_demos": Inbox(), "store_models": Inbox(), "recovery_models": Inbox()}
    plan_queries: list[str] = []

    def answer_plan(query: zenoh.Query) -> None:
        plan_queries.append(str(query.key_expr))
        query.reply(query.key_expr, b"recovery-path")

    declared = [
        store.declare_subscriber(DEMOS, inboxes["store_demos"]),
        store.declare_subscriber(MODELS, inboxes["store_models"]),
        recovery.declare_subscriber(MODELS, inboxes["recovery_models"]),
        recovery.declare_queryable(PLAN, answer_plan),
        recovery.declare_queryable(f"{PLAN}/replica1", answer_plan),  # a replica's own key
    ]
    # Declarations travel to the router asynchronously: wait until an allowed put gets through.
    warmup = f"{ROOT}/demos/warmup/0"
    deadline = time.monotonic() + ARRIVE_S
    while not inboxes["store_demos"].wait_for(warmup, 0.1) and time.monotonic() < deadline:
        cell.put(warmup, b"warmup")
    assert inboxes["store_demos"].wait_for(warmup, 0.1), "the allowed warm-up demo never reached the store"
    yield inboxes | {"plan_queries": plan_queries}
    for entity in declared:
        entity.undeclare()


def ok_payloads(replies) -> list[bytes]:
    return [reply.ok.payload.to_bytes() for reply in replies if reply.ok is not None]


def client_session_with(layout, tmp_path, identity: str, change) -> zenoh.Session:
    """Open a client session with ``identity``'s config altered by ``change(config_dict)``."""
    config = json.loads(security.identity_config_path(layout["cert_dir"], CELL, identity).read_text().split("\n", 1)[1])
    config = copy.deepcopy(config)
    change(config)
    path = tmp_path / f"{identity}-altered.json5"
    path.write_text(json.dumps(config))
    return zenoh.open(zenoh_session.load_zenoh_config(path))


# --- allowed flows ----------------------------------------------------------------------------


def test_cell_demo_reaches_the_store(layout, listeners):
    key = f"{ROOT}/demos/pick/allowed-1"
    layout["sessions"]["cell"].put(key, b"demo")
    assert listeners["store_demos"].wait_for(key)


@pytest.mark.parametrize("key", [PLAN, f"{PLAN}/replica1"], ids=["shared", "replica"])
def test_cell_query_for_a_recovery_plan_is_answered_by_the_recovery_identity(layout, listeners, key):
    replies = list(layout["sessions"]["cell"].get(key, timeout=ARRIVE_S))
    assert ok_payloads(replies) == [b"recovery-path"]
    assert key in listeners["plan_queries"]


def test_a_cell_monitor_sees_the_cells_anomaly_events(layout, listeners):
    monitor_inbox = Inbox()
    monitor = zenoh.open(zenoh_session.load_zenoh_config(layout["paths"]["cell"]))
    try:
        subscriber = monitor.declare_subscriber(f"{ROOT}/anomalies/*", monitor_inbox)
        key = f"{ROOT}/anomalies/arm1"
        deadline = time.monotonic() + ARRIVE_S
        while not monitor_inbox.wait_for(key, 0.1) and time.monotonic() < deadline:
            layout["sessions"]["cell"].put(key, b"anomaly")
        assert monitor_inbox.wait_for(key, 0.1)
        subscriber.undeclare()
    finally:
        monitor.close()


def test_learner_model_reaches_store_and_recovery(layout, listeners):
    key = f"{ROOT}/skills/pick/model"
    layout["sessions"]["learner"].put(key, b"model-from-learner")
    assert listeners["store_models"].wait_for(key)
    assert listeners["recovery_models"].wait_for(key)


# --- denials ----------------------------------------------------------------------------------


def test_cell_cannot_put_a_model(layout, listeners):
    cell, learner = layout["sessions"]["cell"], layout["sessions"]["learner"]
    forged, genuine = f"{ROOT}/skills/forged/model", f"{ROOT}/skills/genuine/model"
    cell.put(forged, b"model-from-cell")
    # A later allowed put from the cell on the same route proves its earlier one was dropped, not late.
    marker = f"{ROOT}/demos/pick/after-forged-model"
    cell.put(marker, b"demo")
    learner.put(genuine, b"model-from-learner")
    assert listeners["store_demos"].wait_for(marker)
    assert listeners["store_models"].wait_for(genuine)
    assert listeners["recovery_models"].wait_for(genuine)
    assert forged not in listeners["store_models"].keys()  # noqa: SIM118 (the listener records keys; it is no dict)
    assert forged not in listeners["recovery_models"].keys()  # noqa: SIM118 (the listener records keys; it is no dict)


def test_nobody_can_delete_a_demo(layout, listeners):
    key = f"{ROOT}/demos/pick/kept"
    cell = layout["sessions"]["cell"]
    cell.put(key, b"demo")
    assert listeners["store_demos"].wait_for(key)
    # Every identity but the store, whose own delete would reach its own subscriber in-process.
    for identity in ("cell", "learner", "recovery"):
        layout["sessions"][identity].delete(key)
    marker = f"{ROOT}/demos/pick/after-delete"
    cell.put(marker, b"demo")
    assert listeners["store_demos"].wait_for(marker)
    time.sleep(QUIET_S)  # the other identities' deletes have no later allowed put to order against
    kinds = [kind for k, kind, _ in listeners["store_demos"].items() if k == key]
    assert kinds == [zenoh.SampleKind.PUT]


BAD_CONFIGS = {
    "no credentials": lambda c: c["transport"].pop("auth"),
    "wrong password": lambda c: c["transport"]["auth"]["usrpwd"].update(password="not-the-password"),
    "no CA certificate": lambda c: c["transport"]["link"]["tls"].pop("root_ca_certificate"),
    "no client certificate": lambda c: [
        c["transport"]["link"]["tls"].pop(k) for k in ("connect_certificate", "connect_private_key", "enable_mtls")
    ],
    "plain tcp": lambda c: (
        c["transport"]["link"].pop("protocols"),
        c["connect"].update(endpoints=[c["connect"]["endpoints"][0].replace("tls/", "tcp/")]),
    ),
}


def test_the_unaltered_client_config_connects(layout, listeners, tmp_path):
    """The control for the next test: the same construction without a change does connect."""
    session = client_session_with(layout, tmp_path, "cell", lambda c: None)
    try:
        key = f"{ROOT}/demos/pick/rebuilt-config"
        session.put(key, b"demo")
        assert listeners["store_demos"].wait_for(key)
    finally:
        session.close()


@pytest.mark.parametrize("what", list(BAD_CONFIGS))
def test_a_session_without_valid_credentials_cannot_connect(layout, listeners, tmp_path, what):
    with pytest.raises(zenoh.ZError):
        session = client_session_with(layout, tmp_path, "cell", BAD_CONFIGS[what])
        session.close()  # reached only if the router accepted it


def test_the_cell_password_does_not_work_with_another_certificate(layout, listeners, tmp_path):
    """A session that opens with the learner's password but the cell's certificate matches no
    subject: neither the cell's nor the learner's rights apply."""
    password = security.read_password(layout["cert_dir"], CELL, "learner")
    learner = security.identity_name(CELL, "learner")
    session = client_session_with(
        layout, tmp_path, "cell", lambda c: c["transport"]["auth"]["usrpwd"].update(user=learner, password=password)
    )
    try:
        demo, model = f"{ROOT}/demos/pick/mixed-identity", f"{ROOT}/skills/mixed/model"
        session.put(demo, b"demo")
        session.put(model, b"model")
        assert ok_payloads(session.get(PLAN, timeout=QUIET_S)) == []
    finally:
        session.close()
    marker = f"{ROOT}/demos/pick/after-mixed-identity"
    layout["sessions"]["cell"].put(marker, b"demo")
    assert listeners["store_demos"].wait_for(marker)
    assert demo not in listeners["store_demos"].keys()  # noqa: SIM118 (the listener records keys; it is no dict)
    assert model not in listeners["store_models"].keys()  # noqa: SIM118 (the listener records keys; it is no dict)


def test_the_cell_cannot_impersonate_the_recovery_service(layout, listeners):
    impostor_queries = []

    def impostor(query: zenoh.Query) -> None:
        impostor_queries.append(str(query.key_expr))
        query.reply(query.key_expr, b"forged-path")

    queryable = layout["sessions"]["cell"].declare_queryable(PLAN, impostor)
    # A second session of the cell asks through the router (the first one would answer itself locally).
    asker = zenoh.open(zenoh_session.load_zenoh_config(layout["paths"]["cell"]))
    try:
        time.sleep(0.2)
        replies = list(asker.get(PLAN, timeout=ARRIVE_S))
    finally:
        asker.close()
        queryable.undeclare()
    assert ok_payloads(replies) == [b"recovery-path"]
    assert impostor_queries == []


def test_the_cell_cannot_subscribe_to_models(layout, listeners):
    spy = Inbox()
    subscriber = layout["sessions"]["cell"].declare_subscriber(MODELS, spy)
    try:
        key = f"{ROOT}/skills/spied/model"
        time.sleep(0.2)
        layout["sessions"]["learner"].put(key, b"model")
        assert listeners["store_models"].wait_for(key)
        time.sleep(QUIET_S)
        assert spy.keys() == []
    finally:
        subscriber.undeclare()


def test_liveliness_tokens_are_seen_through_the_router(layout, listeners):
    token = layout["sessions"]["store"].liveliness().declare_token(f"{ROOT}/alive/skill_store")
    try:
        deadline, seen = time.monotonic() + ARRIVE_S, []
        while not seen and time.monotonic() < deadline:
            replies = layout["sessions"]["cell"].liveliness().get(f"{ROOT}/alive/*", timeout=1.0)
            seen = [str(reply.ok.key_expr) for reply in replies if reply.ok is not None]
        assert seen == [f"{ROOT}/alive/skill_store"]
    finally:
        token.undeclare()


def test_an_identity_cannot_declare_another_services_liveliness_token(layout, listeners):
    """Only the recovery identity may say the recovery service (or one of its replicas) is alive; the
    learner and the cell declaring those tokens, or the store declaring the learner's, are not seen by
    anyone."""
    sessions = layout["sessions"]
    forged = [
        sessions["learner"].liveliness().declare_token(f"{ROOT}/alive/recovery"),
        sessions["cell"].liveliness().declare_token(f"{ROOT}/alive/recovery"),
        sessions["cell"].liveliness().declare_token(f"{ROOT}/alive/recovery/forged"),
        sessions["store"].liveliness().declare_token(f"{ROOT}/alive/learner"),
    ]
    honest = sessions["recovery"].liveliness().declare_token(f"{ROOT}/alive/recovery")
    replica = sessions["recovery"].liveliness().declare_token(f"{ROOT}/alive/recovery/honest")

    def alive(querier: str, service: str) -> list[str]:
        # A session sees its own tokens locally: each querier asks for a token it did not declare.
        replies = sessions[querier].liveliness().get(f"{ROOT}/alive/{service}", timeout=1.0)
        return [str(reply.ok.key_expr) for reply in replies if reply.ok is not None]

    try:
        deadline, seen = time.monotonic() + ARRIVE_S, []
        while not seen and time.monotonic() < deadline:
            seen = alive("store", "recovery")
        assert alive("store", "recovery/*") == [f"{ROOT}/alive/recovery/honest"]
        honest.undeclare()
        replica.undeclare()
        time.sleep(QUIET_S)
        assert seen == [f"{ROOT}/alive/recovery"]
        assert alive("store", "recovery") == [] and alive("cell", "learner") == []
        assert alive("store", "recovery/*") == []
    finally:
        for token in forged:
            token.undeclare()


@pytest.fixture(scope="module")
def ingest(layout, listeners):
    """Stand-ins for the store's ingest queryables, on the store identity: the keys of every write
    query that reached them."""
    writes: list[str] = []

    def store_ingest(query: zenoh.Query) -> None:
        writes.append(str(query.key_expr))
        query.reply(query.key_expr, b"ack")

    store = layout["sessions"]["store"]
    queryables = [
        store.declare_queryable(KEYS.demo_ingest(), store_ingest),
        store.declare_queryable(KEYS.model_ingest(), store_ingest),
    ]
    # Wait until the router routes the cell's allowed write to them.
    probe = KEYS.demo_ingest("warmup", "0")
    deadline = time.monotonic() + ARRIVE_S
    while probe not in writes and time.monotonic() < deadline:
        list(layout["sessions"]["cell"].get(probe, payload=b"write", timeout=0.2))
    assert probe in writes, "the cell's allowed acknowledged write never reached the store"
    yield writes
    for queryable in queryables:
        queryable.undeclare()


#: (identity, key of a write query, whether the router lets it reach the store).
WRITE_QUERIES = [
    ("cell", KEYS.demo_ingest("pick", "from-cell"), True),
    ("learner", KEYS.model_ingest("from-learner"), True),
    ("learner", KEYS.demo_ingest("pick", "from-learner"), False),
    ("recovery", KEYS.demo_ingest("pick", "from-recovery"), False),
    ("recovery", KEYS.model_ingest("from-recovery"), False),
    ("cell", KEYS.model_ingest("from-cell"), False),
    # Wildcards that cover the ingest keys are inside no grant of the learner or the recovery service.
    ("learner", "robocell/**", False),
    ("recovery", f"{ROOT}/ingest/**", False),
    ("recovery", KEYS.model_ingest("*"), False),
]


@pytest.mark.parametrize(
    "writer, key, reaches", WRITE_QUERIES, ids=[f"{w}-{k.removeprefix(ROOT + '/')}" for w, k, _ in WRITE_QUERIES]
)
def test_only_the_cell_writes_demos_and_only_the_learner_writes_models(layout, ingest, writer, key, reaches):
    before = len(ingest)
    replies = list(layout["sessions"][writer].get(key, payload=b"write", timeout=ARRIVE_S if reaches else QUIET_S))
    # The get returns once answered or timed out: a query let through has reached the store by then.
    arrived = ingest[before:]
    if reaches:
        assert ok_payloads(replies) == [b"ack"] and arrived == [key]
    else:
        assert ok_payloads(replies) == [] and arrived == []


# --- the access-control table itself ----------------------------------------------------------


def test_access_control_references_are_consistent_and_default_deny():
    acl = security.access_control(CELL)
    rule_ids = [rule["id"] for rule in acl["rules"]]
    subject_ids = [subject["id"] for subject in acl["subjects"]]
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert len(set(rule_ids)) == len(rule_ids) and len(set(subject_ids)) == len(subject_ids)
    for policy in acl["policies"]:
        assert set(policy["rules"]) <= set(rule_ids)
        assert set(policy["subjects"]) <= set(subject_ids)
    allowed = [rule for rule in acl["rules"] if rule["permission"] == "allow"]
    assert not any("delete" in rule["messages"] for rule in allowed)
    assert all(key.startswith(f"robocell/{CELL}/") for rule in acl["rules"] for key in rule["key_exprs"])


def sent_by(identity: str) -> set[tuple[str, str]]:
    """(message, relative key) pairs ``identity`` may send to the router."""
    return {
        (message, KEYS.relative(key))
        for grant in security.grants(CELL)[identity]
        if grant.flow == security.INGRESS
        for message in grant.messages
        for key in grant.keys
    }


def test_only_the_cell_may_write_demos_and_only_the_learner_models():
    demo_writes = {("put", KEYS.relative(KEYS.all_demos)), ("query", KEYS.relative(KEYS.demo_ingest()))}
    model_writes = {("put", KEYS.relative(KEYS.model())), ("query", KEYS.relative(KEYS.model_ingest()))}
    assert {identity for identity in security.IDENTITIES if sent_by(identity) & demo_writes} == {"cell"}
    assert {identity for identity in security.IDENTITIES if sent_by(identity) & model_writes} == {"learner"}
    assert demo_writes <= sent_by("cell") and model_writes <= sent_by("learner")
    # The ingest keys are apart from every read key: no other query grant reaches them.
    for identity in security.IDENTITIES:
        for message, key in sent_by(identity):
            for write_key in (KEYS.demo_ingest(), KEYS.model_ingest()):
                if message == "query" and zenoh.KeyExpr(f"{ROOT}/{key}").intersects(zenoh.KeyExpr(write_key)):
                    assert (message, key) in demo_writes | model_writes, (identity, message, key)


@pytest.mark.parametrize("cell", ["", "a/b", "**", "c$1", None])
def test_access_control_rejects_a_bad_cell_id(cell):
    with pytest.raises(InputError) as error:
        security.access_control(cell)
    assert error.value.field == "cell"


# --- password references ----------------------------------------------------------------------


def test_password_references_resolve_from_file_env_or_literal(tmp_path, monkeypatch):
    secret = tmp_path / "x.password"
    secret.write_text("s3cret\n")
    monkeypatch.setenv("ROBOCELL_TEST_PASSWORD", "from-env")
    assert zenoh_session.resolve_password(f"file:{secret}") == "s3cret"
    assert zenoh_session.resolve_password("env:ROBOCELL_TEST_PASSWORD") == "from-env"
    assert zenoh_session.resolve_password("literal") == "literal"


@pytest.mark.parametrize("reference", ["file:/nonexistent/robocell.password", "env:ROBOCELL_UNSET_PASSWORD"])
def test_a_missing_password_is_a_clear_error(reference, monkeypatch):
    monkeypatch.delenv("ROBOCELL_UNSET_PASSWORD", raising=False)
    with pytest.raises(InputError) as error:
        zenoh_session.resolve_password(reference)
    assert error.value.field == zenoh_session.PASSWORD_FIELD


def test_secure_configs_refuse_an_incomplete_cert_dir(tmp_path):
    with pytest.raises(InputError) as error:
        security.secure_configs(tmp_path, 7447)
    assert error.value.field == "secrets_dir"
