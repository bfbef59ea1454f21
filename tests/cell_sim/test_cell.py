"""The PyBullet cell in DIRECT mode: scenarios, nominal run, collision detection, recovery, faults.

One trained skill (five scripted demonstrations, trained and planned in-process by InProcessLink,
conftest.py) is shared by the tests.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from robocell.cell_sim.cell import SLOT_YAW_TOLERANCE, Cell, quarter_turn_error
from robocell.cell_sim.demonstrator import carry_path, demonstrate, recording_digest
from robocell.cell_sim.executor import WORKSPACE_BOUNDS, WORKSPACE_Z, _workspace_fault, path_fault, workspace_margins
from robocell.cell_sim.recovery import ViaPoints, between_via_points, obstacle_window, recover, safe_height
from robocell.cell_sim.run import nominal_run, via_factory
from robocell.cell_sim.scenario import (
    DEFAULT_OBJECT_YAWS,
    DEFAULT_OBJECTS,
    DEFAULT_SCENARIO_FILE,
    DEFAULT_SLOT_YAW,
    Obstacle,
    Scenario,
    generate_scenario,
    load_scenario,
    route_point,
    with_overrides,
)
from robocell.cell_sim.story import SKILL_DURATION, demonstration_message
from robocell.lfd.errors import InputError
from robocell.schemas import RecoveryPath, RecoveryRequest, TrainRequest
from robocell.schemas.errors import NotFoundError

DURATION = SKILL_DURATION


def test_the_in_process_link_answers_with_the_services_messages(link, demos):
    assert link.model.version == 1 and link.model.train_request.duration == DURATION
    assert link.model.demo_ids == [demonstration_message(d).demo_id for d in demos]
    path = link.recover(RecoveryRequest(skill="bin_picking", n_points=20, learned_path=True), timeout=1.0)
    assert isinstance(path, RecoveryPath) and path.model_version == 1 and len(path.times) == 20
    with pytest.raises(NotFoundError) as error:
        link.recover(RecoveryRequest(skill="bin_picking", model_version=2, learned_path=True), timeout=1.0)
    assert error.value.field == "model_version"
    with pytest.raises(NotFoundError):
        link.train(TrainRequest(skill="bin_picking", demo_ids=["nope", "neither"]))


@pytest.fixture()
def stopped(planner):
    """A cell with the default obstacle whose learned path has just been stopped by the collision."""
    cell = Cell(Scenario())
    nominal = nominal_run(cell, planner, "mpgpr", DURATION)
    yield cell, nominal
    cell.close()


# -- scenarios ------------------------------------------------------------------------------------------
def test_default_scenario_file_is_the_default_scenario():
    assert load_scenario(DEFAULT_SCENARIO_FILE) == Scenario()
    assert Scenario().obstacle.size == (0.35, 0.17, 0.27)


def test_scenario_round_trips_through_json(tmp_path):
    scenario = with_overrides(
        Scenario(), obstacle_position=(0.45, 0.02), obstacle_size=(0.3, 0.15, 0.25), obstacle_yaw=0.3
    )
    path = tmp_path / "s.json"
    path.write_text(json.dumps(scenario.to_dict()))
    assert load_scenario(path) == scenario
    assert load_scenario(path).obstacle == Obstacle((0.45, 0.02), (0.3, 0.15, 0.25), 0.3)


@pytest.mark.parametrize(
    "data, field",
    [
        ({"obstacle": {"position": [0.4, float("nan")]}}, "obstacle.position"),
        ({"obstacle": {"position": [0.4, 0.0], "size": [0.3, -0.1, 0.2]}}, "obstacle.size"),
        ({"obstacle": {"position": [0.4, 0.0], "colour": "red"}}, "obstacle.colour"),
        ({"objects": []}, "objects"),
        ({"objects": "oops"}, "objects"),
        ({"obstacles": "oops"}, "obstacles"),
        ({"cameras": "oops"}, "cameras"),
        ({"pick_index": 9}, "pick_index"),
        ({"pick_index": "first"}, "pick_index"),
        ({"pick_index": 1.5}, "pick_index"),
        ({"obstacle": {"position": [0.4, 0.0], "yaw": "north"}}, "obstacle.yaw"),
        ({"container": [0.3]}, "container"),
        ({"container": "12"}, "container"),  # a string is not walked as digits
        ({"object_yaws": [0.1, 0.2]}, "object_yaws"),
        ({"slot_yaw": "turned"}, "slot_yaw"),
        ({"wheels": 4}, "wheels"),
        # Millimetres, or off the table: refused at load, naming what is wrong, not at the grasp.
        ({"obstacle": {"position": [0.4, 0.0], "size": [350, 170, 270]}}, "obstacle.size"),
        ({"obstacle": {"position": [430, 53]}}, "obstacles[0].position"),
        ({"obstacle": {"position": [-0.5, 0.0]}}, "obstacles[0].position"),
        ({"obstacle": {"position": [0.40, -0.22], "size": [0.1, 0.1, 0.1]}}, "obstacles[0].position"),
        ({"objects": [[400, -220]]}, "objects[0]"),
        ({"container": [3.0, 0.28]}, "container"),
    ],
)
def test_bad_scenario_names_the_field(data, field):
    with pytest.raises(InputError) as info:
        Scenario.from_dict(data)
    assert info.value.field == field


def test_a_string_for_a_list_of_objects_is_refused_whole(tmp_path):
    path = tmp_path / "oops.json"
    path.write_text(json.dumps({"objects": "oops"}))
    with pytest.raises(InputError, match="^objects must be a list, got 'oops'$") as info:
        load_scenario(path)
    assert (info.value.field, info.value.value) == ("objects", "oops")


def test_a_scenario_file_without_yaws_still_loads(tmp_path):
    old = {"name": "old", "objects": [[0.4, -0.22], [0.37, -0.19], [0.43, -0.25]], "obstacle": None}
    path = tmp_path / "old.json"
    path.write_text(json.dumps(old))
    scenario = load_scenario(path)
    assert scenario.object_yaws == DEFAULT_OBJECT_YAWS[:3] and scenario.slot_yaw == DEFAULT_SLOT_YAW
    assert Scenario.from_dict(scenario.to_dict()) == scenario


def test_missing_scenario_file_is_a_clear_error(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        load_scenario(tmp_path / "nope.json")


@settings(max_examples=40, deadline=None)
@given(st.integers(min_value=0, max_value=2**31 - 1))
def test_generated_obstacles_block_the_route_and_leave_the_cell_free(seed):
    scenario = generate_scenario(seed)
    assert scenario == generate_scenario(seed)
    obstacle = scenario.obstacle
    route = np.array([route_point(f)[0] for f in np.linspace(0.0, 1.0, 101)])
    assert obstacle.contains_xy(route).any()
    assert not obstacle.contains_xy(np.array(DEFAULT_OBJECTS), margin=0.05).any()
    assert not obstacle.contains_xy(np.array([scenario.container]), margin=0.1).any()


# Mostly on the table (x -0.05..0.55, y -0.4..0.4), sometimes just off it, sometimes in millimetres.
x_coordinate = st.one_of(st.floats(0.1, 0.5), st.floats(0.1, 0.5), st.floats(-1.0, 1.0), st.floats(-1000.0, 1000.0))
y_coordinate = st.one_of(st.floats(-0.35, 0.35), st.floats(-0.35, 0.35), st.floats(-1.0, 1.0), st.floats(-400.0, 400.0))
point = st.tuples(x_coordinate, y_coordinate)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(point, min_size=1, max_size=3),
    point,
    st.lists(
        st.fixed_dictionaries(
            {
                "position": point,
                "size": st.tuples(*[st.one_of(st.floats(0.01, 0.5), st.floats(1.0, 400.0))] * 3),
            }
        ),
        max_size=2,
    ),
)
def test_a_generated_layout_loads_on_the_table_or_is_refused_by_field(objects, container, obstacles):
    data = {"objects": objects, "container": container, "obstacles": obstacles}
    try:
        scenario = Scenario.from_dict(data)
    except InputError as exc:
        assert exc.field and exc.field.split("[")[0].split(".")[0] in ("objects", "container", "obstacles", "obstacle")
        event("refused")
        return
    event("loaded")
    inside = [*scenario.objects, scenario.container, *(o.position for o in scenario.obstacles)]
    assert all(-0.05 <= x <= 0.55 and -0.4 <= y <= 0.4 for x, y in inside)
    assert all(max(o.size) <= 1.0 for o in scenario.obstacles)


# -- kinematics -----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def empty_cell():
    cell = Cell(Scenario().without_obstacle())
    yield cell
    cell.close()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.tuples(st.floats(-0.9, 0.9), st.floats(-0.9, 0.9), st.floats(-0.2, 1.0)))
def test_ik_never_leaves_the_joint_limits(empty_cell, target):
    start = empty_cell.joints()
    joints, residual = empty_cell.solve_ik(np.array(target), start)
    assert np.all(joints >= empty_cell.lower) and np.all(joints <= empty_cell.upper)
    assert np.array_equal(empty_cell.joints(), start), "solve_ik must leave the arm where it was"
    reached, _ = empty_cell.tool_pose_at(joints)
    empty_cell.set_joints(start)
    assert residual == pytest.approx(float(np.linalg.norm(reached - target)), abs=1e-9)


# -- demonstrations and the nominal run -----------------------------------------------------------------
def test_demonstrations_vary_and_place_their_objects(demos):
    assert len(demos) == 5
    assert all(d.placed for d in demos)
    durations = [d.times[-1] for d in demos]
    assert max(durations) - min(durations) > 0.5
    assert len({d.object_index for d in demos}) == 5
    assert len({round(float(d.positions[:, 2].max()), 3) for d in demos}) == 5


def test_demonstrations_take_each_object_square_and_turn_it_to_the_slot(demos):
    scenario = Scenario()
    for demo in demos:
        yaw = Rotation.from_quat(demo.orientations).as_euler("xyz")[:, 2]
        down = Rotation.from_quat(demo.orientations).apply([0.0, 0.0, 1.0])
        assert np.all(down[:, 2] < -0.999)  # the tool points down throughout
        # At the grasp the tool is square to the object as it lay (within what the neighbours pushed it).
        assert abs(quarter_turn_error(yaw[0], scenario.object_yaws[demo.object_index])) < np.radians(15)
        assert abs(yaw[-1] - scenario.slot_yaw) < np.radians(3)  # ... and lets it go at the slot's yaw
    assert np.ptp([Rotation.from_quat(d.orientations[0]).as_euler("xyz")[2] for d in demos]) > 0.3


def test_a_demonstrated_object_lies_in_the_slot_within_the_tolerance():
    scenario = Scenario().without_obstacle()
    with Cell(scenario) as cell:
        times, path = carry_path(scenario.objects[2], scenario.container, 8.0, lift=0.17, bulge=0.0, warp=0.0)
        demo = demonstrate(cell, times, path, 2, "one", release_yaw=scenario.slot_yaw)
        assert demo.placed and abs(cell.slot_yaw_error(2)) < SLOT_YAW_TOLERANCE


def test_learned_path_places_the_object_without_obstacle(planner):
    with Cell(Scenario().without_obstacle()) as cell:
        nominal = nominal_run(cell, planner, "mpgpr", DURATION)
        final_joints, final_orientation = cell.joints(), cell.tool_orientation()
    assert nominal.execution.status == "completed"
    assert not nominal.collided
    assert nominal.placed
    # The full pose: the arm ran the joint trajectory it received and turned the object into the slot.
    path = nominal.path
    assert path.joint_positions is not None and path.orientations is not None
    assert np.max(np.abs(final_joints - path.joint_positions[-1])) < 0.02
    angle = (Rotation.from_quat(final_orientation).inv() * Rotation.from_quat(path.orientations[-1])).magnitude()
    assert angle < np.radians(2)
    assert nominal.oriented and abs(nominal.yaw_error_rad) < SLOT_YAW_TOLERANCE


def test_learned_path_collides_with_default_obstacle_and_the_arm_stops(stopped):
    cell, nominal = stopped
    execution = nominal.execution
    assert execution.status == "anomaly"
    assert execution.collided and execution.contacts
    assert "obstacle" in execution.reason
    held_before = cell.object_position(cell.held)
    tool_before = cell.tool_position()
    cell.step(120)
    assert np.linalg.norm(cell.tool_position() - tool_before) < 2e-3
    assert np.linalg.norm(cell.object_position(cell.held) - held_before) < 2e-3
    # The stop is at the obstacle: the contact lies on it, within the learned path's obstacle window.
    window = obstacle_window(nominal.path.times, nominal.path.mean, cell.scenario.obstacle)
    assert window[0] <= execution.stop_time <= window[1]
    assert max(c["point"][2] for c in execution.contacts) <= cell.scenario.obstacle.height + 1e-3


def _recover(stopped, planner, method, via, **options):
    """recover() from the stopped nominal run, as the cell's story does, with ``via`` making the via-points."""
    cell, nominal = stopped
    path = nominal.path
    return recover(cell, planner, method, path.times, path.mean, nominal.execution, via, DURATION, **options)


