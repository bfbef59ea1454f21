"""Simulated RGB-D cameras: the pinhole model, depth images to world points, sensor noise, rendering.

The camera model (all lengths in metres, world frame as in cell_sim.scenario):

- Pose: the camera sits at ``position`` and looks at ``target``; ``up`` is the world direction that
  appears upwards in the image. Camera frame (x right, y down, z forward along the optical axis):
  ``forward = unit(target - position)``, ``right = unit(forward x up)``, ``down = forward x right``;
  the rotation world_from_camera has the columns (right, down, forward).
- Intrinsics: square pixels, principal point in the image centre, vertical field of view ``fov_deg``:
  ``f = (height / 2) / tan(fov / 2)`` pixels, ``cx = width / 2``, ``cy = height / 2``. A point at camera
  coordinates (x, y, z) lies at image coordinates ``(cx + f x / z, cy + f y / z)``. The renderer samples
  pixel (row v, column u) at image coordinates (u + SAMPLE_OFFSET[0], v + SAMPLE_OFFSET[1]): the TINY
  renderer samples pixel corners in OpenGL's bottom-up rows, which is (u, v + 1) counted top-down (measured:
  with centres at (u + 0.5, v + 0.5) a box's top face comes back shifted by half a pixel).
- Depth: the renderer's depth buffer d in [0, 1] is the OpenGL non-linear depth; the distance along the
  optical axis is ``z = far near / (far - (far - near) d)``. A pixel that hit nothing (d = 1) has no depth.
- Noise: Gaussian depth noise whose standard deviation grows with the square of the distance
  (``depth_noise_m`` at 1 m), as structured-light and stereo sensors do, and dropout: a fraction of
  pixels returns no depth (NaN).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robocell.lfd.errors import InputError, describe

IMAGE_SIZE_RANGE = (16, 640)  # pixels per side accepted from a scenario file
SAMPLE_OFFSET = (0.0, 1.0)  # where in its pixel the renderer samples, (column, row) top-down


@dataclass(frozen=True)
class Camera:
    """One depth camera: pose (position, target, up; m) and intrinsics (image size in pixels, vertical field
    of view in degrees, near and far clipping distances in m)."""

    name: str = "overhead"
    position: tuple[float, float, float] = (0.30, 0.0, 1.25)
    target: tuple[float, float, float] = (0.30, 0.0, 0.0)
    up: tuple[float, float, float] = (1.0, 0.0, 0.0)
    width: int = 240
    height: int = 180
    fov_deg: float = 55.0
    near: float = 0.1
    far: float = 3.0

    def __post_init__(self):
        for name in ("position", "target", "up"):
            value = getattr(self, name)
            if len(value) != 3 or not all(_finite(v) for v in value):
                raise InputError(
                    f"camera {self.name!r}: {name} must be 3 finite numbers, got {describe(value)}",
                    field=f"cameras.{name}",
                    value=list(value),
                )
        for name in ("width", "height"):
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int)
                or not (IMAGE_SIZE_RANGE[0] <= value <= IMAGE_SIZE_RANGE[1])
            ):
                raise InputError(
                    f"camera {self.name!r}: {name} must be a whole number of pixels in "
                    f"{IMAGE_SIZE_RANGE[0]}..{IMAGE_SIZE_RANGE[1]}, got {describe(value)}",
                    field=f"cameras.{name}",
                    value=value,
                )
        if not (_finite(self.fov_deg) and 1.0 <= self.fov_deg <= 150.0):
            raise InputError(
                f"camera {self.name!r}: fov_deg must be in 1..150 degrees, got {describe(self.fov_deg)}",
                field="cameras.fov_deg",
                value=self.fov_deg,
            )
        if not (_finite(self.near) and _finite(self.far) and 0.0 < self.near < self.far):
            raise InputError(
                f"camera {self.name!r}: needs 0 < near < far, got near {self.near}, far {self.far}",
                field="cameras.near",
                value=[self.near, self.far],
            )
        forward = np.subtract(self.target, self.position)
        if np.linalg.norm(forward) < 1e-6:
            raise InputError(
                f"camera {self.name!r}: target must differ from position", field="cameras.target", value=self.target
            )
        if np.linalg.norm(np.cross(forward / np.linalg.norm(forward), self.up)) < 1e-3 * np.linalg.norm(self.up):
            raise InputError(
                f"camera {self.name!r}: up {list(self.up)} must not be parallel to the viewing direction",
                field="cameras.up",
                value=list(self.up),
            )

    @property
    def focal_px(self) -> float:
        """Focal length in pixels (square pixels)."""
        return (self.height / 2) / math.tan(math.radians(self.fov_deg) / 2)

    def rotation(self) -> np.ndarray:
        """world_from_camera rotation (3, 3): columns right, down, forward."""
        forward = np.subtract(self.target, self.position).astype(float)
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, self.up)
        right /= np.linalg.norm(right)
        return np.column_stack([right, np.cross(forward, right), forward])

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "position": list(self.position),
            "target": list(self.target),
            "up": list(self.up),
            "width": self.width,
            "height": self.height,
            "fov_deg": self.fov_deg,
            "near": self.near,
            "far": self.far,
        }


@dataclass(frozen=True)
class SensorNoise:
    """depth_noise_m: standard deviation of the depth noise at 1 m (grows with distance squared), m.
    dropout: fraction of pixels that return no depth, 0..1."""

    depth_noise_m: float = 0.002
    dropout: float = 0.02

    def __post_init__(self):
        if not (_finite(self.depth_noise_m) and 0.0 <= self.depth_noise_m <= 0.05):
            raise InputError(
                f"sensor.depth_noise_m must be in 0..0.05 m, got {describe(self.depth_noise_m)}",
                field="sensor.depth_noise_m",
                value=self.depth_noise_m,
            )
        if not (_finite(self.dropout) and 0.0 <= self.dropout <= 1.0):
            raise InputError(
                f"sensor.dropout must be a fraction in 0..1, got {describe(self.dropout)}",
                field="sensor.dropout",
                value=self.dropout,
            )

    def to_dict(self) -> dict:
        return {"depth_noise_m": self.depth_noise_m, "dropout": self.dropout}


def linear_depth(buffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """Distance along the optical axis (H, W), m, of an OpenGL depth buffer (H, W) in [0, 1]; NaN where the
    buffer is 1 (nothing hit) or not finite."""
    buffer = np.asarray(buffer, float)
    depth = far * near / (far - (far - near) * buffer)
    return np.where(np.isfinite(buffer) & (buffer < 1.0 - 1e-7), depth, np.nan)


def pixel_rays(camera: Camera) -> np.ndarray:
    """Camera-frame directions (H, W, 3) of the pixels' sample points, scaled to z = 1."""
    f = camera.focal_px
    u = (np.arange(camera.width) + SAMPLE_OFFSET[0] - camera.width / 2) / f
    v = (np.arange(camera.height) + SAMPLE_OFFSET[1] - camera.height / 2) / f
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu, vv, np.ones_like(uu)], axis=-1)


