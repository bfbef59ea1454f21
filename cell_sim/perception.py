"""What the cell sees: a background model of the empty workspace, the unexpected points of a depth frame,
and oriented-box estimates of the obstacles they belong to.

Pipeline (see docs/perception.md for the choices):

1. Background: each camera renders the empty workspace (table, pedestal, container, objects) with the arm
   in two poses; a pixel where the arm is seen in one pose takes its depth from the other, and the median
   over a few noisy frames is kept per pixel.
2. Unexpected points: in a new frame, pixels showing the arm or the object it holds (the segmentation
   buffer) are masked, and so are those of the other parts near their known places (a grasp nudges its
   neighbours); a valid pixel nearer than its background by more than a noise-aware tolerance becomes a
   world point (cell_sim.camera.depth_to_world).
3. Obstacles: the points of all cameras are binned on a 1 cm grid over the table, connected cells form a
   cluster (scipy.ndimage.label), small clusters are dropped as speckle. Each cluster gives an oriented
   box: yaw from the minimum-area rectangle of the footprint's convex hull (scipy.spatial.ConvexHull),
   extents from trimmed ranges in that frame grown by half a ground pixel per side (the outermost pixel
   samples lie on average that far inside the true edge), height from the top-face points.

The scenario's true obstacles are never read here: scoring against them is ``estimate_errors``.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.optimize import linear_sum_assignment
from scipy.spatial import ConvexHull, QhullError, cKDTree

from robocell.cell_sim.camera import Camera, Frame, SensorNoise, depth_to_world, world_to_pixels
from robocell.cell_sim.scenario import Obstacle
from robocell.lfd.errors import InputError

BACKGROUND_FRAMES = 3  # noisy frames per arm pose whose median is the background
#: Arm poses for the background: home, and swung round the base joint so that what home hides is seen.
BACKGROUND_SWING = 1.6  # rad added to the base joint for the second pose
MIN_TABLE_FRACTION = 0.05  # a camera must see at least this much of its image as workspace
MIN_VALID_FRACTION = 0.25  # a frame with fewer valid depth pixels than this is refused
BASE_TOLERANCE = 0.012  # m nearer than the background before a pixel counts as unexpected ...
NOISE_TOLERANCE = 5.0  # ... plus this many standard deviations of the depth noise at its distance
MIN_POINT_HEIGHT = 0.012  # m above the table: lower points are indistinguishable from the table top
GRID = 0.01  # m, cell of the footprint grid used for clustering
MIN_CLUSTER_POINTS = 25  # fewer points are speckle (noise), not an obstacle
MIN_OBSTACLE_HEIGHT = 0.02  # m
TRIM = 0.5  # percent of points trimmed at each end of the footprint ranges (noise outliers)
TOP_BAND = 0.015  # m below the highest points that still count as the top face
SEEN_NEIGHBOURHOOD = 3  # pixels: a point counts as seen when a valid pixel lies this close to its image
#: m beyond the circle about its known footprint that a point of a part of the picking area may lie and still
#: be that part (a grasp nudges its neighbours by about a centimetre); farther away it is an obstacle.
PART_NUDGE = 0.03


@dataclass
class Background:
    """Per camera the depth (H, W) of the empty workspace, m (NaN: never seen)."""

    cameras: tuple[Camera, ...]
    depth: list[np.ndarray]
    noise: SensorNoise | None


@dataclass
class Perception:
    """What one look of the cameras found.

    estimates: the obstacle estimates (oriented boxes); points: the unexpected points (M, 3) m of the
    kept clusters; frames: the frames looked at; seen: per camera the valid-depth mask (H, W) dilated by
    SEEN_NEIGHBOURHOOD pixels (what the cell can vouch for); timings in s.
    """

    estimates: list[Obstacle]
    points: np.ndarray
    frames: list[Frame]
    seen: list[np.ndarray]
    render_s: float
    process_s: float
    cluster_points: list[int] = field(default_factory=list)

    @property
    def frame_ms(self) -> float:
        """Render plus processing time per camera frame, ms."""
        return 1e3 * (self.render_s + self.process_s) / max(len(self.frames), 1)


def learn_background(cell, cameras, noise: SensorNoise | None, rng: np.random.Generator) -> Background:
    """Render the empty workspace of ``cell`` (a Cell built without obstacles) with every camera.

    Raises InputError naming the camera when it sees too little of the workspace (looking away, or the
    whole image out of range).
    """
    from robocell.cell_sim.cell import HOME_JOINTS

    swung = np.array(HOME_JOINTS, float)
    swung[0] += BACKGROUND_SWING
    swung = np.clip(swung, cell.lower, cell.upper)
    saved = cell.joints()
    per_camera = []
    for index, camera in enumerate(cameras):
        stacks = []
        for pose in (HOME_JOINTS, swung):
            cell.set_joints(pose)
            frames = [cell.render(camera, noise, rng) for _ in range(BACKGROUND_FRAMES if noise else 1)]
            depth = np.stack([f.depth for f in frames])
            arm = frames[0].body == cell.robot
            depth[:, arm] = np.nan
            stacks.append(depth)
        with warnings.catch_warnings():  # all-NaN pixels (never seen) stay NaN on purpose
            warnings.simplefilter("ignore", RuntimeWarning)
            background = np.nanmedian(np.concatenate(stacks), axis=0)
        workspace = np.isin(frames[0].body, [cell.table, cell.container, *cell.objects])
        if workspace.mean() < MIN_TABLE_FRACTION:
            raise InputError(
                f"camera {camera.name!r} sees {100 * workspace.mean():.1f} % of its image as workspace (table, "
                f"container, objects), below {100 * MIN_TABLE_FRACTION:.0f} %: check its position and target",
                field=f"cameras[{index}]",
                value=camera.to_dict(),
            )
        per_camera.append(background)
    cell.set_joints(saved)
    return Background(tuple(cameras), per_camera, noise)


def look(cell, background: Background, rng: np.random.Generator) -> Perception:
    """Render every camera of ``background`` in ``cell`` now and estimate the obstacles.

    Raises InputError (field ``depth``) when a frame holds too few valid depth pixels to vouch for anything.
    """
    from robocell.cell_sim.cell import OBJECT_HALF

    frames = [cell.render(camera, background.noise, rng) for camera in background.cameras]
    masked = [cell.robot] + ([cell.objects[cell.held]] if cell.held is not None else [])
    parts = {body: xy for i, (body, xy) in enumerate(zip(cell.objects, cell.scenario.objects)) if i != cell.held}
    return perceive(frames, background, masked, parts, 2 * OBJECT_HALF)


def perceive(
    frames: list[Frame], background: Background, masked_bodies, parts: dict | None = None, part_size: float = 0.0
) -> Perception:
    """Estimate the obstacles from ``frames`` (one per background camera); ``masked_bodies``: the body ids
    of the arm and its load, whose pixels are ignored; ``parts``: body id -> known (x, y), m, of the parts
    in the workspace (square, ``part_size`` m wide), whose pixels are ignored near that place."""
    started = time.perf_counter()
    points, seen = [], []
    for index, (frame, expected) in enumerate(zip(frames, background.depth)):
        valid = np.isfinite(frame.depth)
        if valid.mean() < MIN_VALID_FRACTION:
            raise InputError(
                f"camera {frame.camera.name!r}: only {100 * valid.mean():.1f} % of the depth image is valid "
                f"(below {100 * MIN_VALID_FRACTION:.0f} %): the cell cannot see the workspace",
                field="depth",
                value=index,
            )
        seen.append(_dilate(valid | np.isin(frame.body, masked_bodies), SEEN_NEIGHBOURHOOD))
        points.append(unexpected_points(frame, expected, masked_bodies, background.noise, parts or {}, part_size))
    cloud = np.concatenate(points) if points else np.zeros((0, 3))
    labels = cluster_footprint(cloud)
    estimates, kept, counts = [], [], []
    for label in range(1, labels.max() + 1 if labels.size else 1):
        cluster = cloud[labels == label]
        if len(cluster) < MIN_CLUSTER_POINTS:
            continue
        pixel = _ground_pixel(cluster, frames)
        box = fit_box(cluster, pixel)
        if box is None:
            continue
        estimates.append(box)
        kept.append(cluster)
        counts.append(len(cluster))
    return Perception(
        estimates,
        np.concatenate(kept) if kept else np.zeros((0, 3)),
        frames,
        seen,
        sum(f.render_s for f in frames),
        time.perf_counter() - started,
        counts,
    )


def unexpected_points(
    frame: Frame,
    expected: np.ndarray,
    masked_bodies,
    noise: SensorNoise | None,
    parts: dict | None = None,
    part_size: float = 0.0,
) -> np.ndarray:
    """World points (M, 3), m, of the pixels of ``frame`` nearer than the background ``expected`` (H, W)
    by more than the tolerance, only points above the table. Left out: the masked bodies' pixels, and a
    part's (``parts``: body id -> known (x, y), m) within PART_NUDGE of the circle about its ``part_size``
    m wide square (at any yaw)."""
    depth = frame.depth
    sigma = 0.0 if noise is None else noise.depth_noise_m * np.nan_to_num(depth, nan=0.0) ** 2
    tolerance = BASE_TOLERANCE + NOISE_TOLERANCE * sigma
    with np.errstate(invalid="ignore"):
        nearer = np.isnan(expected) | (expected - depth > tolerance)
    pick = np.isfinite(depth) & nearer & ~np.isin(frame.body, masked_bodies)
    world = depth_to_world(np.where(pick, depth, np.nan), frame.camera)[pick]
    keep = world[:, 2] > MIN_POINT_HEIGHT
    bodies = frame.body[pick]
    for body, xy in (parts or {}).items():
        near = np.hypot(*(world[:, :2] - xy).T) <= part_size / math.sqrt(2) + PART_NUDGE  # any yaw
        keep &= ~((bodies == body) & near)
    return world[keep]


def cluster_footprint(points: np.ndarray, grid: float = GRID) -> np.ndarray:
    """Cluster label (M,) of each point (M, 3) by 8-connected cells of a ``grid`` m footprint grid (one
    closing step bridges dropout holes); labels count from 1."""
    if len(points) == 0:
        return np.zeros(0, int)
    cells = np.floor(points[:, :2] / grid).astype(int)
    origin = cells.min(axis=0) - 2
    index = cells - origin
    occupied = np.zeros(index.max(axis=0) + 3, bool)
    occupied[index[:, 0], index[:, 1]] = True
    closed = ndimage.binary_closing(occupied, structure=np.ones((3, 3)), border_value=0) | occupied
    labels, _ = ndimage.label(closed, structure=np.ones((3, 3)))
    return labels[index[:, 0], index[:, 1]]


def fit_box(points: np.ndarray, ground_pixel: float = 0.0) -> Obstacle | None:
    """The oriented box standing on the table that holds ``points`` (M, 3), m; None when too flat.

    Yaw: the minimum-area rectangle of the footprint's convex hull (one of the hull's edge directions).
    Extents: trimmed ranges of the points in that frame, grown by ``ground_pixel`` (the spacing of the
    pixel samples on the object, m): half of it per side. Height: median of the top-face points. The size
    is (length >= width, height), yaw in (-pi/2, pi/2].
    """
    xy = points[:, :2]
    top = np.percentile(points[:, 2], 100 - TRIM)
    height = float(np.median(points[points[:, 2] >= top - TOP_BAND, 2]))
    if height < MIN_OBSTACLE_HEIGHT:
        return None
    try:
        hull = xy[ConvexHull(xy).vertices]
    except (QhullError, ValueError):  # all points on a line: no area
        return None
    edges = np.roll(hull, -1, axis=0) - hull
    angles = np.unique(np.mod(np.arctan2(edges[:, 1], edges[:, 0]), math.pi / 2).round(6))
    best = None
    for angle in angles:
        local = _rotate(hull, -angle)
        area = np.prod(local.max(axis=0) - local.min(axis=0))
        if best is None or area < best[0]:
            best = (area, angle)
    angle = best[1]
    local = _rotate(xy, -angle)
    low = np.percentile(local, TRIM, axis=0) - ground_pixel / 2
    high = np.percentile(local, 100 - TRIM, axis=0) + ground_pixel / 2
    extent = high - low
    centre = _rotate(((low + high) / 2)[None, :], angle)[0]
    if extent[1] > extent[0]:  # length along the box's own x axis is the longer side
        extent = extent[::-1]
        angle += math.pi / 2
    yaw = _wrap_half_turn(angle)
    return Obstacle(
        position=(float(centre[0]), float(centre[1])),
        size=(float(extent[0]), float(extent[1]), height),
        yaw=float(yaw),
    )


def canonical(obstacle: Obstacle) -> tuple[np.ndarray, float, float, float]:
    """(centre (2,), length >= width, width, yaw in (-pi/2, pi/2]) of a box: one description per box."""
    length, width, _ = obstacle.size
    yaw = obstacle.yaw
    if width > length:
        length, width, yaw = width, length, yaw + math.pi / 2
    return np.asarray(obstacle.position, float), float(length), float(width), _wrap_half_turn(yaw)


def estimate_errors(estimates: list[Obstacle], truths: list[Obstacle], max_match: float = 0.15) -> dict:
    """Score estimates against the true obstacles (the only place the truth is read).

    Estimates are matched to truths by centre distance (optimal assignment, at most ``max_match`` m apart).
    Returns {"matched": [per truth: {"centre_mm", "length_mm", "width_mm", "height_mm", "yaw_deg"} or None],
    "missed": truths without an estimate, "spurious": estimates without a truth}. Errors are absolute.
    """
    matched: list[dict | None] = [None] * len(truths)
    if estimates and truths:
        cost = np.array([[np.hypot(*np.subtract(e.position, t.position)) for e in estimates] for t in truths])
        rows, cols = linear_sum_assignment(cost)
        for r, c in zip(rows, cols):
            if cost[r, c] > max_match:
                continue
            ct, lt, wt, yt = canonical(truths[r])
            ce, le, we, ye = canonical(estimates[c])
            turn = abs(_wrap_half_turn(ye - yt))
            if min(lt - wt, le - we) < 0.01:  # a square footprint has no yaw to speak of
                turn = min(turn, abs(math.pi / 2 - turn))
            matched[r] = {
                "centre_mm": round(1e3 * float(np.linalg.norm(ce - ct)), 2),
                "length_mm": round(1e3 * abs(le - lt), 2),
                "width_mm": round(1e3 * abs(we - wt), 2),
                "height_mm": round(1e3 * abs(estimates[c].height - truths[r].height), 2),
                "yaw_deg": round(math.degrees(turn), 2),
            }
    used = sum(m is not None for m in matched)
    return {"matched": matched, "missed": len(truths) - used, "spurious": len(estimates) - used}


def unseen_point(perception: Perception, points: np.ndarray) -> int | None:
    """Index of the first of ``points`` (M, 3), m, that no camera vouches for (outside every image, behind a
    camera, or where no valid depth pixel lies near its projection); None when all are seen."""
    seen_any = np.zeros(len(points), bool)
    for frame, seen in zip(perception.frames, perception.seen):
        uv, z = world_to_pixels(points, frame.camera)
        inside = (z > frame.camera.near) & (uv[:, 0] >= 0) & (uv[:, 0] < frame.camera.width)
        inside &= (uv[:, 1] >= 0) & (uv[:, 1] < frame.camera.height)
        ok = np.zeros(len(points), bool)
        ok[inside] = seen[uv[inside, 1], uv[inside, 0]]
        seen_any |= ok
    missing = np.flatnonzero(~seen_any)
    return int(missing[0]) if len(missing) else None


def swept_conflict(
    times: np.ndarray, positions: np.ndarray, points: np.ndarray, *, radius: float, drop: float
) -> int | None:
    """Index of the first path sample whose swept column meets a seen point, None when none does.

    The tool plus its load at position p (3,) sweeps a vertical column of ``radius`` m about p from
    ``drop`` m below the tool upwards (the arm is above the tool): a point q meets it when
    |q_xy - p_xy| < radius and q_z > p_z - drop. times (N,), positions (N, 3), points (M, 3), m.
    """
    if len(points) == 0 or len(positions) == 0:
        return None
    tree = cKDTree(points[:, :2])
    for i, near in enumerate(tree.query_ball_point(positions[:, :2], radius)):
        if near and np.any(points[near, 2] > positions[i, 2] - drop):
            return i
    return None


def _ground_pixel(points: np.ndarray, frames: list[Frame]) -> float:
    """Spacing (m) of one camera's pixel samples at the cluster's top: distance over focal length, the
    finest camera that sees the cluster's centre."""
    centre = np.append(np.median(points[:, :2], axis=0), np.percentile(points[:, 2], 100 - TRIM))
    spacings = []
    for frame in frames:
        uv, z = world_to_pixels(centre[None, :], frame.camera)
        if z[0] > 0 and 0 <= uv[0, 0] < frame.camera.width and 0 <= uv[0, 1] < frame.camera.height:
            spacings.append(float(z[0]) / frame.camera.focal_px)
    return min(spacings) if spacings else 0.0


def _dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    return ndimage.binary_dilation(mask, structure=np.ones((2 * radius + 1, 2 * radius + 1)))


def _rotate(xy: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return xy @ np.array([[c, s], [-s, c]])


def _wrap_half_turn(angle: float) -> float:
    """``angle`` modulo pi, in (-pi/2, pi/2]."""
    wrapped = math.remainder(angle, math.pi)
    return math.pi / 2 if math.isclose(wrapped, -math.pi / 2) else wrapped
