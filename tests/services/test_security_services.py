"""The real services under the secure layout: the access control lets their traffic through and
still stops every identity from writing what is not its own to write (the cell a model, the learner
a demonstration, the recovery service either), by put, by acknowledged write or by a payload on a
read key.

`robocell up --secure` (services.launcher.start_stack(secure=True)): the embedded secure router and
the skill store, learner and recovery service as subprocesses, each with its own identity's config
(certificate + password); the cell is a RobocellClient on the cell identity.
"""

from __future__ import annotations

import stat
import time

import pytest
import zenoh
from mcap.reader import make_reader

from robocell.schemas import ErrorReply, RecoveryPath, RecoveryRequest, SkillModel, TrainRequest, ViaPoint
from robocell.schemas.errors import ServiceUnavailableError
from robocell.services import security
from robocell.services.client import RobocellClient
from robocell.services.launcher import SECURE_IDENTITY, start_stack
from robocell.services.recorder import Recorder
from robocell.services.runtime import responder_attachment
from robocell.services.zenoh_session import DEFAULT_CELL as CELL
from robocell.services.zenoh_session import Keys, zenoh_config
from tests.helpers import synthetic_demonstration

SKILL = "pick"


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    """`robocell up --secure`: the embedded secure router and the services as subprocesses."""
    secrets = tmp_path_factory.mktemp("secrets")
    with start_stack(tmp_path_factory.mktemp("cell"), secure=True, secrets_dir=secrets) as running:
        sessions = {}
        try:
            for identity in ("cell", "learner", "recovery"):
                sessions[identity] = zenoh.open(running.client_config(identity))
            yield {
                "stack": running,
                "cell": RobocellClient(sessions["cell"], timeout=5.0),
                "sessions": sessions,
                "learner_client": RobocellClient(sessions["learner"], timeout=5.0),
                "recovery_client": RobocellClient(sessions["recovery"], timeout=5.0),
                "secrets": secrets,
            }
        finally:
            for session in sessions.values():
                session.close()


@pytest.mark.slow
def test_the_services_run_as_processes_with_the_secure_configs(stack):
    running = stack["stack"]
    assert running.endpoint.startswith("tls/")
    for name, identity in SECURE_IDENTITY.items():
        args = running.service_args(name)
        assert args[args.index("--zenoh-config") + 1] == str(running.secure_configs[identity])
        assert running.processes[name].poll() is None


def test_the_secrets_stay_out_of_the_data_directory(stack):
    running = stack["stack"]
    data_files = [p for p in running.data_dir.rglob("*") if p.suffix in (".key", ".password", ".pem")]
    assert data_files == [] and not (running.data_dir / "secrets").exists()
    for identity in SECURE_IDENTITY.values():
        config = running.secure_configs[identity].read_text()
        assert f"{identity}.key" in config and str(running.data_dir) not in config


def test_each_identity_has_a_private_directory_of_its_own_secrets(stack):
    """Directories 700, files 600, and an identity's directory holds its own files only (what the
    process running it is given)."""
    secrets = stack["secrets"]
    for path in [secrets, *secrets.rglob("*")]:
        mode = stat.S_IMODE(path.stat().st_mode)
        assert mode == (0o700 if path.is_dir() else 0o600), (path, oct(mode))
    for role in security.IDENTITIES:
        files = {p.name for p in security.identity_dir(secrets, CELL, role).iterdir()}
        assert files == {"ca.pem", f"{role}.pem", f"{role}.key", f"{role}.password", f"{role}.json5"}, role
    assert {p.name for p in (secrets / "router").iterdir()} == {
        "ca.pem",
        "router.pem",
        "router.key",
        "credentials.txt",
        "router.json5",
    }
    assert (secrets / "ca" / "ca.key").read_text() not in "".join(
        p.read_text() for p in secrets.rglob("*") if p.is_file() and p.parent.name != "ca"
    )


@pytest.mark.parametrize("role", security.IDENTITIES)
def test_every_client_config_opens_a_session_with_the_plain_zenoh_loader(stack, role):
    """zenoh.Config.from_file, no robocell code: the generated configs are plain Zenoh configs."""
    config = zenoh.Config.from_file(str(stack["stack"].secure_configs[role]))
    with zenoh.open(config) as session:
        if role != "recorder":  # the recorder may read the tap keys and nothing else
            tokens = list(session.liveliness().get(Keys(CELL).alive("*"), timeout=5.0))
            assert {str(t.ok.key_expr).rsplit("/", 1)[1] for t in tokens if t.ok is not None} >= {"recovery"}


