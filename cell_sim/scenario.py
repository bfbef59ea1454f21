"""Cell scenarios: where the objects, the container and the unexpected obstacle are.

A scenario is plain data (frozen dataclasses), loaded from a JSON file, overridable from command-line
flags, and generated from a seed for the benchmark. All positions in metres in the world frame (table top
at z = 0, robot base at the origin on a pedestal), yaw in radians about +z.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robocell.lfd.errors import InputError, describe

DEFAULT_OBSTACLE_SIZE = (0.35, 0.17, 0.27)  # length x width x height, the paper's box
PICK_CENTRE = (0.40, -0.22)
CONTAINER_CENTRE = (0.30, 0.28)
DEFAULT_OBJECTS = ((0.40, -0.22), (0.37, -0.19), (0.43, -0.25), (0.38, -0.25), (0.42, -0.19))
SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
DEFAULT_SCENARIO_FILE = SCENARIO_DIR / "default.json"
# Obstacle placements the generator may produce (kept inside the arm's reach with the via-points on top).
GENERATED_LENGTH = (0.25, 0.40)
GENERATED_WIDTH = (0.12, 0.20)
GENERATED_HEIGHT = (0.20, 0.29)


@dataclass(frozen=True)
class Obstacle:
    """A box standing on the table.

    position: (x, y) of the box centre on the table, metres. size: (length, width, height), metres,
    length along the box's own x axis. yaw: rotation about +z, radians.
    """

    position: tuple[float, float]
    size: tuple[float, float, float] = DEFAULT_OBSTACLE_SIZE
    yaw: float = 0.0

    def __post_init__(self):
        _check_vector("obstacle.position", self.position, 2)
        _check_vector("obstacle.size", self.size, 3)
        if min(self.size) <= 0.0:
            raise InputError(
                f"obstacle.size must be positive, got {describe(self.size)}",
                field="obstacle.size",
                value=list(self.size),
            )
        _check_finite("obstacle.yaw", self.yaw)

    @property
    def height(self) -> float:
        return float(self.size[2])

    def footprint(self, margin: float = 0.0) -> np.ndarray:
        """Corners of the box footprint grown by ``margin``, shape (4, 2), metres, counter-clockwise."""
        half = np.array([self.size[0] / 2 + margin, self.size[1] / 2 + margin])
        local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return local @ np.array([[c, s], [-s, c]]) + np.asarray(self.position)

    def contains_xy(self, points_xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether each point (M, 2) lies inside the footprint grown by ``margin``; shape (M,) bool."""
        local = _to_box_frame(np.asarray(points_xy, float), self.position, self.yaw)
        return (np.abs(local[:, 0]) <= self.size[0] / 2 + margin) & (np.abs(local[:, 1]) <= self.size[1] / 2 + margin)


@dataclass(frozen=True)
class Scenario:
    """One cell layout: pickable objects, the container and an optional obstacle.

    objects: (x, y) of each object on the table; pick_index: which one the robot picks when it runs the
    learned skill; container: (x, y) of the container centre.
    """

    name: str = "default"
    objects: tuple[tuple[float, float], ...] = DEFAULT_OBJECTS
    container: tuple[float, float] = CONTAINER_CENTRE
    obstacle: Obstacle | None = field(default_factory=lambda: default_obstacle())
    pick_index: int = 0

    def __post_init__(self):
        if len(self.objects) == 0:
            raise InputError("scenario.objects must hold at least one object", field="objects", value=[])
        for i, xy in enumerate(self.objects):
            _check_vector(f"objects[{i}]", xy, 2)
        _check_vector("container", self.container, 2)
        if not 0 <= self.pick_index < len(self.objects):
            raise InputError(
                f"pick_index must index objects (0..{len(self.objects) - 1}), got {self.pick_index}",
                field="pick_index",
                value=self.pick_index,
            )

    def without_obstacle(self) -> Scenario:
        return dataclasses.replace(self, obstacle=None)

    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["objects"] = [list(xy) for xy in self.objects]
        data["container"] = list(self.container)
        if self.obstacle is not None:
            data["obstacle"] = {
                "position": list(self.obstacle.position),
                "size": list(self.obstacle.size),
                "yaw": self.obstacle.yaw,
            }
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scenario:
        if not isinstance(data, dict):
            raise InputError(f"a scenario must be a JSON object, got {describe(data)}", field="scenario", value=data)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(
                f"unknown scenario field(s) {unknown}; known: {sorted(known)}", field=unknown[0], value=data[unknown[0]]
            )
        kwargs: dict[str, Any] = {}
        if "name" in data:
            kwargs["name"] = str(data["name"])
        if "objects" in data:
            kwargs["objects"] = tuple(_as_tuple(f"objects[{i}]", xy) for i, xy in enumerate(data["objects"]))
        if "container" in data:
            kwargs["container"] = _as_tuple("container", data["container"])
        if "pick_index" in data:
            kwargs["pick_index"] = _as_index("pick_index", data["pick_index"])
        if "obstacle" in data:
            kwargs["obstacle"] = _obstacle_from_dict(data["obstacle"])
        return cls(**kwargs)


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario JSON file; a missing field keeps its default."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"scenario file {str(path)!r} does not exist", field="scenario", value=str(path)) from None
    except json.JSONDecodeError as exc:
        raise InputError(
            f"scenario file {str(path)!r} is not valid JSON: {exc}", field="scenario", value=str(path)
        ) from None
    return Scenario.from_dict(data)


