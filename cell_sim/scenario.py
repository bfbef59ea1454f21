"""Cell scenarios: where the objects, the container and the unexpected obstacles are, and the depth
cameras that watch the cell.

A scenario is plain data (frozen dataclasses), loaded from a JSON file, overridable from command-line
flags, and generated from a seed for the benchmark. All positions in metres in the world frame (table top
at z = 0, robot base at the origin on a pedestal), yaw in radians about +z. The obstacles are the ground
truth of the simulation: the cell builds them, the benchmark scores estimates against them, and nothing
that plans a recovery from perception reads them.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robocell.cell_sim.camera import Camera, SensorNoise
from robocell.lfd.errors import InputError, describe

DEFAULT_OBSTACLE_SIZE = (0.35, 0.17, 0.27)  # length x width x height, the paper's box
PICK_CENTRE = (0.40, -0.22)
CONTAINER_CENTRE = (0.30, 0.28)
DEFAULT_OBJECTS = ((0.40, -0.22), (0.37, -0.19), (0.43, -0.25), (0.38, -0.25), (0.42, -0.19))
#: rad about +z, cycled over the objects when a scenario gives none (an older file, or more objects).
DEFAULT_OBJECT_YAWS = (0.35, -0.25, 0.6, -0.5, 0.15)
#: rad: the tool's yaw when it lets the object go into the container's slot (the object must lie there at this
#: yaw modulo a quarter turn).
DEFAULT_SLOT_YAW = 1.2
SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
DEFAULT_SCENARIO_FILE = SCENARIO_DIR / "default.json"
# Obstacle placements the generator may produce (kept inside the arm's reach with the via-points on top).
GENERATED_LENGTH = (0.25, 0.40)
GENERATED_WIDTH = (0.12, 0.20)
GENERATED_HEIGHT = (0.20, 0.29)
TABLE_SIZE, TABLE_CENTRE = (0.6, 0.8, 0.05), (0.25, 0.0, -0.025)  # m; the table top is z = 0
#: The table top's x and y ranges, m: objects, the container and the obstacles stand inside them.
TABLE_X = (TABLE_CENTRE[0] - TABLE_SIZE[0] / 2, TABLE_CENTRE[0] + TABLE_SIZE[0] / 2)
TABLE_Y = (TABLE_CENTRE[1] - TABLE_SIZE[1] / 2, TABLE_CENTRE[1] + TABLE_SIZE[1] / 2)
#: Half side of the pickable cubes, m (cell.py builds them), and how far a turned one reaches from its centre.
OBJECT_HALF = 0.02
OBJECT_REACH = OBJECT_HALF * math.sqrt(2.0)
#: The largest obstacle side the cell takes, m: larger is a size in another unit (millimetres) or no cell.
MAX_OBSTACLE_SIDE = 1.0
PEDESTAL_HALF = 0.08  # half side of the robot's square pedestal, m (cell.py builds it 0.16 m wide)
CONTAINER_HALF = 0.09  # half outer side of the container, m
#: Kinds of generated scenario: the default blocking box and the harder layouts of the benchmark.
SCENARIO_KINDS = ("blocking", "rotated", "tall_thin", "multiple", "non_blocking")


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
        if min(self.size) <= 0.0 or max(self.size) > MAX_OBSTACLE_SIDE:
            raise InputError(
                f"obstacle.size must be positive and at most {MAX_OBSTACLE_SIDE:g} m a side (metres), got "
                f"{describe(self.size)}",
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
    """One cell layout: pickable objects, the container, obstacles (none, one or more) and the cameras.

    objects: (x, y) of each object on the table; object_yaws: the yaw of each (rad; None: DEFAULT_OBJECT_YAWS
    cycled); pick_index: which one the robot picks when it runs the learned skill; container: (x, y) of the
    container centre; slot_yaw: the yaw (rad) the tool lets an object go at and the placed object must lie
    at (modulo a quarter turn); cameras: the depth cameras; sensor: their noise. The file format takes
    ``"obstacle": {...} | null`` (one) or ``"obstacles": [...]`` (a list).
    """

    name: str = "default"
    objects: tuple[tuple[float, float], ...] = DEFAULT_OBJECTS
    object_yaws: tuple[float, ...] | None = None
    container: tuple[float, float] = CONTAINER_CENTRE
    slot_yaw: float = DEFAULT_SLOT_YAW
    obstacles: tuple[Obstacle, ...] = field(default_factory=lambda: (default_obstacle(),))
    pick_index: int = 0
    cameras: tuple[Camera, ...] = (Camera(),)
    sensor: SensorNoise = SensorNoise()

    def __post_init__(self):
        if len(self.objects) == 0:
            raise InputError("scenario.objects must hold at least one object", field="objects", value=[])
        for i, xy in enumerate(self.objects):
            _check_vector(f"objects[{i}]", xy, 2)
            _check_on_table(f"objects[{i}]", xy, OBJECT_REACH)
        if self.object_yaws is None:
            yaws = tuple(DEFAULT_OBJECT_YAWS[i % len(DEFAULT_OBJECT_YAWS)] for i in range(len(self.objects)))
            object.__setattr__(self, "object_yaws", yaws)
        _check_vector("object_yaws", self.object_yaws, len(self.objects))
        _check_vector("container", self.container, 2)
        _check_on_table("container", self.container, CONTAINER_HALF)
        _check_finite("slot_yaw", self.slot_yaw)
        if not 0 <= self.pick_index < len(self.objects):
            raise InputError(
                f"pick_index must index objects (0..{len(self.objects) - 1}), got {self.pick_index}",
                field="pick_index",
                value=self.pick_index,
            )
        if not self.cameras:
            raise InputError("scenario.cameras must hold at least one camera", field="cameras", value=[])
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise InputError(f"camera names must be unique, got {names}", field="cameras", value=names)
        _check_obstacles(self.obstacles, self.container, self.objects)

    @property
    def obstacle(self) -> Obstacle | None:
        """The first obstacle (None: no obstacle), for what shows one."""
        return self.obstacles[0] if self.obstacles else None

    def without_obstacle(self) -> Scenario:
        return dataclasses.replace(self, obstacles=())

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "objects": [list(xy) for xy in self.objects],
            "object_yaws": list(self.object_yaws),
            "container": list(self.container),
            "slot_yaw": self.slot_yaw,
            "obstacles": [{"position": list(o.position), "size": list(o.size), "yaw": o.yaw} for o in self.obstacles],
            "pick_index": self.pick_index,
            "cameras": [c.to_dict() for c in self.cameras],
            "sensor": self.sensor.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Scenario:
        if not isinstance(data, dict):
            raise InputError(f"a scenario must be a JSON object, got {describe(data)}", field="scenario", value=data)
        known = {f.name for f in dataclasses.fields(cls)} | {"obstacle"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise InputError(
                f"unknown scenario field(s) {unknown}; known: {sorted(known)}", field=unknown[0], value=data[unknown[0]]
            )
        kwargs: dict[str, Any] = {}
        if "name" in data:
            kwargs["name"] = str(data["name"])
        if "objects" in data:
            objects = _as_list("objects", data["objects"])
            kwargs["objects"] = tuple(_as_tuple(f"objects[{i}]", xy) for i, xy in enumerate(objects))
        if "object_yaws" in data:
            kwargs["object_yaws"] = _as_tuple("object_yaws", data["object_yaws"])
        if "container" in data:
            kwargs["container"] = _as_tuple("container", data["container"])
        if "slot_yaw" in data:
            kwargs["slot_yaw"] = _as_number("slot_yaw", data["slot_yaw"])
        if "pick_index" in data:
            kwargs["pick_index"] = _as_index("pick_index", data["pick_index"])
        if "obstacle" in data and "obstacles" in data:
            raise InputError(
                "a scenario gives either obstacle (one, or null) or obstacles (a list), not both",
                field="obstacles",
                value={"obstacle": data["obstacle"], "obstacles": data["obstacles"]},
            )
        if "obstacle" in data:
            one = _obstacle_from_dict(data["obstacle"], "obstacle")
            kwargs["obstacles"] = () if one is None else (one,)
        if "obstacles" in data:
            kwargs["obstacles"] = tuple(
                _obstacle_from_dict(o, f"obstacles[{i}]", allow_null=False)
                for i, o in enumerate(_as_list("obstacles", data["obstacles"]))
            )
        if "cameras" in data:
            kwargs["cameras"] = tuple(
                _camera_from_dict(c, i) for i, c in enumerate(_as_list("cameras", data["cameras"]))
            )
        if "sensor" in data:
            kwargs["sensor"] = _sensor_from_dict(data["sensor"])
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
    # The overrides replace the first obstacle; any others stay.
    return dataclasses.replace(scenario, obstacles=(obstacle, *scenario.obstacles[1:]))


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


def generate_scenario(seed: int, kind: str = "blocking") -> Scenario:
    """A scenario of ``kind`` (one of SCENARIO_KINDS) from ``seed`` (reproducible).

    blocking: a box across the taught route between the picking area and the container, turned to it
    within +-0.35 rad (size, place along the route and radial offset drawn); rotated: the same box turned
    0.6..1.2 rad away from the route's radial direction; tall_thin: a post too tall to pass over (0.42..0.55
    m) and thin enough to pass beside; multiple: a low box across the route and a second box on or beside
    it; non_blocking: a box off the route. All but blocking also draw the sensor noise (0.5..4 mm at 1 m,
    0..5 % dropout). Every kind draws the objects' yaws (-0.75..0.75 rad). Nothing covers the objects, the
    container or the pedestal.
    """
    if kind not in SCENARIO_KINDS:
        raise InputError(f"kind must be one of {', '.join(SCENARIO_KINDS)}; got {kind!r}", field="kind", value=kind)
    rng = np.random.default_rng(seed if kind == "blocking" else (seed, SCENARIO_KINDS.index(kind)))
    for _ in range(200):
        obstacles = _draw_obstacles(kind, rng)
        if all(_clear_of_cell_furniture(o) for o in obstacles) and not _any_overlap(obstacles):
            break
    else:
        raise InputError(f"could not place the obstacles for seed {seed}", field="seed", value=seed)
    pick_index = int(rng.integers(len(DEFAULT_OBJECTS)))
    # The objects' yaws from a stream of their own, so the layouts drawn above stay those of earlier versions.
    yaws = tuple(
        round(float(v), 4) for v in np.random.default_rng((seed, 7919)).uniform(-0.75, 0.75, len(DEFAULT_OBJECTS))
    )
    if kind == "blocking":
        return Scenario(name=f"seed{seed}", obstacles=obstacles, pick_index=pick_index, object_yaws=yaws)
    sensor = SensorNoise(depth_noise_m=round(rng.uniform(0.0005, 0.004), 5), dropout=round(rng.uniform(0.0, 0.05), 4))
    return Scenario(
        name=f"{kind}-seed{seed}", obstacles=obstacles, pick_index=pick_index, sensor=sensor, object_yaws=yaws
    )


def _draw_obstacles(kind: str, rng: np.random.Generator) -> tuple[Obstacle, ...]:
    def box(size, fraction, offset, turn):
        xy, radial_yaw = route_point(fraction, offset)
        return Obstacle(
            position=(round(xy[0], 4), round(xy[1], 4)),
            size=tuple(round(float(v), 4) for v in size),
            yaw=round(float(radial_yaw + turn), 4),
        )

    def blocking_size():
        return (rng.uniform(*GENERATED_LENGTH), rng.uniform(*GENERATED_WIDTH), rng.uniform(*GENERATED_HEIGHT))

    if kind == "blocking":
        size = blocking_size()
        return (box(size, rng.uniform(0.42, 0.58), rng.uniform(-0.03, 0.03), rng.uniform(-0.35, 0.35)),)
    if kind == "rotated":
        turn = rng.choice([-1.0, 1.0]) * rng.uniform(0.6, 1.2)
        return (box(blocking_size(), rng.uniform(0.42, 0.58), rng.uniform(-0.03, 0.03), turn),)
    if kind == "tall_thin":
        size = (rng.uniform(0.05, 0.09), rng.uniform(0.04, 0.07), rng.uniform(0.42, 0.55))
        return (box(size, rng.uniform(0.4, 0.6), rng.uniform(-0.02, 0.02), rng.uniform(-1.5, 1.5)),)
    if kind == "multiple":
        first = box(
            (rng.uniform(0.15, 0.30), rng.uniform(0.06, 0.10), rng.uniform(0.12, 0.22)),
            rng.uniform(0.30, 0.42),
            rng.uniform(-0.02, 0.02),
            rng.uniform(-0.3, 0.3),
        )
        second = box(
            (rng.uniform(0.10, 0.25), rng.uniform(0.06, 0.10), rng.uniform(0.12, 0.25)),
            rng.uniform(0.58, 0.72),
            rng.uniform(-0.08, 0.08),
            rng.uniform(-0.8, 0.8),
        )
        return (first, second)
    # non_blocking: beside the base, well inside the route's arc, clear of the arm's sweep.
    side = float(rng.choice([-1.0, 1.0]))
    position = (rng.uniform(0.10, 0.16), side * rng.uniform(0.30, 0.36))
    size = (rng.uniform(0.06, 0.10), rng.uniform(0.06, 0.10), rng.uniform(0.08, 0.20))
    return (
        Obstacle(
            (round(position[0], 4), round(position[1], 4)),
            tuple(round(float(v), 4) for v in size),
            round(rng.uniform(-0.5, 0.5), 4),
        ),
    )


def _any_overlap(obstacles) -> bool:
    return any(
        convex_overlap(a.footprint(0.02), b.footprint(0.02)) for i, a in enumerate(obstacles) for b in obstacles[:i]
    )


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


def _obstacle_from_dict(data, name: str, allow_null: bool = True) -> Obstacle | None:
    if data is None and allow_null:
        return None
    if not isinstance(data, dict) or "position" not in data:
        raise InputError(
            f"{name} must be {'null or ' if allow_null else ''}an object with a position, got {describe(data)}",
            field=name,
            value=data,
        )
    unknown = sorted(set(data) - {"position", "size", "yaw"})
    if unknown:
        raise InputError(f"unknown {name} field(s) {unknown}", field=f"{name}.{unknown[0]}", value=data[unknown[0]])
    try:
        return Obstacle(
            position=_as_tuple(f"{name}.position", data["position"]),
            size=_as_tuple(f"{name}.size", data.get("size", DEFAULT_OBSTACLE_SIZE)),
            yaw=_as_number(f"{name}.yaw", data.get("yaw", 0.0)),
        )
    except InputError as exc:  # Obstacle names its fields obstacle.*: say which obstacle of the list
        if exc.field and exc.field.startswith("obstacle.") and name != "obstacle":
            raise InputError(
                str(exc).replace("obstacle.", f"{name}.", 1), field=name + exc.field[8:], value=exc.value
            ) from None
        raise


def _camera_from_dict(data, index: int) -> Camera:
    name = f"cameras[{index}]"
    if not isinstance(data, dict):
        raise InputError(f"{name} must be an object, got {describe(data)}", field=name, value=data)
    known = {f.name for f in dataclasses.fields(Camera)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise InputError(
            f"unknown {name} field(s) {unknown}; known: {sorted(known)}",
            field=f"{name}.{unknown[0]}",
            value=data[unknown[0]],
        )
    kwargs: dict[str, Any] = {"name": str(data.get("name", f"camera{index}"))}
    for key in ("position", "target", "up"):
        if key in data:
            kwargs[key] = _as_tuple(f"{name}.{key}", data[key])
    for key in ("width", "height"):
        if key in data:
            kwargs[key] = _as_index(f"{name}.{key}", data[key])
    for key in ("fov_deg", "near", "far"):
        if key in data:
            kwargs[key] = _as_number(f"{name}.{key}", data[key])
    try:
        return Camera(**kwargs)
    except InputError as exc:
        raise InputError(str(exc), field=exc.field.replace("cameras.", f"{name}.", 1), value=exc.value) from None


def _sensor_from_dict(data) -> SensorNoise:
    if not isinstance(data, dict):
        raise InputError(f"sensor must be an object, got {describe(data)}", field="sensor", value=data)
    unknown = sorted(set(data) - {"depth_noise_m", "dropout"})
    if unknown:
        raise InputError(f"unknown sensor field(s) {unknown}", field=f"sensor.{unknown[0]}", value=data[unknown[0]])
    return SensorNoise(
        **{key: _as_number(f"sensor.{key}", value) for key, value in data.items()},
    )


def _check_on_table(name: str, xy, half: float) -> None:
    """Refuse a square of half side ``half`` (m) at ``xy`` that does not stand on the table top."""
    x, y = float(xy[0]), float(xy[1])
    if not (TABLE_X[0] + half <= x <= TABLE_X[1] - half and TABLE_Y[0] + half <= y <= TABLE_Y[1] - half):
        raise InputError(
            f"{name} at {[x, y]} is off the table (x {TABLE_X[0]:g}..{TABLE_X[1]:g} m, "
            f"y {TABLE_Y[0]:g}..{TABLE_Y[1]:g} m with the robot at the origin; positions are in metres)",
            field=name,
            value=[x, y],
        )


def _check_obstacles(obstacles: tuple[Obstacle, ...], container, objects=()) -> None:
    """Refuse obstacles that stand off the table or overlap the robot's pedestal, the container, the
    objects or one another."""
    pedestal = _square((0.0, 0.0), PEDESTAL_HALF)
    box = _square(container, CONTAINER_HALF)
    for i, obstacle in enumerate(obstacles):
        name = f"obstacles[{i}]"
        if not isinstance(obstacle, Obstacle):
            raise InputError(f"{name} must be an Obstacle, got {describe(obstacle)}", field=name, value=obstacle)
        _check_on_table(f"{name}.position", obstacle.position, 0.0)
        corners = obstacle.footprint()
        for j, xy in enumerate(objects):
            if convex_overlap(corners, _square(xy, OBJECT_REACH)):  # whatever the cube's yaw
                raise InputError(
                    f"{name} at {list(obstacle.position)} stands on objects[{j}] at {list(xy)}",
                    field=f"{name}.position",
                    value=list(obstacle.position),
                )
        if convex_overlap(corners, pedestal):
            raise InputError(
                f"{name} at {list(obstacle.position)} overlaps the robot's pedestal (a {2 * PEDESTAL_HALF} m square "
                "at the origin)",
                field=f"{name}.position",
                value=list(obstacle.position),
            )
        if convex_overlap(corners, box):
            raise InputError(
                f"{name} at {list(obstacle.position)} overlaps the container at {list(container)}",
                field=f"{name}.position",
                value=list(obstacle.position),
            )
        for j in range(i):
            if convex_overlap(corners, obstacles[j].footprint()):
                raise InputError(
                    f"{name} overlaps obstacles[{j}]: two obstacles cannot fill the same space",
                    field=f"{name}.position",
                    value=list(obstacle.position),
                )


def _square(centre, half: float) -> np.ndarray:
    return np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float) * half + np.asarray(centre, float)


def convex_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two convex polygons (corners (n, 2) and (m, 2), in order) overlap with positive area
    (separating axis test on the edge normals of both)."""
    for polygon in (a, b):
        edges = np.roll(polygon, -1, axis=0) - polygon
        for normal in np.column_stack([-edges[:, 1], edges[:, 0]]):
            pa, pb = a @ normal, b @ normal
            if pa.max() <= pb.min() + 1e-12 or pb.max() <= pa.min() + 1e-12:
                return False
    return True


def _as_list(name: str, value) -> list:
    """``value`` when it is a JSON list; else an InputError naming ``name`` (a string would be walked
    character by character, and a character refused as the list's first element)."""
    if not isinstance(value, list):
        raise InputError(f"{name} must be a list, got {describe(value)}", field=name, value=value)
    return value


def _as_tuple(name: str, value) -> tuple[float, ...]:
    try:
        if isinstance(value, (str, bytes)):  # iterable, but its characters are no coordinates
            raise TypeError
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