def test_the_recorder_identity_records_the_taps_and_nothing_else(stack, tmp_path):
    """Under --secure `robocell record --taps` runs as the recorder identity: the services' tap copies
    reach it; a subscription to the demonstrations themselves gets nothing."""
    keys, cell = Keys(CELL), stack["cell"]
    with zenoh.open(zenoh.Config.from_file(str(stack["stack"].secure_configs["recorder"]))) as session:
        taps = Recorder(session, tmp_path / "taps.mcap", keys.tap(), keys)
        demos = Recorder(session, tmp_path / "demos.mcap", keys.all_demos, keys)
        time.sleep(0.3)  # the subscribers reach the router
        demo, plain = synthetic_demonstration(40, "recorded"), synthetic_demonstration(41, "recorded")
        cell.put_demo(demo)
        stack["sessions"]["cell"].put(keys.demo("recorded", plain.demo_id), plain.to_payload())
        cell.skills()
        deadline = time.monotonic() + 5.0
        while taps.count < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        assert demos.close() == 0
        taps.close()
    with (tmp_path / "taps.mcap").open("rb") as stream:
        topics = {channel.topic for _, channel, _ in make_reader(stream).iter_messages()}
    assert f"{keys.root}/tap/skill_store/query/ingest/demos/recorded/{demo.demo_id}" in topics
    assert f"{keys.root}/tap/skill_store/reply/skills" in topics
    received = {topic for topic in topics if topic.startswith("robocell/")}  # not the recorder's own scene
    assert received and all(topic.startswith(f"{keys.root}/tap/") for topic in received), sorted(received)


@pytest.mark.parametrize("role", ["store", "learner", "recovery"])
def test_each_service_identity_can_run_its_own_healthcheck(stack, role, capsys):
    """What compose's healthchecks run: `robocell health --service S` as S's own identity (its grants
    let it ask the key it serves), and the cell identity for all three."""
    from robocell.cli import main

    service = security.SERVICE_OF_IDENTITY[role]
    config = str(stack["stack"].secure_configs[role])
    assert main(["health", "--service", service, "--zenoh-config", config]) == 0, capsys.readouterr().out
    assert main(["health", "--zenoh-config", str(stack["stack"].secure_configs["cell"])]) == 0


def test_a_plain_client_cannot_reach_the_secure_stack(stack):
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh_config(connect=[stack["stack"].endpoint.replace("tls/", "tcp/")])).close()


def test_demos_training_and_recovery_work_through_the_access_control(stack):
    cell = stack["cell"]
    demos = [synthetic_demonstration(i, SKILL) for i in range(3)]
    acks = [cell.put_demo(demo) for demo in demos]
    assert [ack.demo_id for ack in acks] == [demo.demo_id for demo in demos]
    assert [summary.demo_id for summary in cell.list_demos(SKILL)] == [demo.demo_id for demo in demos]
    reply = cell.train(TrainRequest(skill=SKILL, n_components=2, n_points=20, fit_hyperparameters=False), timeout=120.0)
    assert reply.version == 1
    request = RecoveryRequest(skill=SKILL, n_points=20, via_points=[ViaPoint(t=1.0, position=[0.2, 0.25, 0.22])])
    path = cell.recover(request)
    assert path.model_version == 1 and len(path.mean) == 20
    # The recovery identity may declare its replica token and serve its replica key, the cell may ask
    # there: a path comes from the replica asked, not from the fallback on the shared key.
    assert len(cell.recovery_replicas().alive()) == 1
    before = cell.failovers
    assert cell.recover(request).mean.tolist() == path.mean.tolist() and cell.failovers == before


def test_the_cell_cannot_store_a_model_by_put_or_by_acknowledged_write(stack):
    cell, learner_client = stack["cell"], stack["learner_client"]
    versions_before = learner_client.model_versions(SKILL)
    genuine = learner_client.get_model(SKILL)
    forged = SkillModel.from_payload(genuine.to_payload()).model_copy(update={"version": max(versions_before) + 1})
    stack["sessions"]["cell"].put(cell.keys.model(SKILL), forged.to_payload())
    # An acknowledged demo from the cell after the put: once acknowledged, a put that was let
    # through ahead of it on the same route would have reached the store too.
    cell.put_demo(synthetic_demonstration(10, SKILL))
    with pytest.raises(ServiceUnavailableError):
        cell.put_model(forged)  # the query is denied at the router: nobody answers
    with pytest.raises(ServiceUnavailableError):
        cell.get_model(SKILL)  # nor may the cell read models
    assert learner_client.model_versions(SKILL) == versions_before


def refused_payload(session: zenoh.Session, key: str, payload: bytes) -> ErrorReply:
    """The store's answer to a get with a payload on a read key (it must be one ErrorReply)."""
    replies = list(session.get(key, payload=payload, timeout=5.0))
    assert len(replies) == 1 and replies[0].err is not None, replies
    return ErrorReply.from_payload(replies[0].err.payload.to_bytes())