def with_overrides(
    scenario: Scenario, *, obstacle_position=None, obstacle_size=None, obstacle_yaw=None, no_obstacle: bool = False
) -> Scenario:
    """Return ``scenario`` with the obstacle fields given (not None) replaced."""
    if no_obstacle:
        return scenario.without_obstacle()
    if obstacle_position is None and obstacle_size is None and obstacle_yaw is None:
        return scenario
    base = scenario.obstacle or default_obstacle()
    obstacle = Obstacle(
        position=tuple(map(float, obstacle_position)) if obstacle_position is not None else base.position,
        size=tuple(map(float, obstacle_size)) if obstacle_size is not None else base.size,
        yaw=float(obstacle_yaw) if obstacle_yaw is not None else base.yaw,
    )
    return dataclasses.replace(scenario, obstacle=obstacle)


def route_point(
    fraction: float,
    radial_offset: float = 0.0,
    start: tuple[float, float] = PICK_CENTRE,
    end: tuple[float, float] = CONTAINER_CENTRE,
):
    """Point (x, y) and heading at ``fraction`` along the arc about the robot base from start to end.

    The demonstrator carries objects along this arc (polar interpolation about the base), so an obstacle
    centred on it blocks the taught path. Returns ((x, y), yaw of the radial direction).
    """
    r0, a0 = math.hypot(*start), math.atan2(start[1], start[0])
    r1, a1 = math.hypot(*end), math.atan2(end[1], end[0])
    radius = r0 + (r1 - r0) * fraction + radial_offset
    angle = a0 + (a1 - a0) * fraction
    return (radius * math.cos(angle), radius * math.sin(angle)), angle


def generate_scenario(seed: int) -> Scenario:
    """A scenario with a random obstacle across the taught route, from ``seed`` (reproducible).

    Size, position along the route, radial offset and yaw are drawn so that the obstacle blocks the route
    between the picking area and the container, without covering either of them.
    """
    rng = np.random.default_rng(seed)
    for _ in range(100):
        size = (rng.uniform(*GENERATED_LENGTH), rng.uniform(*GENERATED_WIDTH), rng.uniform(*GENERATED_HEIGHT))
        xy, radial_yaw = route_point(rng.uniform(0.42, 0.58), rng.uniform(-0.03, 0.03))
        obstacle = Obstacle(
            position=(round(xy[0], 4), round(xy[1], 4)),
            size=tuple(round(s, 4) for s in size),
            yaw=round(radial_yaw + rng.uniform(-0.35, 0.35), 4),
        )
        if _clear_of_cell_furniture(obstacle):
            return Scenario(name=f"seed{seed}", obstacle=obstacle, pick_index=int(rng.integers(len(DEFAULT_OBJECTS))))
    raise InputError(f"could not place an obstacle for seed {seed}", field="seed", value=seed)


def _clear_of_cell_furniture(obstacle: Obstacle, margin: float = 0.05) -> bool:
    """The obstacle leaves the objects, the container and the robot pedestal free."""
    keep_free = np.array(list(DEFAULT_OBJECTS) + [CONTAINER_CENTRE, (0.0, 0.0)])
    radii = np.array([0.03] * len(DEFAULT_OBJECTS) + [0.10, 0.12])
    local = _to_box_frame(keep_free, obstacle.position, obstacle.yaw)
    gap = np.maximum(np.abs(local) - np.array(obstacle.size[:2]) / 2, 0.0)
    return bool(np.all(np.hypot(gap[:, 0], gap[:, 1]) > radii + margin))


def default_obstacle() -> Obstacle:
    """The paper's box across the middle of the taught route, turned to it."""
    xy, yaw = route_point(0.5)
    return Obstacle(position=(round(xy[0], 4), round(xy[1], 4)), yaw=round(yaw, 4))


def _to_box_frame(points_xy: np.ndarray, centre, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    d = np.atleast_2d(points_xy) - np.asarray(centre)
    return np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])


def _obstacle_from_dict(data) -> Obstacle | None:
    if data is None:
        return None
    if not isinstance(data, dict) or "position" not in data:
        raise InputError(
            f"obstacle must be null or an object with a position, got {describe(data)}", field="obstacle", value=data
        )
    unknown = sorted(set(data) - {"position", "size", "yaw"})
    if unknown:
        raise InputError(f"unknown obstacle field(s) {unknown}", field=f"obstacle.{unknown[0]}", value=data[unknown[0]])
    return Obstacle(
        position=_as_tuple("obstacle.position", data["position"]),
        size=_as_tuple("obstacle.size", data.get("size", DEFAULT_OBSTACLE_SIZE)),
        yaw=_as_number("obstacle.yaw", data.get("yaw", 0.0)),
    )


def _as_tuple(name: str, value) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a list of numbers, got {describe(value)}", field=name, value=value) from None


def _as_number(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{name} must be a number, got {describe(value)}", field=name, value=value)
    return float(value)


def _as_index(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not float(value).is_integer():
        raise InputError(f"{name} must be a whole number, got {describe(value)}", field=name, value=value)
    return int(value)


def _check_vector(name: str, value, length: int) -> None:
    if len(value) != length:
        raise InputError(f"{name} must have {length} numbers, got {describe(value)}", field=name, value=list(value))
    for v in value:
        _check_finite(name, v)


def _check_finite(name: str, value) -> None:
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{name} must be a finite number, got {describe(value)}", field=name, value=value)
