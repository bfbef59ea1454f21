"""Bad input to the commands is refused before any cell is asked: an error naming the option or file and the
value, with the exit code of its kind (usage 2, not found 66, bad input 65), never a traceback."""

from __future__ import annotations

import json

import numpy as np
import pytest

from robocell.cli import main
from robocell.commands.exits import EXIT_BAD_INPUT, EXIT_NOT_FOUND, EXIT_USAGE
from robocell.schemas import Demonstration
from robocell.services.mcap_files import write_demo_mcap
from robocell.services.zenoh_session import free_tcp_port, loopback_endpoint


@pytest.fixture()
def nobody():
    """Session options for a router nobody runs: a refusal that came too late would fail fast, not hang."""
    return ["--connect", loopback_endpoint(free_tcp_port()), "--wait", "0.5"]


def test_import_refuses_a_skill_that_is_no_name(tmp_path, nobody, capsys):
    (tmp_path / "d.csv").write_text("t,x,y,z\n0,0,0,0\n1,0.1,0.2,0.3\n")
    for skill in ("bad skill/**", "", "-lead", "a" * 65, "ok\n"):
        assert main(["import", str(tmp_path), f"--skill={skill}", *nobody]) == EXIT_USAGE
        err = capsys.readouterr().err
        assert err.startswith("robocell: error: --skill must be") and repr(skill) in err


def test_the_ros2_bridge_refuses_a_skill_that_is_no_name(nobody, capsys):
    pytest.importorskip("zenoh_ros2_sdk")
    assert main(["ros2", "bridge", "--skill", "bad skill", *nobody[:2]]) == EXIT_USAGE  # it takes no --wait
    assert capsys.readouterr().err.startswith("robocell: error: --skill must be")