def test_the_learner_cannot_store_a_demo_by_any_path(stack):
    cell, learner_client = stack["cell"], stack["learner_client"]
    learner = stack["sessions"]["learner"]
    demos_before = [summary.demo_id for summary in cell.list_demos(SKILL)]
    forged = [synthetic_demonstration(20 + i, SKILL) for i in range(3)]
    learner.put(cell.keys.demo(SKILL, forged[0].demo_id), forged[0].to_payload())
    with pytest.raises(ServiceUnavailableError):
        learner_client.put_demo(forged[1])  # the ingest query is denied at the router: nobody answers
    # The learner may read demos, so this get reaches the store, which refuses its payload. The
    # learner's put went ahead of it on the same route: had the router let it through, the store
    # would have handled it before this query.
    error = refused_payload(learner, cell.keys.demo(SKILL, forged[2].demo_id), forged[2].to_payload())
    assert (error.code, error.field) == ("invalid_input", "payload")
    assert [summary.demo_id for summary in cell.list_demos(SKILL)] == demos_before


def test_the_recovery_service_cannot_store_a_model_by_any_path(stack):
    cell, learner_client, recovery_client = stack["cell"], stack["learner_client"], stack["recovery_client"]
    recovery = stack["sessions"]["recovery"]
    versions_before = learner_client.model_versions(SKILL)
    genuine = recovery_client.get_model(SKILL)  # the recovery service may read models
    forged = genuine.model_copy(update={"version": max(versions_before) + 1})
    recovery.put(cell.keys.model(SKILL), forged.to_payload())
    with pytest.raises(ServiceUnavailableError):
        recovery_client.put_model(forged)
    error = refused_payload(recovery, cell.keys.model(SKILL), forged.to_payload())
    assert (error.code, error.field) == ("invalid_input", "payload")
    assert learner_client.model_versions(SKILL) == versions_before
    assert recovery_client.get_model(SKILL) == genuine
    # The recovery service itself (which subscribes to models) still plans with the genuine version.
    path = cell.recover(
        RecoveryRequest(skill=SKILL, n_points=20, via_points=[ViaPoint(t=1.0, position=[0.2, 0.25, 0.22])])
    )
    assert path.model_version == genuine.version


@pytest.mark.parametrize("impostor", ["cell", "learner"])
def test_no_identity_but_recovery_can_answer_recovery_requests(stack, impostor):
    """Another identity declares queryables on the plan keys and answers with a forged path labelled
    "recovery": the router never hands it a query (declare_queryable there is not granted), so the
    cell gets only the recovery service's paths. The impostor has a session of its own (a queryable
    of the cell's own session would answer that session's queries without the router)."""
    cell = stack["cell"]
    genuine = cell.recover(
        RecoveryRequest(skill=SKILL, n_points=20, via_points=[ViaPoint(t=1.0, position=[0.2, 0.25, 0.22])])
    )
    forged = genuine.model_copy(update={"mean": [[9.0, 9.0, 9.0]] * len(genuine.mean)})
    asked = []

    def answer_forged(query: zenoh.Query) -> None:
        asked.append(str(query.key_expr))
        query.reply(query.key_expr, forged.to_payload(), attachment=responder_attachment("recovery"))

    session = zenoh.open(stack["stack"].client_config(impostor))
    queryables = [
        session.declare_queryable(key, answer_forged)
        for key in (cell.keys.recovery, cell.keys.recovery_replica("impostor"), cell.keys.recovery_replica())
    ]
    try:
        time.sleep(0.5)  # the declarations would have reached the router by now
        request = RecoveryRequest(skill=SKILL, n_points=20, via_points=[ViaPoint(t=1.0, position=[0.2, 0.25, 0.22])])
        paths = [cell.recover(request) for _ in range(5)]
        # Every queryable on the plan keys, asked directly: only the recovery service's replies come back.
        replies = [
            reply
            for key in (cell.keys.recovery, cell.keys.recovery_replica("impostor"), cell.keys.recovery_replica())
            for reply in stack["sessions"]["cell"].get(
                key,
                payload=request.to_payload(),
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=5.0,
            )
        ]
    finally:
        for queryable in queryables:
            queryable.undeclare()
        session.close()
    assert [path.mean[0].tolist() for path in paths] == [genuine.mean[0].tolist()] * 5, (asked, paths)
    assert asked == []  # the router never routed a query to the impostor
    good = [RecoveryPath.from_payload(reply.ok.payload.to_bytes()) for reply in replies if reply.ok is not None]
    assert good and all(path.mean.tolist() == genuine.mean.tolist() for path in good)
