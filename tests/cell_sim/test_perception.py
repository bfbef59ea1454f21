"""Perception in the PyBullet cell (DIRECT, TINY renderer): the camera model, the background model, the
box estimates scored against the scenario geometry, and bad input (blind cameras, empty depth, bad files)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robocell.cell_sim.camera import Camera, Frame, SensorNoise, depth_to_world, linear_depth, world_to_pixels
from robocell.cell_sim.cell import HOME_JOINTS, OBJECT_HALF, Cell
from robocell.cell_sim.perception import (
    estimate_errors,
    fit_box,
    learn_background,
    look,
    perceive,
    swept_conflict,
    unexpected_points,
    unseen_point,
)
from robocell.cell_sim.scenario import Obstacle, Scenario
from robocell.lfd.errors import InputError

SMALL = Camera(width=120, height=90)  # coarse, fast frames for the checks that need no accuracy


def scenario_with(*obstacles, **changes) -> Scenario:
    return dataclasses.replace(Scenario(), obstacles=tuple(obstacles), **changes)


@pytest.fixture(scope="module")
def background():
    """The default cameras' background of the empty workspace, with the default sensor noise."""
    scenario = Scenario()
    with Cell(scenario.without_obstacle()) as empty:
        return learn_background(empty, scenario.cameras, scenario.sensor, np.random.default_rng(0))


# -- the camera model -----------------------------------------------------------------------------------
def test_linear_depth_inverts_the_opengl_depth_buffer():
    near, far = 0.1, 3.0
    z = np.array([[0.1, 0.5, 1.234, 2.9]])
    buffer = (far / (far - near)) * (1.0 - near / z)  # OpenGL's non-linear depth of a distance z
    assert np.allclose(linear_depth(buffer, near, far), z)
    assert np.isnan(linear_depth(np.array([[1.0]]), near, far)).all()  # nothing hit: no depth


@settings(max_examples=30, deadline=None)
@given(
    st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(0.0, 0.5)),
    st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(0.8, 1.6)),
)
def test_world_points_project_back_to_their_pixel(offset, camera_position):
    camera = Camera(position=camera_position, target=(0.3, 0.0, 0.0), up=(1.0, 0.0, 0.0), width=64, height=48)
    depth = np.full((48, 64), 1.0) - 0.3 * np.linspace(0, 1, 64)[None, :]
    world = depth_to_world(depth, camera)
    uv, z = world_to_pixels(world.reshape(-1, 3), camera)
    rows, cols = np.divmod(np.arange(48 * 64), 64)
    assert np.array_equal(uv[:, 0], cols) and np.array_equal(uv[:, 1], rows)
    assert np.allclose(z, depth.reshape(-1))
    # The rotation is orthonormal and right-handed (x right, y down, z forward).
    rotation = camera.rotation()
    assert np.allclose(rotation.T @ rotation, np.eye(3)) and np.isclose(np.linalg.det(rotation), 1.0)


def test_a_known_box_comes_back_where_it_is():
    box = Obstacle((0.30, 0.05), (0.20, 0.10, 0.20), 0.0)
    scenario = scenario_with(box)
    with Cell(scenario) as cell:
        frame = cell.render(scenario.cameras[0])
    world = depth_to_world(frame.depth, frame.camera)
    seen = world[frame.body == cell.obstacle]
    top = seen[seen[:, 2] > box.height - 1e-3]
    assert len(top) > 300
    assert np.allclose(top[:, 2], box.height, atol=1e-3)
    assert box.contains_xy(seen[:, :2], margin=1e-3).all(), "every obstacle pixel lies on the box"
    pixel = 1.05 / scenario.cameras[0].focal_px  # ground spacing of the pixels on the box top
    for axis, (low, high) in enumerate(((0.20, 0.40), (0.0, 0.10))):
        assert low <= top[:, axis].min() <= low + pixel and high - pixel <= top[:, axis].max() <= high
    table = world[frame.body == cell.table]
    assert np.allclose(table[:, 2], 0.0, atol=1e-3)


