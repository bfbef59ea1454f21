"""Recovery planned on what the cameras see: pre-contact stops, going around a tall obstacle, a route the
obstacle does not block, refusals (no way past, unseen regions), and paths slowed to the joint limits."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from robocell.cell_sim.camera import Camera
from robocell.cell_sim.cell import ARM_VELOCITY, Cell
from robocell.cell_sim.executor import fit_to_joint_limits
from robocell.cell_sim.perception import estimate_errors
from robocell.cell_sim.recovery import safe_height
from robocell.cell_sim.run import Sensing, precontact_stop, run_scenario
from robocell.cell_sim.scenario import Obstacle, Scenario
from robocell.cell_sim.story import SKILL_DURATION
from robocell.lfd.errors import InputError

TALL_THIN = Obstacle((0.43, 0.05), (0.07, 0.06, 0.50), 0.2)  # too tall to pass over, thin enough to pass by


def with_obstacles(*obstacles, **changes) -> Scenario:
    return dataclasses.replace(Scenario(), obstacles=tuple(obstacles), **changes)


def test_precontact_stops_before_a_tall_obstacle_and_goes_around_it(planner):
    scenario = with_obstacles(TALL_THIN)
    result = run_scenario(scenario, planner, "mpgpr", SKILL_DURATION, via_source="perception", detect="precontact")
    nominal, recovery = result.nominal.execution, result.recovery
    assert nominal.status == "anomaly" and nominal.detected_by == "precontact", nominal.reason
    assert not nominal.collided and nominal.contacts == []
    assert "pre-contact" in nominal.reason and nominal.min_clearance > 0.02
    assert len(result.sensing.looks) >= 2, "the cell looks again while the path runs"
    # Over the top is out of the arm's reach, so the via-points pass beside the estimated footprint.
    assert safe_height(result.nominal.perception.estimates) > 0.5
    assert recovery.status == "recovered" and recovery.route == "around_inside", recovery.reason
    assert not recovery.execution.collided and recovery.placed
    (error,) = estimate_errors(result.nominal.perception.estimates, [TALL_THIN])["matched"]
    assert error["height_mm"] < 5 and error["length_mm"] < 15 and error["width_mm"] < 15


def test_an_obstacle_off_the_route_lets_the_learned_path_place_the_object(planner):
    """Pre-contact mode on a generated non-blocking scenario that stopped before the parts a grasp nudges
    were told from obstacles: the grasp moves the neighbouring parts by up to a centimetre, and the next
    look saw their shifted edges under the path's first second."""
    from robocell.cell_sim.scenario import generate_scenario
    from robocell.cell_sim.story import Story
    from robocell.commands.demo import story_succeeded

    scenario = generate_scenario(1014, "non_blocking")
    result = run_scenario(scenario, planner, "mpgpr", SKILL_DURATION, via_source="perception", detect="precontact")
    execution = result.nominal.execution
    assert execution.status == "completed" and execution.detected_by is None, execution.reason
    assert len(result.sensing.looks) >= 5, "it looked again while the path ran"
    assert not result.nominal.collided and result.nominal.placed and result.recovery is None
    assert all(len(look.estimates) == 1 for look in result.sensing.looks), "seen, and judged not in the way"
    # The report robocell demo prints for such a run, and its exit rule: 0.
    story = Story(scenario, "mpgpr", "perception", "in-process", "precontact", nominal=result.nominal)
    story.sensing = result.sensing
    report = story.summary()
    assert report["nominal"]["placed"] is True and report["nominal"]["collided"] is False
    assert report["nominal"]["detected_by"] is None and report["recovered"]["status"] is None
    assert story_succeeded(report)


def test_no_way_past_stops_cleanly_with_the_reason(planner):
    wall = Obstacle((0.40, 0.06), (0.55, 0.10, 0.55), 0.05)  # too tall to pass over, too long to pass by
    result = run_scenario(with_obstacles(wall), planner, "mpgpr", SKILL_DURATION, via_source="perception")
    recovery = result.recovery
    assert recovery.status == "fault" and recovery.fault.code == "no_way_past", recovery.reason
    for way in ("over:", "around_inside:", "around_outside:"):
        assert way in recovery.reason
    assert recovery.path is None and recovery.execution is None