@pytest.mark.parametrize("source", ["geometry", "corrective"])
def test_recovered_path_avoids_the_obstacle_and_places_the_object(stopped, planner, source):
    cell, nominal = stopped
    result = _recover(stopped, planner, "mpgpr", via_factory(source, cell, nominal, np.random.default_rng(1)))
    assert result.status == "recovered", result.reason
    assert not result.execution.collided
    assert result.placed and result.oriented, result.yaw_error_rad
    assert result.path.joint_positions is not None  # executed as the joint trajectory received
    assert 0.0 < result.execution.min_clearance < 0.2
    # The path passed its via-points (the first one is where the arm backed off to).
    reached = np.array([np.interp(result.via.times, result.path.times, result.path.mean[:, d]) for d in range(3)]).T
    assert np.max(np.linalg.norm(reached - result.via.positions, axis=1)) < 0.01
    assert np.all(result.via.positions[-5:, 2] >= safe_height(cell.scenario.obstacle) - 1e-6)


def test_gmr_without_via_points_collides_again(stopped, planner):
    cell, nominal = stopped
    result = _recover(stopped, planner, "gmr", via_factory("geometry", cell, nominal, np.random.default_rng(1)))
    assert result.status == "anomaly"
    assert result.execution.collided
    assert not result.placed