def test_import_of_a_corrupt_or_truncated_mcap_names_the_file(tmp_path, nobody, capsys):
    t = np.linspace(0.0, 1.0, 50)
    demo = Demonstration(skill="s", demo_id="d", times=t, positions=np.column_stack([t, t, t]), source="test")
    whole = tmp_path / "whole.mcap"
    with whole.open("wb") as stream:
        write_demo_mcap(stream, demo)
    data = whole.read_bytes()
    garbage, half, empty = tmp_path / "garbage.mcap", tmp_path / "half.mcap", tmp_path / "empty.mcap"
    garbage.write_bytes(b"garbage\n")
    half.write_bytes(data[: len(data) // 2])
    empty.write_bytes(b"")
    for path in (garbage, half, empty):
        assert main(["import", str(path), "--skill", "x", *nobody]) == EXIT_BAD_INPUT
        assert f"robocell: error: {path} is not a readable MCAP file" in capsys.readouterr().err


def test_import_of_a_missing_path_says_it_does_not_exist(tmp_path, nobody, capsys):
    missing = tmp_path / "nope" / "demos"
    assert main(["import", str(missing), "--skill", "x", *nobody]) == EXIT_NOT_FOUND
    assert capsys.readouterr().err == f"robocell: error: {missing} does not exist\n"
    other = tmp_path / "notes.txt"
    other.write_text("not a demonstration")
    assert main(["import", str(other), "--skill", "x", *nobody]) == EXIT_BAD_INPUT
    assert "is neither a CSV file, a directory of CSV files, an .mcap file nor a ROS bag" in capsys.readouterr().err


def test_import_of_a_file_whose_name_is_no_demo_id_says_to_rename_it(tmp_path, nobody, capsys):
    folder = tmp_path / "demos"
    folder.mkdir()
    (folder / "my demo.csv").write_text("t,x,y,z\n0,0,0,0\n1,0.1,0,0\n")
    assert main(["import", str(folder), "--skill", "x", *nobody]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "demo_id" in err and "'my demo'" in err and "rename the file" in err and "Traceback" not in err


def test_demo_refuses_a_scenario_list_given_as_a_string(tmp_path, capsys):
    scenario = tmp_path / "scenario.json"
    scenario.write_text(json.dumps({"objects": "oops"}))
    assert main(["demo", "--scenario", str(scenario), "--out", str(tmp_path / "out")]) == EXIT_BAD_INPUT
    assert capsys.readouterr().err == "robocell: error: objects must be a list, got 'oops'\n"


@pytest.mark.parametrize("option, value", [("--still", "-1"), ("--still", "0"), ("--pause", "nan"), ("--pause", "-2")])
def test_a_bag_split_option_that_is_not_positive_is_refused(tmp_path, nobody, option, value, capsys):
    assert main(["import", str(tmp_path), "--skill", "x", "--topic", "/p", option, value, *nobody]) == EXIT_USAGE
    assert f"{option} must be a positive number, got {float(value)}" in capsys.readouterr().err


@pytest.mark.parametrize("cell", ["bad/cell", "**", "*", "", "-x", "a b"])
@pytest.mark.parametrize("command", [["skills"], ["health"], ["serve", "recovery"], ["up"]])
def test_a_cell_that_is_no_name_is_refused_by_every_command(cell, command, tmp_path, nobody, capsys):
    # A cell id is one chunk of every key expression: '**' would serve (or ask) every cell's keys.
    options = nobody[:2] if command[0] != "up" else ["--data-dir", str(tmp_path)]
    assert main([*command, f"--cell={cell}", *options]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert err.startswith("robocell: error: --cell must be") and repr(cell) in err


@pytest.mark.parametrize(
    ("options", "fragment"),
    [
        (["--listen", "tcp/127.0.0.1:1"], "the secure router listens on tls/ endpoints only"),
        (["--cell", "router"], "--cell: the secrets layout keeps 'router' and 'ca' for itself"),
        (["--cell", "ca"], "--cell: the secrets layout keeps"),
        (["--cell", "c" * 56], "--cell: a secure cell id has at most 55 characters"),
        (["--port", "99999"], "--port must be in 1..65535, got 99999"),
        (["--recovery-replicas", "0"], "--recovery-replicas must be at least 1, got 0"),
    ],
)
def test_up_names_a_refused_option_before_starting_anything(options, fragment, tmp_path, capsys):
    assert main(["up", "--secure", "--data-dir", str(tmp_path), *options]) == EXIT_USAGE
    err = capsys.readouterr().err
    assert fragment in err and "starting router" not in err and not (tmp_path / "secrets").exists()


def test_up_joins_one_router_and_says_so_when_given_two(tmp_path, capsys):
    # The second --connect silently replaced the first.
    with pytest.raises(SystemExit) as exited:
        main(["up", "--connect", "tcp/127.0.0.1:1", "--connect", "tcp/127.0.0.1:2", "--data-dir", str(tmp_path)])
    assert exited.value.code == EXIT_USAGE
    assert "--connect joins one router; got a second ('tcp/127.0.0.1:2')" in capsys.readouterr().err


def test_an_output_that_cannot_be_written_is_refused_before_the_work(tmp_path, nobody, capsys):
    # A figure format matplotlib does not write, a file where a folder must go, a folder given as the file:
    # each refused by option at once (the demo would otherwise run for a minute, then fail to write).
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    cases = [
        (["recover", "reaching", "--via", "2,0.6,0,0.2", "--plot", str(tmp_path / "path.txt"), *nobody], "--plot"),
        (["demo", "--json", str(blocker / "report.json")], "--json"),
        (["skills", "--json", str(tmp_path), *nobody], "--json"),
    ]
    for argv, option in cases:
        assert main(argv) == EXIT_USAGE, argv
        err = capsys.readouterr().err
        assert err.startswith(f"robocell: error: {option} ") and "Traceback" not in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]  # nothing left behind


def test_demo_refuses_no_obstacle_beside_an_obstacle_override(capsys):
    assert main(["demo", "--no-obstacle", "--obstacle-xy", "0.4,0.05"]) == EXIT_USAGE
    assert "--no-obstacle runs without the obstacle that --obstacle-xy would change" in capsys.readouterr().err


@pytest.mark.parametrize("duration", ["-1", "0", "nan"])
def test_record_refuses_a_duration_that_is_not_positive(duration, tmp_path, nobody, capsys):
    assert main(["record", "--out", str(tmp_path / "r.mcap"), f"--duration={duration}", *nobody]) == EXIT_USAGE
    assert "--duration must be a positive number of seconds" in capsys.readouterr().err


def test_the_demo_report_says_why_a_run_did_not_go(capsys):
    # The obstacle-free run and the learned path refused before they ran (as when the learned path cannot
    # be reached): the console says why, not "stopped at t = None s by None".
    from robocell.commands.demo import print_report

    fault = {"code": "recovery_error", "message": "unreachable: cannot reach pose 1", "time": None, "position": None}
    report = {
        "method": "mpgpr",
        "via_source": "corrective",
        "via_source_note": "a corrective demonstration",
        "detect": "contact",
        "link": "in-process",
        "scenario": {"obstacles": [{"position": [0.43, 0.05]}]},
        "demonstrations": [{"name": f"demo{i}", "duration_s": 9.0, "placed": i != 2} for i in range(3)],
        "obstacle_free": {"collided": False, "placed": False, "max_tracking_error_m": None, "fault": fault},
        "nominal": {"status": None, "stop_time_s": None, "collided": False, "fault": fault},
        "recovered": {"status": None},
        "perception": None,
        "steps_s": {"train": 1.0},
        "outputs": {"mcap": "run.mcap", "mcap_messages": 10, "figure": None, "stack": None},
        "wall_time_s": 2.0,
    }
    print_report(report)
    out = capsys.readouterr().out
    assert "all placed: False (not placed: demo2)" in out
    assert (
        "without obstacle: placed False, contact False, max tracking error 0.0 mm; recovery_error: unreachable" in out
    )
    assert "with obstacle, learned path: not run; recovery_error: unreachable: cannot reach pose 1" in out
    assert "None s" not in out