def test_the_arm_does_not_start_into_what_no_camera_sees():
    # A narrow camera that sees the picking area only: the route beyond it is unseen.
    narrow = Camera(position=(0.40, -0.22, 0.9), target=(0.40, -0.22, 0.0), fov_deg=20.0, width=64, height=48)
    scenario = with_obstacles(cameras=(narrow,))
    sensing = Sensing(scenario, np.random.default_rng(0))
    with Cell(scenario) as cell:
        perception = sensing.look(cell)
    times = np.linspace(0.0, 4.0, 41)
    path = np.column_stack([np.full(41, 0.40), np.linspace(-0.22, 0.25, 41), np.full(41, 0.15)])
    stop, reason = precontact_stop(perception, times, path, 0.0)
    assert "no camera sees" in reason and 0.0 <= stop < 2.0


def test_precontact_needs_cameras(planner):
    from robocell.cell_sim.run import nominal_run

    with Cell(Scenario()) as cell, pytest.raises(InputError) as info:
        nominal_run(cell, planner, "mpgpr", SKILL_DURATION, detect="precontact")
    assert info.value.field == "detect"


def test_a_path_too_fast_for_the_joints_is_slowed_not_refused():
    with Cell(Scenario().without_obstacle()) as cell:
        times = np.linspace(0.0, 0.6, 40)  # 40 cm across the table in 0.6 s
        path = np.column_stack([np.full(40, 0.40), np.linspace(-0.20, 0.20, 40), np.full(40, 0.15)])
        stretched, fault = fit_to_joint_limits(cell, times, path)
        assert fault is None
        assert stretched[-1] > 1.5 * times[-1]
        assert np.all(np.diff(stretched) >= np.diff(times) - 1e-12), "no segment gets faster"
        # The joints at the checked samples now move within their limits (finite differences).
        joints, q = [], cell.joints()
        for p in path:
            q, _ = cell.solve_ik(p, q)
            joints.append(q)
        speed = np.abs(np.diff(joints, axis=0)) / np.diff(stretched)[:, None]
        assert np.all(speed <= 1.06 * np.asarray(ARM_VELOCITY))
        # A slow path keeps its timing.
        slow, fault = fit_to_joint_limits(cell, times * 20, path)
        assert fault is None and np.array_equal(slow, times * 20)


def test_bench_cell_with_the_cameras_reports_the_estimates(link, demos):
    import json

    from robocell.bench.cell import run_bench, trained_cell
    from robocell.commands.bench_cell import format_table

    # Seed 1004 of the mix is a non-blocking scenario: the cheapest run that still looks with the cameras.
    result = run_bench(
        1,
        seed_start=1004,
        methods=("mpgpr",),
        via_source="perception",
        detect="precontact",
        kinds=("blocking", "rotated", "tall_thin", "multiple", "non_blocking"),
        trained=trained_cell(link, demos),
    )
    result = json.loads(json.dumps(result, default=float))
    mpgpr = result["methods"]["mpgpr"]
    assert result["runs"][0]["kind"] == "non_blocking" and mpgpr["success_rate"] == 1.0
    assert mpgpr["estimate_error_mm"]["height_mm"]["median"] < 5
    assert mpgpr["perception_ms"]["median"] > 0 and mpgpr["precontact_stop_rate"] == 0.0
    assert mpgpr["precontact_stop_rate_non_blocking"] == 0.0 and mpgpr["median_stretched_duration_s"] is None
    assert "frame ms" in format_table(result) and "false stop" in format_table(result)


def test_bench_cell_rejects_unknown_kinds():
    from robocell.cli import main

    assert main(["bench", "cell", "--kinds", "blocking,floating"]) == 2


def test_importing_a_run_log_leaves_the_corrective_demonstration_out_unless_asked(tmp_path, demos):
    from robocell.cell_sim.runlog import TOPIC_CORRECTIVE, RunLog
    from robocell.cell_sim.story import demonstration_message
    from robocell.services.importer import demonstrations_from_path

    path = tmp_path / "run.mcap"
    log = RunLog(path)
    log.demonstration(demonstration_message(demos[0]))
    log.demonstration(
        demonstration_message(demos[1], source="scripted_corrective", role="corrective"), TOPIC_CORRECTIVE
    )
    log.close()
    ordinary = demonstrations_from_path(path, "copied")
    assert [d.metadata["role"] for d in ordinary] == ["demonstration"] and ordinary[0].skill == "copied"
    both = demonstrations_from_path(path, "copied", with_corrective=True)
    assert sorted(d.metadata["role"] for d in both) == ["corrective", "demonstration"]


def test_a_request_that_does_not_validate_is_a_fault_not_a_crash(planner):
    from robocell.cell_sim.recovery import ask_planner

    twice = np.array([[0.4, 0.0, 0.2], [0.4, 0.0, 0.25]])
    fault = ask_planner(planner, "mpgpr", np.linspace(0.0, 10.0, 20), np.array([1.0, 1.0]), twice)
    assert fault.code == "recovery_error" and "both at t" in fault.message