# -- faults: the arm stays stopped and the result says why ----------------------------------------------
def _assert_safe_stop(cell):
    held = cell.held
    tool_before = cell.tool_position()
    cell.step(120)
    assert held is not None and cell.held == held, "the object must stay in the gripper"
    assert np.linalg.norm(cell.tool_position() - tool_before) < 2e-3


def _fixed_via(times, positions):
    return lambda window, contact_z: ViaPoints(np.asarray(times, float), np.asarray(positions, float), "test")


def test_unreachable_via_point_keeps_the_arm_stopped(stopped, planner):
    cell = stopped[0]
    result = _recover(stopped, planner, "mpgpr", _fixed_via([5.0], [[0.62, 0.0, 0.50]]))
    assert result.status == "fault"
    assert result.fault.code == "unreachable_via_point"
    assert "t=5.00" in result.reason and "reach" in result.reason
    assert result.execution is None
    _assert_safe_stop(cell)


def test_path_leaving_the_workspace_is_refused(stopped, planner):
    cell = stopped[0]
    # Reachable by IK, but under the workspace floor: the planned path would scrape the table.
    result = _recover(stopped, planner, "mpgpr", _fixed_via([6.0], [[0.40, 0.10, WORKSPACE_Z[0] - 0.02]]))
    assert result.status == "fault"
    assert result.fault.code == "outside_workspace"
    assert "workspace" in result.reason and f"below z {WORKSPACE_Z[0]} m" in result.reason
    assert "between the via-points at t=" in result.reason and "from the straight line between them" in result.reason
    _assert_safe_stop(cell)


