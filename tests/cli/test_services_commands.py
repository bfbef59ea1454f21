"""The service CLI end to end: `robocell up` as a process, import, record, train, recover, serve, signals."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time

import psutil
import pytest
import zenoh
from mcap.reader import make_reader

from robocell.bench.answer_steps import SERVICE_STEPS
from robocell.cli import main
from robocell.commands.exits import EXIT_BAD_INPUT, EXIT_NOT_FOUND, EXIT_UNAVAILABLE
from robocell.data import RAIL_P01_DIR
from robocell.schemas import AnomalyEvent, RecoveryPath
from robocell.services.client import RobocellClient
from robocell.services.cpu_latency import cpu_latency_held
from robocell.services.importer import demonstrations_from_path
from robocell.services.zenoh_session import free_tcp_port, loopback_endpoint, zenoh_config
from tests.helpers import client_session, cpu_latency_exclusive, synthetic_demonstration

ROBOCELL = [sys.executable, "-m", "robocell.cli"]


def wait_alive(client: RobocellClient, names: set[str], timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while client.alive_services(timeout=0.5) != names:
        assert time.monotonic() < deadline, f"services alive: {client.alive_services()}"
        time.sleep(0.1)


def stop_process(process: subprocess.Popen, sig=signal.SIGINT, timeout: float = 20.0) -> int:
    process.send_signal(sig)
    try:
        return process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        raise


@pytest.mark.slow
def test_up_import_record_train_recover_and_ctrl_c(tmp_path, capsys):
    port = free_tcp_port()
    endpoint = loopback_endpoint(port)
    up = subprocess.Popen(
        [*ROBOCELL, "up", "--port", str(port), "--data-dir", str(tmp_path / "data")], stderr=subprocess.PIPE, text=True
    )
    recorder = None
    try:
        with client_session(endpoint) as session:
            client = RobocellClient(session)
            wait_alive(client, {"skill_store", "learner", "recovery"})
            children = psutil.Process(up.pid).children(recursive=True)
            assert len(children) == 3

            bag = tmp_path / "traffic.mcap"
            recorder = subprocess.Popen(
                [*ROBOCELL, "record", "--out", str(bag), "--connect", endpoint, "--duration", "60"],
                stderr=subprocess.PIPE,
                text=True,
            )
            assert "recording" in recorder.stderr.readline()
            time.sleep(0.5)  # the recorder's subscriber reaches the router

            connect = ["--connect", endpoint]
            assert main(["import", str(RAIL_P01_DIR / "reaching"), "--skill", "reaching", *connect]) == 0
            assert "imported 6 demonstrations of reaching" in capsys.readouterr().out
            streamed = tmp_path / "streamed"
            streamed.mkdir()
            for i in range(3):
                demo = synthetic_demonstration(i)
                (streamed / f"{demo.demo_id}.csv").write_text(
                    "t,x,y,z\n" + "\n".join(",".join(map(repr, [t, *p])) for t, p in zip(demo.times, demo.positions))
                )
            assert main(["import", str(streamed), "--skill", "pick", "--no-ack", *connect]) == 0
            client.publish_anomaly(
                AnomalyEvent(robot="arm1", skill="reaching", t=1.0, stamp_unix=time.time(), position=[0.5, -0.2, 0.4])
            )
            assert main(["train", "reaching", "--components", "3", *connect]) == 0
            assert "reaching version 1: 6 demos, K=3" in capsys.readouterr().out

            out_json, out_png = tmp_path / "path.json", tmp_path / "path.png"
            assert (
                main(
                    [
                        "recover",
                        "reaching",
                        "--via",
                        "1.0,0.5,-0.2,0.4",
                        "--via",
                        "2.0,0.5,-0.1,0.35",
                        "--json",
                        str(out_json),
                        "--plot",
                        str(out_png),
                        *connect,
                    ]
                )
                == 0
            )
            path = RecoveryPath.model_validate_json(out_json.read_text())
            assert (path.skill, path.model_version, len(path.times)) == ("reaching", 1, 100)
            assert out_png.stat().st_size > 10_000

            assert main(["recover", "no-such-skill", "--learned-path", *connect]) == EXIT_NOT_FOUND
            assert "unknown skill 'no-such-skill'" in capsys.readouterr().err
            assert main(["recover", "reaching", "--via", "99,0,0,0", *connect]) == EXIT_BAD_INPUT
            assert "outside the model's time range" in capsys.readouterr().err

            time.sleep(0.5)
            assert stop_process(recorder) == 0
            recorder = None
            with bag.open("rb") as stream:
                reader = make_reader(stream, validate_crcs=True)
                messages = [
                    (schema.name if schema else None, channel.topic, message)
                    for schema, channel, message in reader.iter_messages()
                ]
            topics = {topic: name for name, topic, _m in messages}
            assert topics["robocell/cell1/skills/reaching/model"] == "robocell.SkillModel"
            assert topics["robocell/cell1/anomalies/arm1"] == "robocell.AnomalyEvent"
            demo_channels = {t for t, n in topics.items() if n == "robocell.Demonstration"}
            assert {f"robocell/cell1/demos/pick/d000{i}" for i in range(3)} <= demo_channels  # the plain puts
            # the acknowledged imports were queries: the store's tap copies hold them, and the conversation
            reaching = [d.demo_id for d in demonstrations_from_path(RAIL_P01_DIR / "reaching", "reaching")]
            assert {
                f"robocell/cell1/tap/skill_store/query/ingest/demos/reaching/{d}" for d in reaching
            } <= demo_channels
            assert topics["robocell/cell1/tap/learner/reply/learner/train"] == "robocell.TrainReply"
            assert topics["robocell/cell1/tap/recovery/error/recovery/plan"] == "robocell.ErrorReply"

            assert main(["import", str(bag), "--skill", "copied", *connect]) == 0
            copied = [s.demo_id for s in client.list_demos("copied")]
            assert sorted(copied) == sorted([*reaching, "d0000", "d0001", "d0002"])  # each demonstration once
            assert sorted(s.demo_id for s in client.list_demos("pick")) == ["d0000", "d0001", "d0002"]

            # `robocell up` restarts a service that dies, and it serves the latest model again.
            recovery = next(c for c in children if "recovery" in c.cmdline())
            recovery.kill()
            recovery.wait(10)
            deadline = time.monotonic() + 30
            while len(psutil.Process(up.pid).children()) < 3 or "recovery" not in client.alive_services(0.5):
                assert time.monotonic() < deadline, "recovery was not restarted"
                time.sleep(0.1)
            assert main(["recover", "reaching", "--via", "1.0,0.5,-0.2,0.4", *connect]) == 0
            assert "reaching v1 mpgpr" in capsys.readouterr().out
            children = psutil.Process(up.pid).children(recursive=True)
        assert stop_process(up) == 0
        assert not any(child.is_running() and child.status() != psutil.STATUS_ZOMBIE for child in children)
    finally:
        for process in (recorder, up):
            if process is not None and process.poll() is None:
                process.kill()
                process.wait()


def test_the_services_of_up_stop_when_up_is_killed(tmp_path):
    # SIGKILL sends the children nothing: they notice their parent is gone and stop instead of serving on
    # (beside the next `up`'s services, on the same data directory).
    port = free_tcp_port()
    up = subprocess.Popen(
        [*ROBOCELL, "up", "--port", str(port), "--data-dir", str(tmp_path)], stderr=subprocess.DEVNULL
    )
    try:
        with client_session(loopback_endpoint(port)) as session:
            wait_alive(RobocellClient(session), {"skill_store", "learner", "recovery"})
            children = psutil.Process(up.pid).children()
            assert len(children) == 3
            up.kill()
            up.wait()
        _gone, alive = psutil.wait_procs(children, timeout=15)
        assert alive == [], f"still running after up was killed: {[p.cmdline()[3:5] for p in alive]}"
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()


@contextlib.contextmanager
def serving(command: list[str], endpoint: str, names: set[str]):
    """``robocell serve ...`` as a process, yielded once ``names`` are alive; stopped by SIGTERM, cleanly."""
    with subprocess.Popen(command, stderr=subprocess.PIPE, text=True) as process:
        try:
            with client_session(endpoint) as session:
                wait_alive(RobocellClient(session), names)
            yield process
        finally:
            assert stop_process(process, signal.SIGTERM) == 0


def test_a_second_skill_store_on_the_same_data_directory_is_refused(tmp_path, router):
    _router, endpoint = router
    store = [*ROBOCELL, "serve", "skill_store", "--connect", endpoint, "--data-dir", str(tmp_path / "store")]
    with serving(store, endpoint, {"skill_store"}):
        second = subprocess.run(store, capture_output=True, text=True, timeout=60)
        assert second.returncode == EXIT_UNAVAILABLE
        assert "another skill store serves" in second.stderr and "--data-dir" in second.stderr
    with serving(store, endpoint, {"skill_store"}):  # released with the first store: one starts there again
        pass


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_serve_shuts_down_cleanly_on_signals(router, sig):
    _router, endpoint = router
    serve = subprocess.Popen([*ROBOCELL, "serve", "recovery", "--connect", endpoint], stderr=subprocess.PIPE, text=True)
    try:
        with client_session(endpoint) as session:
            client = RobocellClient(session)
            wait_alive(client, {"recovery"})
            assert stop_process(serve, sig) == 0
            assert "recovery stopped" in serve.stderr.read()
            assert client.alive_services(timeout=0.5) == set()
    finally:
        if serve.poll() is None:
            serve.kill()
            serve.wait()


def test_zenoh_config_file_option(tmp_path, router):
    _router, endpoint = router
    config = tmp_path / "client.json5"
    config.write_text(
        json.dumps(
            {"mode": "client", "connect": {"endpoints": [endpoint]}, "scouting": {"multicast": {"enabled": False}}}
        )
    )
    with subprocess.Popen(
        [*ROBOCELL, "serve", "skill_store", "--zenoh-config", str(config), "--data-dir", str(tmp_path / "store")],
        stderr=subprocess.PIPE,
        text=True,
    ) as serve:
        try:
            session = zenoh.open(zenoh_config(connect=[endpoint]))
            try:
                wait_alive(RobocellClient(session), {"skill_store"})
            finally:
                session.close()
        finally:
            assert stop_process(serve, signal.SIGTERM) == 0
    assert main(["serve", "skill_store", "--zenoh-config", str(tmp_path / "missing.json5")]) == EXIT_BAD_INPUT


@pytest.mark.slow
def test_bench_latency_and_load_print_and_write_their_figures(tmp_path, capsys):
    """Smoke test of the benchmarks on tiny runs (the figures themselves are never asserted)."""
    out = tmp_path / "latency.json"
    command = [
        "bench",
        "latency",
        "--requests",
        "20",
        "--clients",
        "1",
        "2",
        "--idle-requests",
        "3",
        "--idle-gap",
        "0.05",
        "--cpu-latency-us",
        "100",
    ]
    # it holds the system-wide limit: not while another test reads it; and a lower limit held throughout (where
    # the device is writable) holds for the rows without the benchmark's own, which it must say
    with cpu_latency_exclusive(), cpu_latency_held(50) as lower:
        assert main([*command, "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    # every phase again with the CPU wake-up latency limit (held where the device is writable), side by side
    held = figures["cpu_latency"]
    assert held["us"] == 100 and held["held"] == os.access("/dev/cpu_dma_latency", os.W_OK)
    for kind in ("empty_query", "empty_query_paced", "recovery", "recovery_json", "robocell_client"):
        assert set(held[kind]) == set(figures[kind]) == {"1", "2"}
    assert held["recovery"]["2"]["requests"] == 40 and held["robocell_client_idle"]["1"]["requests"] == 3
    assert set(held["targets"]) == set(figures["targets"])
    # The requests after an idle gap: one client only.
    assert set(figures["robocell_client_idle"]) == set(figures["empty_query_idle"]) == {"1"}
    idle, empty = figures["robocell_client_idle"]["1"], figures["empty_query_idle"]["1"]
    assert idle["requests"] == empty["requests"] == 3 and idle["errors"] == empty["errors"] == 0
    assert idle["server_plan_p50_ms"] > 0 and figures["idle_gap_s"] == 0.05
    for n in ("1", "2"):
        assert figures["recovery"][n]["requests"] == 20 * int(n) and figures["recovery"][n]["errors"] == 0
        assert figures["empty_query"][n]["errors"] == 0 and figures["recovery"][n]["server_plan_p50_ms"] > 0
        assert figures["empty_query_paced"][n]["requests"] == 20 * int(n)
        assert figures["recovery_json"][n]["errors"] == 0 and figures["robocell_client"][n]["errors"] == 0
    assert figures["budget_ms"]["reply_bytes_packed"] < figures["budget_ms"]["reply_bytes"]
    assert figures["budget_ms"]["plan_after_idle"] > 0 and figures["budget_ms"]["idle_before_plan_ms"] == 1.0
    cpu = figures["recovery"]["2"]["cpu_ms_per_answer"]
    assert {"recovery", "router", "clients"} <= set(cpu) and cpu["total"] == pytest.approx(sum(cpu.values()) / 2)
    printed = capsys.readouterr().out
    assert "RecoveryRequest" in printed and "RobocellClient, 0.05 s apart" in printed
    assert "plain get, packed, 100 us" in printed and "rows ending in '100 us'" in printed
    assert ("another process held a limit of 50 us throughout" in printed) == lower
    if lower:
        assert held["limit_before_us"] == 50
    out = tmp_path / "steps.json"
    assert main(["bench", "steps", "--requests", "10", "--json", str(out)]) == 0
    steps = json.loads(out.read_text())
    assert set(steps["service_ms"]) == set(SERVICE_STEPS) and set(steps["transport_ms"]) == {"empty", "json", "packed"}
    assert "step by step" in capsys.readouterr().out
    out = tmp_path / "load.json"
    assert main(["bench", "load", "--clients", "1", "--seconds", "0.5", "--json", str(out)]) == 0
    figures = json.loads(out.read_text())
    assert figures["errors"] == 0 and figures["requests"] > 0
    assert set(figures["rss_mb"]["after"]) == {"skill_store", "learner", "recovery"}


@pytest.mark.parametrize(("option", "value"), [("--idle-gap", "-1"), ("--idle-gap", "nan"), ("--idle-requests", "-2")])
def test_bench_latency_refuses_a_bad_idle_option_by_name_before_starting(option, value, capsys):
    assert main(["bench", "latency", option, value]) == 2
    error = capsys.readouterr().err
    assert option in error and value in error
