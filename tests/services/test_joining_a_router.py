"""`robocell up --connect`: the services join a router that is already running (as rmw_zenohd is for ROS 2
nodes) instead of starting one; a router port already taken and malformed endpoints are told by name."""

from __future__ import annotations

import socket
import time

import pytest

from robocell.cli import main
from robocell.commands.exits import EXIT_BAD_INPUT, EXIT_USAGE
from robocell.lfd.errors import InputError
from robocell.schemas.errors import ServiceUnavailableError
from robocell.services.client import RobocellClient
from robocell.services.launcher import launch_stack, start_stack
from robocell.services.zenoh_session import SERVICE_NAMES, free_tcp_port, loopback_endpoint, open_router, zenoh_config
from tests.helpers import client_session, synthetic_demonstration


@pytest.fixture()
def running_router():
    """A router of someone else's (the cell's rmw_zenohd), on a free loopback port: yields its endpoint."""
    endpoint = loopback_endpoint(free_tcp_port())
    router = open_router(endpoint)
    try:
        yield endpoint
    finally:
        router.close()


def test_the_services_join_a_running_router_and_leave_it_running(tmp_path, running_router):
    with start_stack(tmp_path, connect=running_router, processes=False) as stack:
        assert stack.endpoint == running_router
        with client_session(running_router) as session:
            client = RobocellClient(session, stack.cell)
            assert client.alive_services(timeout=2.0) == set(SERVICE_NAMES)
            demo = synthetic_demonstration(0)
            assert client.put_demo(demo).demo_id == demo.demo_id  # acknowledged through the joined router
            assert [d.demo_id for d in client.list_demos(demo.skill)] == [demo.demo_id]
    with client_session(running_router) as session:  # the router outlives the services that joined it
        assert RobocellClient(session).alive_services(timeout=0.5) == set()


def test_joining_is_for_the_open_bus_only(tmp_path, running_router):
    with pytest.raises(InputError) as err:
        launch_stack(tmp_path, connect=running_router, secure=True)
    assert err.value.field == "connect" and err.value.value == running_router
    assert main(["up", "--connect", running_router, "--secure", "--data-dir", str(tmp_path)]) == EXIT_USAGE


def test_a_router_port_already_taken_is_told_with_the_ways_out(tmp_path):
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        port = holder.getsockname()[1]
        with pytest.raises(ServiceUnavailableError) as err:
            launch_stack(tmp_path, port=port, processes=False)
    assert err.value.field == "listen" and err.value.value == [loopback_endpoint(port)]
    assert f"cannot start the router on tcp/127.0.0.1:{port}" in str(err.value)
    assert "--port" in str(err.value) and "--connect" in str(err.value)


@pytest.mark.parametrize("option", ["connect", "listen"])
@pytest.mark.parametrize("endpoint", ["garbage", "tcp127.0.0.1:7447", ""])
def test_an_endpoint_zenoh_cannot_read_is_refused_by_name(option, endpoint):
    good = loopback_endpoint(7447)
    with pytest.raises(InputError) as err:
        zenoh_config(**{option: [good, endpoint]})
    assert err.value.field == option and err.value.value == endpoint
    assert f"--{option} {endpoint!r} is not a Zenoh endpoint" in str(err.value)


def test_listen_opens_an_endpoint_and_keeps_the_default_router(running_router):
    # --listen without --connect dropped the default router (`robocell health --listen X` reported a healthy
    # cell unhealthy); and a client session with both would not listen at all. The session is a peer that
    # dials the router and accepts sessions on the listen endpoint.
    import argparse

    import zenoh

    from robocell.services.zenoh_session import config_from_args

    listen = loopback_endpoint(free_tcp_port())
    args = argparse.Namespace(zenoh_config=None, connect=[], listen=[listen])
    with zenoh.open(config_from_args(args, default_connect=running_router)) as session:
        session.declare_queryable("probe/listening", lambda query: query.reply(query.key_expr, "here"))
        answered = {}
        for name, endpoint in (("through the router", running_router), ("on the listen endpoint", listen)):
            with zenoh.open(zenoh_config(connect=[endpoint], mode="client")) as other:
                for _ in range(50):  # the queryable's declaration reaches the other session
                    replies = [r.ok.payload.to_string() for r in other.get("probe/listening", timeout=1.0) if r.ok]
                    if replies:
                        break
                    time.sleep(0.05)
                answered[name] = replies
    assert answered == {"through the router": ["here"], "on the listen endpoint": ["here"]}