def test_a_path_that_sinks_between_its_via_points_is_told_with_them():
    times = np.linspace(0.0, 2.0, 21)
    path = np.column_stack([np.full(21, 0.4), np.zeros(21), 0.10 - 0.12 * np.sin(np.pi * times / 2.0)])
    fault = _workspace_fault(times, path)
    assert fault.code == "outside_workspace" and fault.time == pytest.approx(0.4)
    assert f"below z {WORKSPACE_Z[0]} m" in fault.message and "farthest past it by 50 mm at t=1.00 s" in fault.message
    margins = workspace_margins(path)
    assert margins.shape == (21, len(WORKSPACE_BOUNDS)) and margins[10, 2] == pytest.approx(-0.05)
    via = ViaPoints(np.array([0.0, 2.0]), path[[0, -1]], "geometry")
    told = between_via_points(fault, via)
    # the line between the via-points is at z 0.10; the first point outside is at 0.10 - 0.12 sin(0.2 pi), 0.0295 m
    expected = 120 * np.sin(0.2 * np.pi)
    assert f"{expected:.0f} mm from the straight line between them" in told.message
    assert told.message.startswith(fault.message) and (told.time, told.position) == (fault.time, fault.position)
    assert between_via_points(fault, ViaPoints(np.array([1.0]), path[[10]], "geometry")) is fault