# -- estimates against the scenario's geometry ----------------------------------------------------------
@pytest.mark.parametrize(
    "obstacles",
    [
        (Scenario().obstacle,),  # the paper's box, default pose
        (Obstacle((0.42, 0.02), (0.06, 0.05, 0.45), 0.7),),  # tall, thin, rotated
        (Obstacle((0.45, -0.05), (0.12, 0.10, 0.22), -0.4), Obstacle((0.30, 0.06), (0.16, 0.06, 0.15), 0.9)),
    ],
    ids=["default", "tall-thin", "two"],
)
def test_estimates_match_the_scenario_with_default_noise(background, obstacles):
    scenario = scenario_with(*obstacles)
    with Cell(scenario) as cell:
        perception = look(cell, background, np.random.default_rng(3))
    errors = estimate_errors(perception.estimates, list(obstacles))
    assert errors["missed"] == 0 and errors["spurious"] == 0, errors
    for error in errors["matched"]:
        assert error["centre_mm"] < 8 and error["height_mm"] < 5, error
        assert error["length_mm"] < 12 and error["width_mm"] < 12, error
        assert error["yaw_deg"] < 5, error


def test_the_arm_is_not_an_obstacle_and_a_moved_object_is_small(background):
    with Cell(Scenario().without_obstacle()) as cell:
        cell.set_joints(np.add(HOME_JOINTS, (0.9, 0.3, -0.2, 0.0, 0.0, 0.0)))  # a pose the background never saw
        assert look(cell, background, np.random.default_rng(4)).estimates == []
        cell.reset_object(0, (0.40, 0.0))  # an object where nothing stood is seen, as what it is
        (moved,) = look(cell, background, np.random.default_rng(4)).estimates
    assert np.hypot(*np.subtract(moved.position, (0.40, 0.0))) < 0.01 and abs(moved.height - 0.04) < 0.005


def test_parts_a_grasp_nudges_are_not_unexpected():
    """Grasping a part moves its neighbours by millimetres; their shifted edges are those parts, not
    obstacles (they stopped pre-contact runs the obstacle did not block). A part far from its place still
    is an obstacle (the test above)."""
    from robocell.cell_sim.run import pick

    quiet = SensorNoise(depth_noise_m=0.0005, dropout=0.0)  # little noise: the nudged edges stand out most
    scenario = dataclasses.replace(Scenario().without_obstacle(), sensor=quiet, pick_index=3)
    with Cell(scenario) as cell:
        background = learn_background(cell, scenario.cameras, quiet, np.random.default_rng(0))
        pick(cell, 3)
        cell.move_to(cell.tool_position() + (0.0, 0.0, 0.1), seconds=0.5)
        places = np.array(scenario.objects)
        nudged = max(np.hypot(*(cell.object_position(i)[:2] - places[i])) for i in range(len(places)) if i != 3)
        frame = cell.render(scenario.cameras[0], quiet, np.random.default_rng(1))
        held = [cell.robot, cell.objects[3]]
        parts = {body: xy for i, (body, xy) in enumerate(zip(cell.objects, scenario.objects)) if i != 3}
    assert nudged > 0.005, "the grasp nudged a neighbour (else this test shows nothing)"

    def in_picking_area(points):
        return np.max(np.abs(points[:, None, :2] - places[None]), axis=2).min(axis=1) < 0.05

    blind = unexpected_points(frame, background.depth[0], held, quiet)
    assert in_picking_area(blind).sum() >= 5, "without knowing the parts, their nudged edges are unexpected"
    known = unexpected_points(frame, background.depth[0], held, quiet, parts, 2 * OBJECT_HALF)
    assert not in_picking_area(known).any()


def test_fit_box_recovers_a_sampled_box():
    rng = np.random.default_rng(5)
    truth = Obstacle((0.4, 0.1), (0.3, 0.12, 0.2), 0.5)
    local = rng.uniform(-0.5, 0.5, (4000, 2)) * truth.size[:2]
    c, s = math.cos(truth.yaw), math.sin(truth.yaw)
    xy = local @ np.array([[c, s], [-s, c]]) + truth.position
    points = np.column_stack([xy, np.full(len(xy), truth.height)])
    box = fit_box(points)
    error = estimate_errors([box], [truth])["matched"][0]
    assert error["centre_mm"] < 2 and error["length_mm"] < 4 and error["width_mm"] < 4 and error["yaw_deg"] < 0.5


# -- what the cell can vouch for ------------------------------------------------------------------------
def test_points_outside_the_view_are_unseen(background):
    with Cell(Scenario()) as cell:
        perception = look(cell, background, np.random.default_rng(6))
    points = np.array([[0.40, 0.0, 0.2], [0.30, 0.25, 0.15], [2.0, 2.0, 0.2]])
    assert unseen_point(perception, points) == 2
    assert unseen_point(perception, points[:2]) is None


