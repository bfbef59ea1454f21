"""The three services over real Zenoh on loopback: import RAIL demos, train, recover, bad input, restarts."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robocell.lfd.skill import METHODS, learn_skill, plan
from robocell.lfd.viapoints import TIME_RANGE_TOLERANCE
from robocell.schemas import (
    Demonstration,
    ErrorReply,
    RecoveryPath,
    RecoveryRequest,
    SkillModel,
    StoreAck,
    TrainReply,
    TrainRequest,
    ViaPoint,
    limits,
)
from robocell.schemas.errors import ServiceError, ServiceUnavailableError
from robocell.services.client import RobocellClient
from robocell.services.convert import demo_of, skill_of
from robocell.services.learner import LearnerService
from robocell.services.training import train_model
from robocell.services.zenoh_session import zenoh_config
from tests.helpers import RAIL_SKILL, client_session, running_stack, synthetic_demonstration, trained_stack


def wait_until(predicate, timeout: float = 10.0, interval: float = 0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"condition not met within {timeout} s")


@pytest.fixture(scope="module")
def trained(tmp_path_factory, rail_demos):
    """In-process stack with the RAIL 'reaching' demos imported and trained once (default settings)."""
    with running_stack(tmp_path_factory.mktemp("cell"), processes=False) as (stack, client):
        for demo in rail_demos:
            assert client.put_demo(demo).kind == "demo"
        reply = client.train(TrainRequest(skill=RAIL_SKILL))
        yield stack, client, reply


def via_request(client, method="mpgpr", n_via=3, offset=0.02, **extra) -> tuple[RecoveryRequest, np.ndarray]:
    """Via-points on the default 100-point grid, displaced from the prior mean by ``offset`` m."""
    model = client.get_model(RAIL_SKILL)
    skill = skill_of(model)
    grid = np.linspace(*model.time_range, 100)
    index = np.linspace(10, 90, n_via).astype(int)
    prior = plan(skill, "gmr", grid).mean
    # A tight via-point covariance: the path must pass within a millimetre (the default 1e-6 m^2 is a
    # soft constraint where the demonstrations' own variance is of the same order).
    via = [ViaPoint(t=grid[i], position=prior[i] + offset, covariance=(np.eye(3) * 1e-9).tolist()) for i in index]
    return RecoveryRequest(skill=RAIL_SKILL, via_points=via, method=method, **extra), index


def raw_query(session: zenoh.Session, key: str, payload: bytes | None) -> list[tuple[bool, bytes]]:
    return [
        (r.ok is not None, (r.ok or r.err).payload.to_bytes()) for r in session.get(key, payload=payload, timeout=10)
    ]


# -- the main path ----------------------------------------------------------------------------------
def test_import_train_recover_equals_direct_lfd(trained, rail_demos):
    _stack, client, reply = trained
    assert reply.version == 1 and reply.demo_ids == [d.demo_id for d in rail_demos]
    assert sorted(s.demo_id for s in client.list_demos(RAIL_SKILL)) == reply.demo_ids
    direct_skill, _stats = learn_skill([demo_of(d) for d in rail_demos])
    model = client.get_model(RAIL_SKILL)
    np.testing.assert_allclose(model.lengthscales, direct_skill.prior.lengthscales, rtol=1e-6)
    for method in METHODS:
        request, index = via_request(client, method)
        path = client.recover(request)
        assert (path.method, path.model_version, len(path.times)) == (method, 1, 100)
        times, positions, covariances = request.via_arrays()
        direct = plan(direct_skill, method, np.linspace(*model.time_range, 100), times, positions, covariances)
        np.testing.assert_allclose(path.mean_array(), direct.mean, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(path.covariance_array(), direct.covariance, rtol=1e-6, atol=1e-12)
        # ...and the same numbers as lfd on the very model the service used, to the last bit of JSON.
        exact = plan(skill_of(model), method, path.times_array(), times, positions, covariances)
        np.testing.assert_array_equal(path.mean_array(), exact.mean)
        if method != "gmr":
            error = np.linalg.norm(path.mean_array()[index] - positions, axis=1)
            assert error.max() < 1e-3, (method, error)


def test_the_learner_trains_through_train_model_on_one_full_listing(trained):
    _stack, client, _reply = trained
    demos = [synthetic_demonstration(i, skill="one_path") for i in range(3)]
    for demo in demos:
        client.put_demo(demo)
    assert sorted(client.demos("one_path"), key=lambda d: d.demo_id) == demos  # whole messages, one query
    request = TrainRequest(skill="one_path", n_components=2, fit_hyperparameters=False, request_id="one-listing")
    reply = client.train(request)
    served = client.get_model("one_path")
    model, direct_reply = train_model(request, demos, version=1)
    timed = {"created_unix", "fit_statistics", "train_time_s"}  # when and how long: the rest must be equal
    assert served.model_dump(exclude=timed) == model.model_dump(exclude=timed)
    assert served.fit_statistics.keys() == model.fit_statistics.keys()
    assert reply.model_dump(exclude=timed) == direct_reply.model_dump(exclude=timed)
    assert reply.demo_ids == [d.demo_id for d in demos] and reply.version == 1


def test_recovery_with_query_times_covariances_and_pinned_version(trained):
    _stack, client, _reply = trained
    request, _ = via_request(client, n_via=2)
    cov = [np.eye(3) * 1e-4, np.eye(3) * 1e-6]
    via = [ViaPoint(t=v.t, position=v.position, covariance=c) for v, c in zip(request.via_points, cov)]
    request = RecoveryRequest(
        skill=RAIL_SKILL, query_times=[0.0, 1.0, 2.0], via_points=via, model_version=1, request_id="abc"
    )
    path = client.recover(request)
    assert path.times.tolist() == [0.0, 1.0, 2.0] and path.request_id == "abc"
    model = client.get_model(RAIL_SKILL, 1)
    assert path.via_time_tolerance_s == pytest.approx(TIME_RANGE_TOLERANCE * model.time_range[1])
    assert np.all(np.linalg.eigvalsh(path.covariance_array()) > -1e-12)


def _miss_at_the_end(client, t: float, target, last: int) -> float:
    """How far the path through one via-point (t, target) passes from it, at its first or last point (``last``
    0 or -1), which the grid must put at t."""
    request = RecoveryRequest(skill=RAIL_SKILL, via_points=[ViaPoint(t=t, position=target)], n_points=50)
    path = client.recover(request)
    assert path.times_array()[last] == t and path.times_array().size == 50
    return float(np.linalg.norm(path.mean_array()[last] - target))


def test_a_via_point_just_outside_the_time_range_is_on_the_path(trained):
    _stack, client, _reply = trained
    start, end = client.get_model(RAIL_SKILL).time_range
    learned = client.recover(RecoveryRequest(skill=RAIL_SKILL, learned_path=True, n_points=50))
    assert learned.times[0] == start and learned.times[-1] == end  # without via-points: the model's range
    late, early = end + 0.8 * TIME_RANGE_TOLERANCE * end, start - 0.5 * TIME_RANGE_TOLERANCE * end
    for t, edge, last in ((late, end, -1), (early, start, 0)):
        target = learned.mean_array()[last] + 0.02
        # as well passed as at the range's own end (where the demos' little spread leaves a few mm of the
        # 2 cm with the via-point's 1 mm standard deviation), not missed past the grid's end
        missed = _miss_at_the_end(client, t, target, last)
        assert missed < _miss_at_the_end(client, edge, target, last) + 2e-3 and missed < 6e-3


BAD_RECOVERY = [
    (b'{"skill": "reaching", "via_points": [', "malformed_json", "payload"),
    (b'{"schema_version": 3, "skill": "reaching"}', "schema_version", "schema_version"),
    (b'{"skill": "no-such-skill", "learned_path": true}', "not_found", "skill"),
    (b'{"skill": "reaching", "model_version": 42, "learned_path": true}', "not_found", "model_version"),
    (b'{"skill": "reaching"}', "invalid_via_point", "via_points"),
    (
        b'{"skill": "reaching", "via_points": [{"t": 1.0, "position": [0.5, NaN, 0.3]}]}',
        "invalid_input",
        "via_points[0].position[1]",
    ),
    (
        b'{"skill": "reaching", "via_points": [{"t": 99.0, "position": [0.5, 0.1, 0.3]}]}',
        "invalid_via_point",
        "via_points[0].t",
    ),
    (
        b'{"skill": "reaching", "via_points": [{"t": 1.0, "position": [0.5, 0.1]}]}',
        "invalid_via_point",
        "via_points[0].position",
    ),
    (
        json.dumps(
            {
                "skill": "reaching",
                "via_points": [{"t": 0.01 * i, "position": [0, 0, 0]} for i in range(limits.MAX_VIA_POINTS + 1)],
            }
        ).encode(),
        "invalid_input",
        "via_points",
    ),
    (b'{"skill": "reaching", "pad": "' + b"x" * (limits.MAX_REQUEST_BYTES + 10) + b'"}', "too_large", "payload"),
    (None, "malformed_json", "payload"),
]


@pytest.mark.parametrize("payload, code, field", BAD_RECOVERY)
def test_bad_recovery_requests_get_an_error_reply_and_the_service_keeps_serving(trained, payload, code, field):
    _stack, client, _reply = trained
    replies = raw_query(client.session, client.keys.recovery, payload)
    assert len(replies) == 1 and not replies[0][0]
    error = ErrorReply.from_payload(replies[0][1])
    assert (error.code, error.field) == (code, field), error
    assert error.message
    if field in ("skill", "model_version"):  # passed on from the store: its value as the request gave it
        assert error.value in ("'no-such-skill'", "42"), error
    request, _ = via_request(client)
    assert client.recover(request).model_version >= 1


def test_bad_store_and_learner_input(trained, rail_demos):
    _stack, client, _reply = trained
    stored = rail_demos[0]
    changed = Demonstration.from_data({**stored.model_dump(), "source": "overwrite attempt"})
    with pytest.raises(ServiceError) as caught:
        client.put_demo(changed)
    assert (caught.value.code, caught.value.field) == ("conflict", "demo_id")
    assert client.put_demo(stored).duplicate
    assert client.get_demo(RAIL_SKILL, stored.demo_id) == stored
    # A demonstration sent on another demo's key.
    replies = raw_query(client.session, client.keys.demo_ingest(RAIL_SKILL, "other"), stored.to_payload())
    assert ErrorReply.from_payload(replies[0][1]).field == "demo_id"
    assert (
        ErrorReply.from_payload(
            raw_query(client.session, client.keys.model_ingest("other"), client.get_model(RAIL_SKILL).to_payload())[0][
                1
            ]
        ).field
        == "skill"
    )
    # Writes go to the ingest keys only: a read key refuses a payload, an ingest key wants one.
    for key in (
        client.keys.demo(RAIL_SKILL, "written-on-the-read-key"),
        client.keys.demos(RAIL_SKILL),
        client.keys.model(RAIL_SKILL),
        client.keys.demo_ingest(RAIL_SKILL, "empty"),
        client.keys.model_ingest(RAIL_SKILL),
    ):
        payload = stored.to_payload() if "ingest" not in key else None
        replies = raw_query(client.session, key, payload)
        assert len(replies) == 1 and not replies[0][0], key
        error = ErrorReply.from_payload(replies[0][1])
        assert (error.code, error.field) == ("invalid_input", "payload"), error
    # Wildcards on an ingest key name no demonstration or model.
    for key in (client.keys.demo_ingest(RAIL_SKILL, "*"), client.keys.model_ingest("*")):
        error = ErrorReply.from_payload(raw_query(client.session, key, stored.to_payload())[0][1])
        assert (error.code, error.field) == ("invalid_input", "key"), error
    assert "written-on-the-read-key" not in {s.demo_id for s in client.list_demos(RAIL_SKILL)}
    with pytest.raises(ServiceError) as caught:
        client.get_demo(RAIL_SKILL, "missing")
    assert caught.value.code == "not_found"
    with pytest.raises(ServiceError) as caught:
        client.train(TrainRequest(skill="no-such-skill"))
    assert (caught.value.code, caught.value.field) == ("not_found", "skill")
    replies = raw_query(client.session, client.keys.train, b'{"skill": "reaching", "n_components": 0}')
    assert ErrorReply.from_payload(replies[0][1]).field == "n_components"
    replies = raw_query(client.session, client.keys.model(RAIL_SKILL) + "?version=abc", None)
    assert ErrorReply.from_payload(replies[0][1]).field == "version"
    for misspelt in ("?verison=1", "?bogus", "?version=1;full"):  # never answered with the latest version
        error = ErrorReply.from_payload(raw_query(client.session, client.keys.model(RAIL_SKILL) + misspelt, None)[0][1])
        assert (error.code, error.field) == ("invalid_input", "parameters"), error
    # A wildcard model query answers each skill's latest model: a version selector there is refused, not ignored.
    for selector in ("?version=1", "?versions"):
        error = ErrorReply.from_payload(raw_query(client.session, client.keys.model("*") + selector, None)[0][1])
        assert (error.code, error.field) == ("invalid_input", "parameters"), error
        assert f"takes no {selector[1:].split('=')[0]};" in error.message, error
    answered = raw_query(client.session, client.keys.model("*"), None)
    assert all(ok for ok, _ in answered) and RAIL_SKILL in {SkillModel.from_payload(p).skill for _, p in answered}
    # A model whose parameters build no skill is refused at the store, never stored for recovery to fail on.
    model = client.get_model(RAIL_SKILL)
    nxt = client.model_versions(RAIL_SKILL)[-1] + 1
    no_gmm = {k: v for k, v in model.parameters.items() if k != "gmm"}
    for parameters, field in ((no_gmm, "gmm"), ({**model.parameters, "gmm": "x"}, "parameters")):
        broken = model.model_copy(update={"version": nxt, "parameters": parameters}).to_payload()
        error = ErrorReply.from_payload(raw_query(client.session, client.keys.model_ingest(RAIL_SKILL), broken)[0][1])
        assert (error.code, error.field) == ("invalid_input", field), error
    assert client.model_versions(RAIL_SKILL)[-1] == nxt - 1
    replies = raw_query(client.session, client.keys.train, b'{"skill": "reaching", "demo_ids": ["a", "b", "a"]}')
    error = ErrorReply.from_payload(replies[0][1])
    assert (error.field, error.value) == ("demo_ids", "'a'"), error
    # Zenoh's own parameters (starting with "_", as _anyke) are not the caller's: the model is answered.
    ok, payload = raw_query(client.session, client.keys.model(RAIL_SKILL) + "?_anyke", None)[0]
    assert ok and SkillModel.from_payload(payload).skill == RAIL_SKILL
    assert client.model_versions(RAIL_SKILL)[0] == 1


junk = st.one_of(
    st.binary(max_size=300),
    st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
        lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
        max_leaves=15,
    ).map(lambda v: json.dumps(v).encode()),
    st.fixed_dictionaries(
        {
            "skill": st.sampled_from(["reaching", "x"]),
            "via_points": st.lists(
                st.fixed_dictionaries({"t": st.floats(), "position": st.lists(st.floats(), max_size=4)}), max_size=4
            ),
            "method": st.sampled_from(["mpgpr", "promp", "kmp", "gmr", "bad"]),
        }
    ).map(lambda v: json.dumps(v).encode()),
)


#: What a generated payload may be answered with on each target; None: a read key, which refuses any payload.
JUNK_REPLY = {
    "recovery": RecoveryPath,
    "demo": None,
    "model": None,
    "demo_ingest": StoreAck,
    "model_ingest": StoreAck,
    "train": TrainReply,
}


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(payload=junk, target=st.sampled_from(sorted(JUNK_REPLY)))
def test_generated_payloads_get_a_reply_and_leave_the_services_alive(trained, payload, target):
    _stack, client, _reply = trained
    keys = client.keys
    key = {
        "recovery": keys.recovery,
        "demo": keys.demo("fuzz", "d1"),
        "model": keys.model("fuzz"),
        "demo_ingest": keys.demo_ingest("fuzz", "d1"),
        "model_ingest": keys.model_ingest("fuzz"),
        "train": keys.train,
    }[target]
    replies = raw_query(client.session, key, payload)
    assert len(replies) == 1
    ok, data = replies[0]
    if ok:
        assert JUNK_REPLY[target] is not None, f"the read key {key} accepted a payload"
        JUNK_REPLY[target].from_payload(data)
    else:
        error = ErrorReply.from_payload(data)
        assert error.code != "internal_error", error


def test_services_alive_after_generated_input(trained):
    _stack, client, _reply = trained
    assert client.alive_services() == {"skill_store", "learner", "recovery"}
    request, _ = via_request(client)
    assert len(client.recover(request).times) == 100
    assert client.list_demos("fuzz") == []


# -- persistence and versions -------------------------------------------------------------------------
def test_restarted_store_finds_every_demo_and_model(tmp_path):
    demos = [synthetic_demonstration(i) for i in range(4)]
    with running_stack(tmp_path, processes=False) as (_stack, client):
        for demo in demos[:3]:
            client.put_demo(demo)
        client.put_demo(demos[3], ack=False)  # the streaming path
        wait_until(lambda: len(client.list_demos("pick")) == 4)
        first = client.train(TrainRequest(skill="pick", n_components=2, fit_hyperparameters=False))
        second = client.train(TrainRequest(skill="pick", n_components=3, fit_hyperparameters=False))
        models = {v: client.get_model("pick", v) for v in (1, 2)}
    assert (first.version, second.version) == (1, 2)
    with running_stack(tmp_path, processes=False) as (stack, client):
        assert stack.in_process["skill_store"][1].repository.report.quarantined == []
        assert [client.get_demo("pick", d.demo_id) for d in demos] == demos
        assert client.model_versions("pick") == [1, 2]
        assert client.get_model("pick") == models[2]
        assert client.get_model("pick", 1) == models[1]
        assert client.recover(RecoveryRequest(skill="pick", learned_path=True)).model_version == 2


def test_recovery_keeps_answering_with_its_version_while_an_announced_one_cannot_be_fetched(tmp_path):
    from robocell.services.launcher import make_service

    with trained_stack(tmp_path) as (stack, client):
        request = RecoveryRequest(skill="pick", learned_path=True)
        assert client.recover(request).model_version == 1
        session, store = stack.in_process["skill_store"]
        store.close()  # the store goes away; then a version 2 is announced
        announced = stack.in_process["recovery"][1].model_for("pick")[0].model_copy(update={"version": 2})
        client.session.put(client.keys.model("pick"), announced.to_payload(), encoding=zenoh.Encoding.APPLICATION_JSON)
        time.sleep(0.3)
        # The refresher cannot reach the store: requests go on with version 1 (never waiting for it).
        assert [client.recover(request).model_version for _ in range(3)] == [1, 1, 1]
        stack.in_process["skill_store"] = (
            session,
            make_service("skill_store", session, stack.cell, tmp_path / "store"),
        )
        stack.in_process["skill_store"][1].start()
        # The store is back (it never stored the announced version 2); a trained version 2 is taken up.
        trained = client.train(TrainRequest(skill="pick", n_components=3, fit_hyperparameters=False))
        assert trained.version == 2
        assert wait_until(lambda: client.recover(request).model_version == 2)


def test_recovery_finds_a_new_version_whose_announcement_was_lost(tmp_path, monkeypatch):
    # The learner stores a version, then dies before its announcement put: the recovery service asks the
    # store about its cached skills every MODEL_CHECK_EVERY_S, so it takes the version up all the same.
    from robocell.services import recovery

    monkeypatch.setattr(recovery, "MODEL_CHECK_EVERY_S", 0.3)
    with trained_stack(tmp_path) as (stack, client):
        request = RecoveryRequest(skill="pick", learned_path=True)
        assert client.recover(request).model_version == 1
        unannounced = client.get_model("pick").model_copy(update={"version": 2, "train_request": None})
        assert client.put_model(unannounced).version == 2  # acknowledged by the store; nothing put on skills/..
        assert wait_until(lambda: client.recover(request).model_version == 2, timeout=5.0)


def test_recovery_follows_new_versions_and_learner_retrains_on_new_demos(tmp_path):
    with running_stack(tmp_path, processes=False) as (_stack, client):
        for i in range(3):
            client.put_demo(synthetic_demonstration(i))
        request = RecoveryRequest(skill="pick", via_points=[ViaPoint(t=1.0, position=[0.2, 0.1, 0.22])])
        client.train(TrainRequest(skill="pick", n_components=2, fit_hyperparameters=False))
        assert client.recover(request).model_version == 1
        client.train(TrainRequest(skill="pick", n_components=3, fit_hyperparameters=False))
        assert wait_until(lambda: client.recover(request).model_version == 2)
        assert client.recover(request.model_copy(update={"model_version": 1})).model_version == 1

        learner_session = zenoh.open(_stack.client_config())
        retrainer = LearnerService(learner_session, retrain_interval=0.2)
        retrainer.start()
        try:
            client.put_demo(synthetic_demonstration(3))
            newest = wait_until(lambda: (m := client.get_model("pick")).version == 3 and m, timeout=30)
            assert "d0003" in newest.demo_ids and newest.n_components == 3
        finally:
            retrainer.close()
            learner_session.close()


def test_client_reports_a_missing_service(router):
    _router, endpoint = router
    session = zenoh.open(zenoh_config(connect=[endpoint]))
    try:
        client = RobocellClient(session, timeout=0.5)
        with pytest.raises(ServiceUnavailableError) as caught:
            client.recover(RecoveryRequest(skill="pick", learned_path=True))
        assert caught.value.code == "unavailable"
    finally:
        session.close()


def test_a_service_that_does_not_answer_in_time_is_unavailable(router):
    """Zenoh ends a query whose queryable never replies with its own "Timeout" error reply: the client
    reports that as ServiceUnavailableError, not as an error the service sent."""
    _router, endpoint = router
    held = []
    with client_session(endpoint) as stuck, client_session(endpoint) as session:
        client = RobocellClient(session, timeout=0.3)
        queryables = [
            stuck.declare_queryable(key, held.append)  # keeps each query, never replies
            for key in (client.keys.recovery, client.keys.all_demos)
        ]
        try:
            # Until the router knows the queryables a get ends at once with no reply at all.
            for key in (client.keys.recovery, client.keys.demos("pick")):
                wait_until(lambda key=key: list(session.get(key, timeout=0.2)))
            for call in (
                lambda: client.recover(RecoveryRequest(skill="pick", learned_path=True)),
                lambda: client.list_demos("pick"),
            ):
                with pytest.raises(ServiceUnavailableError) as caught:
                    call()
                assert (caught.value.code, caught.value.field, caught.value.value) == ("unavailable", "timeout", 0.3)
        finally:
            for query in held:
                query.drop()
            for queryable in queryables:
                queryable.undeclare()


def test_the_periodic_model_check_is_not_put_off_by_announcements_of_another_skill(monkeypatch):
    # The check waited for 30 s without an announcement: a skill announced more often kept every other
    # cached skill from ever being asked about again. (The refresher alone, its store a stand-in that counts.)
    import threading
    import types

    from robocell.services import recovery
    from robocell.services.zenoh_session import Keys

    monkeypatch.setattr(recovery, "MODEL_CHECK_EVERY_S", 0.3)
    service = recovery.RecoveryService.__new__(recovery.RecoveryService)
    service.keys, service._lock, service._closing, service._stale = Keys("c"), threading.Lock(), False, set()
    service._refresh_wanted = threading.Condition(service._lock)
    service._latest = {"A": (types.SimpleNamespace(version=1), None), "B": (types.SimpleNamespace(version=1), None)}
    asked = []
    service.client = types.SimpleNamespace(model_versions=lambda skill: asked.append(skill) or [1])
    refresher = threading.Thread(target=service._refresh_announced, daemon=True)
    refresher.start()
    announcement = types.SimpleNamespace(kind=zenoh.SampleKind.PUT, key_expr=service.keys.model("A"))
    try:
        for _ in range(15):  # A announced every 0.1 s for 1.5 s: five check periods
            service._on_model_put(announcement)
            time.sleep(0.1)
    finally:
        with service._lock:
            service._closing = True
            service._refresh_wanted.notify_all()
        refresher.join(2.0)
    assert asked.count("B") >= 3, asked


def test_a_listing_no_store_answered_is_unavailable_not_an_empty_skill(tmp_path):
    # A store restarting answered no listing, which read as "no demonstrations": `robocell train` said
    # "unknown skill" (not_found, exit 66) during a store restart. An empty listing now asks liveliness.
    with trained_stack(tmp_path) as (stack, client):
        assert client.list_demos("never-taught") == [] and client.demos("never-taught") == []
        stack.in_process["skill_store"][1].close()
        for listing in (client.list_demos, client.demos):
            with pytest.raises(ServiceUnavailableError) as err:
                listing("pick")
            assert err.value.field == "service" and "none is alive" in err.value.message
        with pytest.raises(ServiceError) as trained:
            client.train(TrainRequest(skill="pick", n_components=2, fit_hyperparameters=False), timeout=5.0)
        assert trained.value.code == ServiceUnavailableError.code, trained.value