def test_path_beyond_the_joint_speed_limits_is_refused(stopped, planner):
    # Positions only: the cell's IK of a path too fast for the joints (a joint trajectory comes time-scaled).
    cell, nominal = stopped
    t_back = 1.0  # recover backs off to about this time; a 25 cm jump 0.2 s later needs too fast joints
    back = np.interp(t_back, nominal.path.times, nominal.path.mean[:, 2])
    jump = [np.interp(t_back + 0.3, nominal.path.times, nominal.path.mean[:, d]) for d in range(3)]
    jump[2] = back + 0.25
    result = _recover(stopped, planner, "mpgpr", _fixed_via([t_back + 0.3], [jump]), pose="position")
    assert result.status == "fault"
    assert result.fault.code in ("joint_velocity_limit", "unreachable")
    _assert_safe_stop(cell)


@pytest.mark.parametrize(
    "point, code",
    [
        ((0.0, 0.0, 0.3), "outside_workspace"),  # inside the pedestal's column
        ((0.9, 0.0, 0.2), "outside_workspace"),  # beyond the reach radius
        ((0.4, 0.0, 2.0), "outside_workspace"),  # above the workspace
        ((0.55, 0.0, 0.62), "unreachable"),  # inside the box but not reachable pointing down
        ((0.4, 0.0, math.nan), "outside_workspace"),
    ],
)
def test_check_path_names_the_failed_check(empty_cell, point, code):
    times = np.linspace(0.0, 4.0, 5)
    positions = np.array([[0.4, -0.2, 0.1], [0.4, -0.1, 0.15], point, [0.35, 0.1, 0.15], [0.3, 0.28, 0.14]])
    fault = path_fault(empty_cell, times, positions)
    assert fault is not None and fault.code == code, fault
    if code != "outside_workspace" or not math.isnan(point[2]):
        assert fault.time == pytest.approx(2.0)


def test_check_path_accepts_the_learned_path(empty_cell, planner):
    path = planner("mpgpr", np.linspace(0.0, DURATION, 100), np.zeros(0), np.zeros((0, 3)))
    assert path_fault(empty_cell, path.times, path.mean) is None


