"""Foxglove's well-known schemas for robocell's data, and the live WebSocket view (the foxglove extra).

Messages are built with the official SDK (``foxglove-sdk``): ``foxglove.SceneUpdate`` entities for
boxes (table, objects, container, obstacles), paths (mean as a line, the band as spheres of two
standard deviations per axis), via-points and contacts, and ``foxglove.FrameTransforms``. McapLog
writes them as protobuf channels next to robocell's own JSON channels; :class:`LiveView` serves every
channel McapLog writes over the Foxglove WebSocket protocol while a run goes on.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from robocell.lfd.errors import InputError

FOXGLOVE_MISSING = (
    "Foxglove output needs the foxglove extra: pip install 'robocell[foxglove]' (the foxglove-sdk package)"
)
WORLD = "world"
#: How many standard deviations the band spheres span on each side of the mean.
BAND_SIGMAS = 2.0


def require_foxglove():
    """The ``foxglove.messages`` module, or an InputError saying how to install it."""
    try:
        import foxglove.messages as messages
    except ImportError:
        raise InputError(FOXGLOVE_MISSING, field="extra", value="foxglove") from None
    return messages


def timestamp(stamp_ns: int):
    fm = require_foxglove()
    return fm.Timestamp(sec=int(stamp_ns // 1_000_000_000), nsec=int(stamp_ns % 1_000_000_000))


def _color(rgba: Sequence[float]):
    return require_foxglove().Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _pose(position: Sequence[float], yaw: float = 0.0):
    fm = require_foxglove()
    return fm.Pose(
        position=fm.Vector3(x=float(position[0]), y=float(position[1]), z=float(position[2])),
        orientation=fm.Quaternion(x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2))),
    )


def box_entity(entity_id: str, boxes: Iterable[tuple], stamp_ns: int, frame: str = WORLD):
    """A SceneEntity of boxes ``(size (3,) m, centre (3,) m, yaw rad, rgba (4,))``."""
    fm = require_foxglove()
    cubes = [
        fm.CubePrimitive(pose=_pose(centre, yaw), size=fm.Vector3(x=size[0], y=size[1], z=size[2]), color=_color(rgba))
        for size, centre, yaw, rgba in boxes
    ]
    return fm.SceneEntity(timestamp=timestamp(stamp_ns), frame_id=frame, id=entity_id, cubes=cubes)


def path_entity(
    entity_id: str,
    mean: np.ndarray,
    covariance: np.ndarray | None,
    stamp_ns: int,
    rgba: Sequence[float],
    frame: str = WORLD,
    band_every: int = 1,
):
    """A path: mean (N, >=3) m as a line strip, and when ``covariance`` (N, D, D) m^2 is given its band,
    one sphere per ``band_every`` points with diameter 2 * BAND_SIGMAS * std on each axis."""
    fm = require_foxglove()
    points = [fm.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in np.asarray(mean)[:, :3]]
    line = fm.LinePrimitive(
        type=fm.LinePrimitiveLineType.LineStrip,
        pose=_pose((0, 0, 0)),
        thickness=0.004,
        color=_color(rgba),
        points=points,
    )
    spheres = []
    if covariance is not None:
        std = np.sqrt(np.maximum(np.diagonal(np.asarray(covariance), axis1=1, axis2=2), 0.0))[:, :3]
        band = (*rgba[:3], 0.15)
        for i in range(0, len(points), max(1, band_every)):
            size = 2 * BAND_SIGMAS * std[i]
            spheres.append(
                fm.SpherePrimitive(
                    pose=_pose(mean[i][:3]), size=fm.Vector3(x=size[0], y=size[1], z=size[2]), color=_color(band)
                )
            )
    return fm.SceneEntity(timestamp=timestamp(stamp_ns), frame_id=frame, id=entity_id, lines=[line], spheres=spheres)


def points_entity(
    entity_id: str, points: Iterable[Sequence[float]], stamp_ns: int, rgba, diameter: float = 0.02, frame=WORLD
):
    """Spheres of one ``diameter`` (m) at points (via-points, contacts)."""
    fm = require_foxglove()
    spheres = [
        fm.SpherePrimitive(pose=_pose(p), size=fm.Vector3(x=diameter, y=diameter, z=diameter), color=_color(rgba))
        for p in points
    ]
    return fm.SceneEntity(timestamp=timestamp(stamp_ns), frame_id=frame, id=entity_id, spheres=spheres)


def scene_update(entities: Sequence) -> object:
    return require_foxglove().SceneUpdate(entities=list(entities))


def frame_transforms(edges: Iterable[tuple[str, str, Sequence[float], Sequence[float]]], stamp_ns: int):
    """FrameTransforms of ``(parent, child, translation (3,) m, rotation quaternion x, y, z, w)`` edges."""
    fm = require_foxglove()
    return fm.FrameTransforms(
        transforms=[
            fm.FrameTransform(
                timestamp=timestamp(stamp_ns),
                parent_frame_id=parent,
                child_frame_id=child,
                translation=fm.Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                rotation=fm.Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
            )
            for parent, child, t, q in edges
        ]
    )


class LiveView:
    """A Foxglove WebSocket server (foxglove-sdk) mirroring every channel an McapLog writes.

    Use as the McapLog's ``mirror``: each channel is declared on first use with the same topic, schema,
    encoding and metadata as in the file, and each message is sent with its log time.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, name: str = "robocell"):
        require_foxglove()
        import foxglove

        self._foxglove = foxglove
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        self._channels: dict[str, object] = {}

    @property
    def port(self) -> int:
        return self.server.port

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    def __call__(
        self,
        topic: str,
        schema_name: str | None,
        schema_encoding: str,
        schema_data: bytes,
        message_encoding: str,
        data: bytes,
        log_time_ns: int,
        metadata: dict[str, str],
    ) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            schema = None
            if schema_name is not None:
                schema = self._foxglove.Schema(name=schema_name, encoding=schema_encoding, data=schema_data)
            channel = self._channels[topic] = self._foxglove.Channel(
                topic, schema=schema, message_encoding=message_encoding, context=self.context, metadata=metadata
            )
        channel.log(data, log_time=log_time_ns)

    def close(self) -> None:
        self.server.stop()