def depth_to_world(depth: np.ndarray, camera: Camera) -> np.ndarray:
    """World points (H, W, 3), m, of a depth image (H, W) (distance along the optical axis, m); NaN where
    the depth is NaN."""
    depth = np.asarray(depth, float)
    if depth.shape != (camera.height, camera.width):
        raise InputError(
            f"depth image of camera {camera.name!r} must be {camera.height}x{camera.width}, got {depth.shape}",
            field="depth",
            value=list(depth.shape),
        )
    local = pixel_rays(camera) * depth[..., None]
    return local @ camera.rotation().T + np.asarray(camera.position, float)


def world_to_pixels(points: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Project world points (M, 3) into the image: the (column, row) indices (M, 2) of the pixel whose sample
    point is nearest (may lie outside the image) and the depth along the optical axis (M,), m (<= 0: behind
    the camera)."""
    local = (np.atleast_2d(points) - np.asarray(camera.position, float)) @ camera.rotation()
    z = local[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.column_stack(
            [
                camera.width / 2 + camera.focal_px * local[:, 0] / z - SAMPLE_OFFSET[0],
                camera.height / 2 + camera.focal_px * local[:, 1] / z - SAMPLE_OFFSET[1],
            ]
        )
    return np.round(np.nan_to_num(uv, nan=-1, posinf=-1, neginf=-1)).astype(np.int64), z


def add_noise(depth: np.ndarray, noise: SensorNoise, rng: np.random.Generator) -> np.ndarray:
    """A noisy copy of ``depth`` (H, W), m: Gaussian noise of sd depth_noise_m * depth^2, then dropout."""
    noisy = depth + rng.standard_normal(depth.shape) * noise.depth_noise_m * depth**2
    if noise.dropout > 0.0:
        noisy = np.where(rng.random(depth.shape) < noise.dropout, np.nan, noisy)
    return noisy


@dataclass
class Frame:
    """One rendered depth image: depth (H, W) m (NaN: no return), body (H, W) the id of the body seen at
    each pixel (-1: none) and link (H, W) its link index (-1: the base)."""

    camera: Camera
    depth: np.ndarray
    body: np.ndarray
    link: np.ndarray
    render_s: float = 0.0


def render(client: int, camera: Camera, noise: SensorNoise | None, rng: np.random.Generator) -> Frame:
    """Render ``camera`` in the PyBullet world ``client`` (the CPU TINY renderer: works in DIRECT mode)."""
    import time

    from robocell.cell_sim import require_pybullet

    pb = require_pybullet()
    started = time.perf_counter()
    view = pb.computeViewMatrix(list(camera.position), list(camera.target), list(camera.up))
    projection = pb.computeProjectionMatrixFOV(camera.fov_deg, camera.width / camera.height, camera.near, camera.far)
    _, _, _, buffer, segmentation = pb.getCameraImage(
        camera.width,
        camera.height,
        view,
        projection,
        renderer=pb.ER_TINY_RENDERER,
        flags=pb.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
        shadow=0,
        lightDirection=[0, 0, 1],
        physicsClientId=client,
    )
    depth = linear_depth(np.reshape(buffer, (camera.height, camera.width)), camera.near, camera.far)
    segmentation = np.reshape(np.asarray(segmentation, np.int64), (camera.height, camera.width))
    body = np.where(segmentation >= 0, segmentation & ((1 << 24) - 1), -1)
    link = np.where(segmentation >= 0, (segmentation >> 24) - 1, -1)
    if noise is not None:
        depth = add_noise(depth, noise, rng)
    return Frame(camera, depth, body, link, time.perf_counter() - started)


def _finite(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