def test_a_command_given_a_malformed_endpoint_says_so_without_a_traceback(capsys):
    assert main(["skills", "--connect", "garbage"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.startswith("robocell: error: --connect 'garbage' is not a Zenoh endpoint") and "Traceback" not in err


def test_a_router_with_no_service_behind_it_is_told_as_nothing_serving_not_as_a_timeout(running_router):
    import time

    with client_session(running_router) as session:
        client = RobocellClient(session, timeout=1.0)
        started = time.monotonic()
        with pytest.raises(ServiceUnavailableError) as err:
            client.skills()
        assert 0.8 < time.monotonic() - started < 5.0  # asked again until the timeout, never past it
    assert str(err.value).startswith("no skill_store serves robocell/cell1/skills (the queries of ")
    assert err.value.field == "service" and err.value.value == "skill_store"


def test_a_service_that_comes_up_within_the_timeout_answers_the_request_already_sent(running_router, tmp_path):
    # Every replica down, then one back (a supervisor restarts it in seconds): the caller waiting gets its answer.
    import threading
    import time

    from robocell.services.launcher import make_service

    with client_session(running_router) as session, client_session(running_router) as service_session:
        client = RobocellClient(session, timeout=10.0)
        outcome = {}
        asking = threading.Thread(target=lambda: outcome.setdefault("index", client.skills()))
        started = time.monotonic()
        asking.start()
        time.sleep(1.0)
        store = make_service("skill_store", service_session, "cell1", tmp_path / "store").start()
        try:
            asking.join(timeout=15.0)
        finally:
            store.close()
        assert outcome["index"].skills == [] and 1.0 < time.monotonic() - started < 10.0


def test_a_recovery_whose_store_is_down_answers_at_once_not_at_the_callers_timeout(running_router, tmp_path):
    # The service's own client to the store does not wait for it: the requester hears why at once (before,
    # it waited out its timeout while the recovery service asked the store again and again).
    import time

    from robocell.schemas import RecoveryRequest
    from robocell.schemas.errors import ServiceError
    from robocell.services.launcher import make_service

    with client_session(running_router) as session, client_session(running_router) as service_session:
        recovery = make_service("recovery", service_session, "cell1").start()
        try:
            client = RobocellClient(session, timeout=4.0)
            client.wait_for_services(("recovery",), timeout=10.0)
            started = time.monotonic()
            with pytest.raises(ServiceError) as err:
                client.recover(RecoveryRequest(skill="pick", learned_path=True))
            assert time.monotonic() - started < 2.0
            assert err.value.code == "unavailable" and "no skill_store serves" in err.value.message
        finally:
            recovery.close()


def rmw_zenoh_like_session(endpoint: str):
    """A session as rmw_zenoh_cpp's default one: a peer that dials the local router, listens on a port of its
    own and finds other peers by the router's gossip only (no multicast)."""
    import zenoh

    config = zenoh_config(connect=[endpoint], listen=["tcp/127.0.0.1:0"], mode="peer")
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "true")
    return zenoh.open(config)


def test_ros_nodes_that_use_robocells_router_reach_each_other(running_router):
    # ROS 2 nodes on robocell's router instead of rmw_zenohd (docs/ros2.md): with the router's gossip off they
    # never met, so a talker's samples and a service's replies reached no other node.
    received, deadline = [], time.monotonic() + 10.0
    with rmw_zenoh_like_session(running_router) as talker, rmw_zenoh_like_session(running_router) as listener:
        listener.declare_subscriber("0/chatter/**", lambda sample: received.append(sample.payload.to_string()))
        listener.declare_queryable("0/add_two_ints/**", lambda query: query.reply(query.key_expr, "3"))
        while not list(talker.info.peers_zid()) and time.monotonic() < deadline:
            time.sleep(0.05)
        publisher = talker.declare_publisher("0/chatter/x")
        while not received and time.monotonic() < deadline:
            publisher.put("hello")
            time.sleep(0.05)
        replies = [r.ok.payload.to_string() for r in talker.get("0/add_two_ints/x", timeout=5.0) if r.ok is not None]
    assert received and set(received) == {"hello"}
    assert replies == ["3"]


def test_a_service_that_dies_while_working_on_a_query_is_asked_again_once_back(running_router):
    # A learner killed 6.5 s into a training came back 2 s later, but the client had stopped asking again
    # 5 s after it first asked: the CLI reported a training that a retry would have done. The wait for a key
    # nothing serves now starts when the query ended.
    import threading

    import zenoh

    from robocell.schemas import StoreAck

    key = "robocell/cell1/probe/work"
    ack = StoreAck(kind="demo", skill="pick", demo_id="d1").to_payload()
    held = []
    dying = zenoh.open(zenoh_config(connect=[running_router]))
    dying.declare_queryable(key, held.append)  # takes the query and never answers: it dies first
    threading.Timer(1.5, dying.close).start()

    def come_back():
        back = zenoh.open(zenoh_config(connect=[running_router]))
        back.declare_queryable(key, lambda query: query.reply(query.key_expr, ack))
        held.append(back)

    threading.Timer(2.0, come_back).start()
    try:
        with client_session(running_router) as session:
            client = RobocellClient(session, timeout=10.0, unserved_wait=1.0)
            time.sleep(0.3)  # the dying queryable's declaration reaches the client's router
            assert client.query_one(key, StoreAck, b"{}", service="probe").demo_id == "d1"
    finally:
        time.sleep(0.1)
        for item in held:
            if isinstance(item, zenoh.Session):
                item.close()
