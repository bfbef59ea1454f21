"""A scripted demonstrator standing in for kinesthetic teaching.

Each demonstration picks one of the objects, carries it along the arc about the robot base to the
container and drops it in, with human-like variability: its own duration, lift height, bulge of the path,
drop point and a warp of the timing. The gripper takes the object square to its sides (the tool's yaw
the object's, modulo a quarter turn, nearest the slot's) and turns it on the way to the container's slot
yaw. The arm executes the scripted tool path in the cell and the *measured* tool pose (position and
orientation) is recorded, as a person guiding the arm would be.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

from robocell.cell_sim.cell import GRASP_TOOL_Z, HOME_JOINTS, Cell, aligned_yaw, smoothstep
from robocell.cell_sim.executor import track_path
from robocell.cell_sim.scenario import Scenario
from robocell.lfd.errors import InputError

RELEASE_TOOL_Z = 0.14  # tool height over the container when the object is let go, m
DEMO_DURATION = (8.0, 10.5)  # s
LIFT_HEIGHT = (0.15, 0.185)  # cruise height of the tool, m (the taught path stays low)
SAMPLE_HZ = 60.0
RELEASE_YAW_SPREAD = 0.03  # rad: how far a person's release yaw strays from the slot's


@dataclass(frozen=True)
class RecordedDemo:
    """A recorded demonstration: times (N,) s from the grasp, tool positions (N, 3) m, which object, and the
    tool orientations (N, 4) (x, y, z, w)."""

    name: str
    times: np.ndarray
    positions: np.ndarray
    object_index: int
    placed: bool
    orientations: np.ndarray | None = None


def carry_path(
    start_xy,
    end_xy,
    duration: float,
    *,
    lift: float,
    bulge: float,
    warp: float,
    end_z: float = RELEASE_TOOL_Z,
    start_z: float = GRASP_TOOL_Z,
    n: int = 400,
):
    """Scripted tool path from a grasp to the drop point, (n,) times and (n, 3) positions.

    The horizontal motion follows the arc about the base (polar interpolation) bulged outwards by
    ``bulge`` m mid-way; the tool rises to ``lift`` m in the first quarter and descends to ``end_z`` in
    the last; ``warp`` in (-0.3, 0.3) speeds up or slows down the first half of the motion.
    """
    times = np.linspace(0.0, duration, n)
    s = times / duration
    s = s + warp * np.sin(np.pi * s) * s * (1 - s)  # monotone for |warp| < 1
    r0, a0 = math.hypot(*start_xy), math.atan2(start_xy[1], start_xy[0])
    r1, a1 = math.hypot(*end_xy), math.atan2(end_xy[1], end_xy[0])
    horizontal = smoothstep((s - 0.12) / 0.76)
    radius = r0 + (r1 - r0) * horizontal + bulge * np.sin(np.pi * horizontal)
    angle = a0 + (a1 - a0) * horizontal
    rise = smoothstep(s / 0.25)
    fall = smoothstep((s - 0.72) / 0.26)
    z = start_z + (lift - start_z) * rise + (end_z - lift) * fall
    return times, np.column_stack([radius * np.cos(angle), radius * np.sin(angle), z])


def carry_yaws(times: np.ndarray, start_yaw: float, end_yaw: float) -> np.ndarray:
    """The tool's yaw (N,) rad along a carry of ``times`` (N,) s: ``start_yaw`` at the grasp, turning to
    ``end_yaw`` while the object travels (as carry_path's horizontal motion, without its warp)."""
    s = (times - times[0]) / (times[-1] - times[0])
    return start_yaw + (end_yaw - start_yaw) * smoothstep((s - 0.12) / 0.76)


def demonstrate(
    cell: Cell,
    times: np.ndarray,
    path: np.ndarray,
    object_index: int,
    name: str,
    sample_hz: float = SAMPLE_HZ,
    *,
    release_yaw: float | None = None,
) -> RecordedDemo:
    """Guide the arm to the object, grasp it, carry it along ``path`` and drop it; record the tool. With
    ``release_yaw`` (rad) the tool takes the object square to its sides, as it lies now, and turns to that
    yaw on the way (carry_yaws); None leaves the tool's yaw free."""
    cell.set_joints(HOME_JOINTS)
    cell.command_joints(HOME_JOINTS)
    yaws = None

    def grasp_yaw():  # read the object as it lies when the hand comes to it (others may have pushed it)
        return None if release_yaw is None else aligned_yaw(cell.object_yaw(object_index), release_yaw)

    cell.move_to(path[0] + (0, 0, 0.06), seconds=0.6, yaw=grasp_yaw())
    if release_yaw is not None:
        yaws = carry_yaws(times, grasp_yaw(), release_yaw)
    cell.move_to(path[0], seconds=0.5, yaw=None if yaws is None else float(yaws[0]))
    grasped = cell.grasp_nearest()
    if grasped is None:
        raise InputError(
            f"demonstrator could not grasp object {object_index} at {np.round(path[0], 3).tolist()}",
            field="object_index",
            value=object_index,
        )
    run = track_path(cell, times, path, detect=False, yaws=yaws)
    cell.release()
    cell.step(int(0.6 / cell.dt))
    keep = _resample_indices(run.times, sample_hz)
    return RecordedDemo(
        name=name,
        times=run.times[keep] - run.times[0],
        positions=run.actual[keep],
        object_index=grasped,
        placed=cell.in_container(grasped),
        orientations=run.orientations[keep],
    )


def scripted_demonstrations(scenario: Scenario, count: int = 5, seed: int = 0) -> list[RecordedDemo]:
    """``count`` demonstrations in the obstacle-free cell, each with another object (cycling), each taking it
    square to its sides and turning it to the slot's yaw."""
    rng = np.random.default_rng(seed)
    demos = []
    with Cell(scenario.without_obstacle()) as cell:
        for i in range(count):
            index = i % len(scenario.objects)
            start = scenario.objects[index]
            end = np.asarray(scenario.container) + rng.uniform(-0.012, 0.012, 2)
            times, path = carry_path(
                start,
                end,
                rng.uniform(*DEMO_DURATION),
                lift=rng.uniform(*LIFT_HEIGHT),
                bulge=rng.uniform(-0.02, 0.02),
                warp=rng.uniform(-0.25, 0.25),
                start_z=GRASP_TOOL_Z + rng.uniform(0.0, 0.004),
            )
            release_yaw = scenario.slot_yaw + rng.uniform(-RELEASE_YAW_SPREAD, RELEASE_YAW_SPREAD)
            demos.append(demonstrate(cell, times, path, index, name=f"demo{i + 1:02d}", release_yaw=release_yaw))
            for j, xy in enumerate(scenario.objects):
                cell.reset_object(j, xy)
    return demos


def corrective_path(
    times: np.ndarray, mean: np.ndarray, window: tuple[float, float], height: float, ramp: float = 1.0
) -> np.ndarray:
    """The skill's mean path (N, 3) lifted to ``height`` m over ``window`` (t_in, t_out) s, with smooth
    ramps of ``ramp`` s before and after: the corrective demonstration a person gives over the obstacle."""
    t_in, t_out = window
    up = smoothstep((times - (t_in - ramp)) / ramp)
    down = 1.0 - smoothstep((times - t_out) / ramp)
    weight = np.minimum(up, down)
    out = mean.copy()
    out[:, 2] = np.maximum(mean[:, 2], mean[:, 2] + (height - mean[:, 2]) * weight)
    return out


def _resample_indices(times: np.ndarray, hz: float) -> np.ndarray:
    grid = np.arange(times[0], times[-1], 1.0 / hz)
    return np.unique(np.append(np.searchsorted(times, grid), len(times) - 1))


def recording_digest(recorded) -> str:
    """SHA-256 (hex) of RecordedDemos: names, objects, placed flags and the bytes of their times, positions and
    orientations (float64). Two recordings with the same digest hold the very same values."""
    digest = hashlib.sha256()
    for demo in recorded:
        digest.update(f"{demo.name}|{demo.object_index}|{demo.placed}|".encode())
        for values in (demo.times, demo.positions, demo.orientations):
            array = np.ascontiguousarray(np.zeros(0) if values is None else values, dtype=np.float64)
            digest.update(f"{array.shape}".encode())
            digest.update(array.tobytes())
    return digest.hexdigest()
