"""The operator's commands against a real stack on loopback Zenoh: import without acknowledgement loses
nothing, one CSV file imports, skills and health report (also as JSON on stdout), exit codes differ by
kind of failure, progress stays off logs, every option explains itself."""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import pytest

from robocell.cli import build_parser, main
from robocell.commands.exits import EXIT_BAD_INPUT, EXIT_NOT_FOUND, EXIT_UNAVAILABLE, EXIT_USAGE
from robocell.data import RAIL_P01_DIR
from robocell.services.zenoh_session import free_tcp_port, loopback_endpoint, open_router
from tests.helpers import running_stack


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    """The three services in this process on a fresh router: yields (stack, client, connect options)."""
    with running_stack(tmp_path_factory.mktemp("cell"), processes=False) as (stack, client):
        yield stack, client, ["--connect", stack.endpoint]


def write_csv_demos(folder, count: int, n: int = 12):
    """``count`` small CSV demonstrations t,x,y,z in ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    t = np.linspace(0.0, 1.0, n)
    for i in range(count):
        rows = np.column_stack([t, 0.1 * t + 1e-3 * i, 0.2 * np.sin(t) + 1e-4 * i, 0.3 + 0 * t])
        np.savetxt(folder / f"demo{i:04d}.csv", rows, delimiter=",", header="t,x,y,z", comments="")
    return folder


@pytest.mark.slow
def imported_and_trained(folder, skill: str, connect: list[str]) -> None:
    """Three CSV demonstrations written to ``folder``, imported as ``skill`` and trained (no fit), by the CLI."""
    write_csv_demos(folder, 3)
    assert main(["import", str(folder), "--skill", skill, *connect]) == 0
    assert main(["train", skill, "--no-fit", *connect]) == 0


def test_import_without_ack_delivers_a_thousand_demonstrations(cell, tmp_path, capsys):
    _, client, connect = cell
    folder = write_csv_demos(tmp_path / "many", 1000)
    code = main(
        ["import", str(folder), "--skill", "bulk", "--no-ack", "--confirm-timeout", "300", "--json", "-", *connect]
    )
    out = capsys.readouterr()
    assert code == 0, out.err
    outcome = json.loads(out.out)  # stdout is exactly one JSON document
    assert outcome["sent"] == outcome["stored"] == 1000 and outcome["missing"] == []
    assert "all listed by the store" in out.err
    stored = {summary.demo_id for summary in client.list_demos("bulk")}
    assert stored == {f"demo{i:04d}" for i in range(1000)}


def test_import_takes_a_single_csv_file(cell, capsys):
    _, client, connect = cell
    csv_file = RAIL_P01_DIR / "pushing" / "p01_d01.csv"
    assert main(["import", str(csv_file), "--skill", "single", *connect]) == 0
    assert "imported 1 demonstration of single" in capsys.readouterr().out
    (summary,) = client.list_demos("single")
    assert summary.demo_id == "p01_d01"


def test_an_id_prefix_keeps_two_recordings_of_one_name_apart(cell, capsys):
    _, client, connect = cell
    csv_file = RAIL_P01_DIR / "pushing" / "p01_d01.csv"
    assert main(["import", str(csv_file), "--skill", "prefixed", *connect]) == 0
    assert main(["import", str(csv_file), "--skill", "prefixed", "--id-prefix", "day2-", *connect]) == 0
    assert {s.demo_id for s in client.list_demos("prefixed")} == {"p01_d01", "day2-p01_d01"}
    capsys.readouterr()
    assert main(["import", str(csv_file), "--skill", "prefixed", "--id-prefix", "bad/", *connect]) == 2
    assert "--id-prefix must be" in capsys.readouterr().err
    assert len(client.list_demos("prefixed")) == 2


def test_skills_lists_demo_counts_and_versions(cell, tmp_path, capsys):
    _, client, connect = cell
    imported_and_trained(tmp_path / "few", "listed", connect)
    capsys.readouterr()
    assert main(["skills", "--json", "-", *connect]) == 0
    out = capsys.readouterr()
    entries = {entry["skill"]: entry for entry in json.loads(out.out)["skills"]}
    listed = {key: entries["listed"][key] for key in ("demos", "versions", "latest_version")}
    assert listed == {"demos": 3, "versions": [1], "latest_version": 1}
    assert "listed" in out.err  # the table went to stderr while stdout carried JSON
    assert main(["skills", *connect]) == 0
    table = capsys.readouterr().out
    assert any(line.split()[:3] == ["listed", "3", "1"] for line in table.splitlines())


def test_health_is_zero_with_every_service_and_unavailable_without(cell, capsys):
    _, _, connect = cell
    assert main(["health", "--json", "-", *connect]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["healthy"] and set(report["services"]) == {"skill_store", "learner", "recovery"}
    assert all(check["alive"] and check["answers"] for check in report["services"].values())

    endpoint = loopback_endpoint(free_tcp_port())
    router = open_router(endpoint)  # a router, and no service behind it
    try:
        assert main(["health", "--timeout", "0.5", "--connect", endpoint]) == EXIT_UNAVAILABLE
    finally:
        router.close()
    out = capsys.readouterr().out
    assert "skill_store  not alive" in out and "UNHEALTHY" in out


def test_exit_codes_tell_usage_bad_input_not_found_and_unavailable(cell, tmp_path, capsys):
    _, _, connect = cell
    assert main(["recover", "no-such-skill", "--via", "1,0,0,0", *connect]) == EXIT_NOT_FOUND
    assert main(["import", str(tmp_path / "absent"), "--skill", "x", *connect]) == EXIT_NOT_FOUND
    assert main(["recover", "listed", "--via", "1,0,zero", *connect]) == EXIT_BAD_INPUT
    assert main(["bench", "cell", "--seeds", "0"]) == EXIT_USAGE
    assert main(["bench", "cell", "--pose", "sideways"]) == EXIT_USAGE
    assert main(["skills", "--json", str(tmp_path), *connect]) == EXIT_USAGE  # a folder where the file should go
    assert f"--json {str(tmp_path)!r} cannot be written: is a folder" in capsys.readouterr().err
    with pytest.raises(SystemExit) as usage:
        main(["skills", "--no-such-option"])
    assert usage.value.code == EXIT_USAGE
    nobody = loopback_endpoint(free_tcp_port())
    started = time.monotonic()
    assert main(["skills", "--connect", nobody, "--wait", "0.5"]) == EXIT_UNAVAILABLE
    assert time.monotonic() - started < 5.0  # --wait, not the default 10 s
    assert "within 0.5 s" in capsys.readouterr().err
    for command in (["skills"], ["health"], ["recover", "listed", "--via", "1,0,0,0"]):
        for bad in ("0", "-1", "nan"):
            assert main([*command, "--connect", nobody, "--wait", bad]) == EXIT_USAGE
            assert f"--wait must be a positive number of seconds, got {float(bad)}" in capsys.readouterr().err


def test_recover_names_the_via_option_a_refusal_is_about(cell, tmp_path, capsys):
    _, _, connect = cell
    imported_and_trained(tmp_path / "demos", "told", connect)
    capsys.readouterr()
    # refused by the recovery service: the skill is 3-D
    assert main(["recover", "told", "--via", "0.5,0.1", *connect]) == EXIT_BAD_INPUT
    told = "robocell: error: --via '0.5,0.1': via-points have 1 coordinates, skill 'told' has 3"
    assert told in capsys.readouterr().err
    # refused before asking: two via-points at one time
    assert main(["recover", "told", "--via", "0.5,0.1,0,0.3", "--via", "0.5,0.2,0,0.3", *connect]) == EXIT_BAD_INPUT
    told = "--via '0.5,0.2,0,0.3': RecoveryRequest: via_points[1] and via_points[0] are both at t = 0.5"
    assert told in capsys.readouterr().err
    assert main(["recover", "told", *connect]) == EXIT_USAGE
    assert (
        "give the via-points as --via T,X,Y,Z or --orientation T,QX,QY,QZ,QW (repeatable), or --learned-path"
        in capsys.readouterr().err
    )
    assert main(["recover", "told", "--learned-path", *connect]) == 0


def test_record_makes_the_folder_of_its_file_and_refuses_one_it_cannot_write(cell, tmp_path, capsys):
    _, _, connect = cell
    out = tmp_path / "new" / "folder" / "run.mcap"
    assert main(["record", "--out", str(out), "--duration", "0.2", *connect]) == 0
    assert out.stat().st_size > 0
    assert main(["record", "--out", str(tmp_path), "--duration", "0.2", *connect]) == EXIT_USAGE  # a folder
    assert f"--out {str(tmp_path)!r}: cannot write it" in capsys.readouterr().err


def test_import_points_out_a_demonstration_much_shorter_than_the_others(cell, tmp_path, capsys):
    _, _, connect = cell
    folder = write_csv_demos(tmp_path / "split", 3)
    np.savetxt(
        folder / "reset.csv", [[0.0, 0.4, 0.0, 0.3], [0.2, 0.0, 0.0, 0.3]], delimiter=",", header="t,x,y,z", comments=""
    )
    assert main(["import", str(folder), "--skill", "split", "--json", "-", *connect]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["short"] == [{"demo_id": "reset", "duration_s": 0.2, "samples": 2}]
    assert "note: 1 of 4 demonstrations last under a third of the median 1 s: reset (0.2 s, 2 samples)" in out.err


def test_progress_stays_off_logs(cell, tmp_path, capsys):
    _, _, connect = cell
    write_csv_demos(tmp_path / "logged", 3)
    assert main(["import", str(tmp_path / "logged"), "--skill", "logged", *connect]) == 0
    assert "\r" not in capsys.readouterr().err  # stderr is not a terminal here


def all_parsers(parser: argparse.ArgumentParser, prefix: str = "robocell"):
    yield prefix, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield from all_parsers(child, f"{prefix} {name}")


def test_every_option_and_argument_of_every_command_has_help_text():
    missing = [
        f"{name} {'/'.join(action.option_strings) or action.dest}"
        for name, parser in all_parsers(build_parser())
        for action in parser._actions
        if not action.help and not isinstance(action, (argparse._HelpAction, argparse._SubParsersAction))
    ]
    assert missing == []


def test_recover_plots_its_band_and_the_learned_path_beside_it(cell, tmp_path, capsys):
    _, _, connect = cell
    imported_and_trained(tmp_path / "demos", "plotted", connect)
    plot = tmp_path / "path.png"
    assert main(["recover", "plotted", "--via", "0.5,0.1,0.05,0.3", "--plot", str(plot), *connect]) == 0
    import matplotlib.image

    image = matplotlib.image.imread(plot)
    assert image.shape[0] > 400 and plot.stat().st_size > 20_000
    assert main(["recover", "plotted", "--via", "0.5,0.1,0.05,0.3", "--skill-cell", "cell1", *connect]) == 0
    assert "plotted v1 mpgpr" in capsys.readouterr().out