def test_swept_column_meets_points_above_the_load_only():
    points = np.array([[0.5, 0.0, 0.20]])
    times = np.array([0.0, 1.0, 2.0])
    low = np.array([[0.2, 0.0, 0.22], [0.5, 0.03, 0.22], [0.7, 0.0, 0.22]])  # passes 3 cm beside, load 5 cm deep
    assert swept_conflict(times, low, points, radius=0.05, drop=0.05) == 1
    assert swept_conflict(times, low + (0, 0, 0.1), points, radius=0.05, drop=0.05) is None
    assert swept_conflict(times, low + (0, 0.06, 0), points, radius=0.05, drop=0.05) is None


# -- bad input ------------------------------------------------------------------------------------------
def test_a_camera_that_sees_no_workspace_is_refused_naming_it():
    looking_up = Camera(name="skyward", position=(0.3, 0.0, 1.0), target=(0.3, 0.0, 2.0), width=64, height=48)
    scenario = scenario_with(cameras=(SMALL, looking_up))
    with Cell(scenario.without_obstacle()) as empty, pytest.raises(InputError) as info:
        learn_background(empty, scenario.cameras, None, np.random.default_rng(0))
    assert info.value.field == "cameras[1]" and "skyward" in str(info.value)


@pytest.mark.parametrize("fill", [np.nan, np.inf], ids=["nan", "inf"])
def test_an_empty_depth_image_is_refused(fill):
    with Cell(Scenario().without_obstacle()) as empty:
        background = learn_background(empty, (SMALL,), None, np.random.default_rng(0))
        frame = empty.render(SMALL)
    blank = Frame(SMALL, np.full_like(frame.depth, np.nan if np.isnan(fill) else 1.0) * fill, frame.body, frame.link)
    with pytest.raises(InputError) as info:
        perceive([blank], background, [])
    assert info.value.field == "depth" and "cannot see" in str(info.value)


@pytest.mark.parametrize(
    "data, field",
    [
        ({"obstacles": [{"position": [0.02, 0.0]}]}, "obstacles[0].position"),  # on the robot's pedestal
        ({"obstacle": {"position": [0.30, 0.30], "size": [0.1, 0.1, 0.1]}}, "obstacles[0].position"),  # container
        (
            {"obstacles": [{"position": [0.45, 0.0], "size": [0.1, 0.1, 0.1]}, {"position": [0.47, 0.02]}]},
            "obstacles[1].position",
        ),
        ({"obstacle": None, "obstacles": []}, "obstacles"),
        ({"obstacles": {"position": [0.4, 0.0]}}, "obstacles"),
        ({"obstacles": [None]}, "obstacles[0]"),
        ({"obstacles": [{"position": [0.45, 0.0], "size": [0.1, 0, 0.1]}]}, "obstacles[0].size"),
        ({"cameras": []}, "cameras"),
        ({"cameras": [{"width": 8}]}, "cameras[0].width"),
        ({"cameras": [{"position": [0.3, 0.0, 1.0], "target": [0.3, 0.0, 1.0]}]}, "cameras[0].target"),
        ({"cameras": [{"up": [0.0, 0.0, 1.0]}]}, "cameras[0].up"),
        ({"cameras": [{"fov_deg": "wide"}]}, "cameras[0].fov_deg"),
        ({"cameras": [{"lens": "zoom"}]}, "cameras[0].lens"),
        ({"sensor": {"dropout": 1.5}}, "sensor.dropout"),
        ({"sensor": {"depth_noise_m": float("nan")}}, "sensor.depth_noise_m"),
    ],
)
def test_bad_perception_scenario_names_the_field(data, field):
    with pytest.raises(InputError) as info:
        Scenario.from_dict(data)
    assert info.value.field == field, info.value


def test_scenario_with_cameras_and_obstacles_round_trips():
    scenario = scenario_with(
        Obstacle((0.45, -0.05), (0.12, 0.10, 0.22), -0.4),
        Obstacle((0.30, 0.06), (0.16, 0.06, 0.15), 0.9),
        cameras=(Camera(), Camera(name="side", position=(0.9, -0.5, 0.9), target=(0.35, 0.0, 0.1), up=(0, 0, 1))),
        sensor=SensorNoise(depth_noise_m=0.004, dropout=0.05),
    )
    assert Scenario.from_dict(scenario.to_dict()) == scenario
    # The one-obstacle format still loads, and null means none.
    assert Scenario.from_dict({"obstacle": None}).obstacles == ()
    one = Scenario.from_dict({"obstacle": {"position": [0.45, 0.02]}})
    assert one.obstacle.position == (0.45, 0.02) and len(one.obstacles) == 1