@pytest.fixture()
def silent_recovery_service():
    """A real router and a real session that declares the recovery queryable but never answers."""
    import zenoh

    from robocell.services.client import RobocellClient
    from robocell.services.zenoh_session import Keys, free_tcp_port, loopback_endpoint, open_router, zenoh_config

    endpoint = loopback_endpoint(free_tcp_port())
    router = open_router(endpoint)
    service = zenoh.open(zenoh_config(connect=[endpoint]))
    cell_session = zenoh.open(zenoh_config(connect=[endpoint]))
    pending = []  # holding the queries unanswered keeps each get waiting until its timeout
    queryable = service.declare_queryable(Keys().recovery, pending.append)
    try:
        yield RobocellClient(cell_session), pending
    finally:
        queryable.undeclare()
        pending.clear()
        for session in (cell_session, service, router):
            session.close()


def test_recovery_service_that_does_not_answer_leaves_the_arm_stopped(stopped, silent_recovery_service):
    from robocell.cell_sim.story import ZenohLink, link_planner

    cell, nominal = stopped
    client, pending = silent_recovery_service
    planner = link_planner(ZenohLink(client), timeout=0.5)
    result = _recover(stopped, planner, "mpgpr", via_factory("geometry", cell, nominal, np.random.default_rng(1)))
    assert pending, "the request must have reached the (silent) recovery service"
    assert result.status == "fault"
    assert result.fault.code == "recovery_timeout"
    assert "did not answer within 0.5 s" in result.reason
    assert result.path is None and result.execution is None
    _assert_safe_stop(cell)


# -- the benchmark --------------------------------------------------------------------------------------
@pytest.mark.slow
def test_bench_cell_on_an_unseen_scenario(link, demos):
    from robocell.bench.cell import run_bench, trained_cell
    from robocell.commands.bench_cell import format_table

    result = run_bench(1, seed_start=7777, methods=("mpgpr", "gmr"), trained=trained_cell(link, demos))
    table = format_table(result)
    assert "mpgpr" in table and "gmr" in table and "success" in table
    result = json.loads(json.dumps(result, default=float))  # what --json writes
    assert result["seeds"] == [7777]
    mpgpr, gmr = result["methods"]["mpgpr"], result["methods"]["gmr"]
    assert mpgpr["nominal_collided_rate"] == 1.0
    assert mpgpr["success_rate"] == 1.0 and mpgpr["min_clearance_m"] > 0.0
    assert gmr["success_rate"] == 0.0 and gmr["contact_rate"] == 1.0
    assert mpgpr["mean_deviation_away_m"] is not None
    # both methods learned from the same demos and were given the same via-points (along the demos' mean;
    # only the first, where each arm backed off to, is measured)
    assert result["recording"]["digest"] == recording_digest(demos)
    assert result["via_spread"]["scenarios_with_other_times"] == 0
    assert result["via_spread"]["max_m"] < 0.002
    assert "digest" in table and "largest spread between methods" in table


def test_bench_cell_rejects_unknown_methods():
    from robocell.cli import main

    with pytest.raises(SystemExit):  # argparse refuses an unknown choice
        main(["bench", "cell", "--via", "magic"])
    assert main(["bench", "cell", "--methods", "mpgpr,rrt"]) == 2
    assert main(["bench", "cell", "--seeds", "0"]) == 2


def test_no_answer_before_the_run_keeps_the_arm_at_the_grasp(silent_recovery_service):
    from robocell.cell_sim.story import ZenohLink, link_planner

    client, pending = silent_recovery_service
    with Cell(Scenario()) as cell:
        nominal = nominal_run(cell, link_planner(ZenohLink(client), timeout=0.3), "mpgpr", DURATION)
        assert pending
        assert nominal.execution is None and nominal.fault.code == "recovery_timeout"
        _assert_safe_stop(cell)
