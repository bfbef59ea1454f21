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
#: The channel of the whole scene (foxglove.SceneUpdate), in run logs and recordings alike.
SCENE_TOPIC = "/cell/scene"
#: How many standard deviations the band spheres span on each side of the mean.
BAND_SIGMAS = 2.0
#: Colours (rgba) of the scene's parts.
SCENE_COLORS = {
    "table": (0.6, 0.45, 0.3, 1.0),
    "pedestal": (0.3, 0.3, 0.3, 1.0),
    "objects": (0.2, 0.7, 0.3, 1.0),
    "container": (0.2, 0.4, 0.8, 1.0),
    "obstacles": (0.95, 0.75, 0.1, 1.0),
    "estimated_obstacles": (0.0, 0.8, 0.9, 0.45),  # translucent cyan: the true box shows through
    "nominal": (0.1, 0.5, 1.0, 1.0),
    "recovery": (0.9, 0.2, 0.6, 1.0),
    "via_points": (0.0, 0.0, 0.0, 1.0),
    "contacts": (1.0, 0.0, 0.0, 1.0),
    "executed": (0.4, 0.4, 0.4, 1.0),
    "demonstrations": (0.55, 0.55, 0.55, 0.8),
}


def foxglove_available() -> bool:
    try:
        import foxglove.messages  # noqa: F401
    except ImportError:
        return False
    return True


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


def xyz(point: Sequence[float]) -> tuple[float, float, float]:
    """The first three coordinates of a point (m), zeros for the axes a lower-dimensional skill lacks."""
    values = [float(v) for v in list(point)[:3]]
    return (*values, *[0.0] * (3 - len(values)))


def _pose(position: Sequence[float], yaw: float = 0.0):
    fm = require_foxglove()
    x, y, z = xyz(position)
    return fm.Pose(
        position=fm.Vector3(x=x, y=y, z=z),
        orientation=fm.Quaternion(x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2))),
    )


def box_entity(
    entity_id: str, boxes: Iterable[tuple], stamp_ns: int, frame: str = WORLD, metadata: dict[str, str] | None = None
):
    """A SceneEntity of boxes ``(size (3,) m, centre (3,) m, yaw rad, rgba (4,))``; ``metadata`` becomes the
    entity's key-value pairs (shown by Foxglove's 3D panel when an entity is picked)."""
    fm = require_foxglove()
    cubes = [
        fm.CubePrimitive(pose=_pose(centre, yaw), size=fm.Vector3(x=size[0], y=size[1], z=size[2]), color=_color(rgba))
        for size, centre, yaw, rgba in boxes
    ]
    pairs = [fm.KeyValuePair(key=k, value=v) for k, v in (metadata or {}).items()]
    return fm.SceneEntity(timestamp=timestamp(stamp_ns), frame_id=frame, id=entity_id, cubes=cubes, metadata=pairs)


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
    points = [fm.Point3(x=x, y=y, z=z) for x, y, z in map(xyz, np.asarray(mean))]
    line = fm.LinePrimitive(
        type=fm.LinePrimitiveLineType.LineStrip,
        pose=_pose((0, 0, 0)),
        thickness=0.004,
        color=_color(rgba),
        points=points,
    )
    spheres = []
    if covariance is not None:
        std = np.sqrt(np.maximum(np.diagonal(np.asarray(covariance), axis1=1, axis2=2), 0.0))
        band = (*rgba[:3], 0.15)
        for i in range(0, len(points), max(1, band_every)):
            size = 2 * BAND_SIGMAS * np.array(xyz(std[i]))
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


def recording_entities(message, stamp_ns: int) -> dict[str, object]:
    """Scene entities (by id) that show a robocell message seen on the wire in the 3D panel.

    A demonstration is a grey line, a recovery request its via-point positions, a recovery path its mean
    and band, an anomaly its detection point and contacts; other messages show nothing. Ids name the
    skill (and demo or robot), so a later message of the same thing replaces the earlier one.
    """
    from robocell.schemas import AnomalyEvent, Demonstration, RecoveryPath, RecoveryRequest

    c = SCENE_COLORS
    if isinstance(message, Demonstration):
        entity_id = f"demonstration/{message.skill}/{message.demo_id}"
        return {entity_id: path_entity(entity_id, np.asarray(message.positions), None, stamp_ns, c["demonstrations"])}
    if isinstance(message, RecoveryRequest):
        entity_id = f"via_points/{message.skill}"
        positions = [v.position for v in message.via_points if v.position is not None]
        return {entity_id: points_entity(entity_id, positions, stamp_ns, c["via_points"])}
    if isinstance(message, RecoveryPath):
        entity_id = f"recovery_path/{message.skill}"
        return {
            entity_id: path_entity(
                entity_id, message.mean_array(), message.covariance_array(), stamp_ns, c["recovery"], band_every=5
            )
        }
    if isinstance(message, AnomalyEvent):
        detected, contacts = f"anomaly/{message.robot}", f"contacts/{message.robot}"
        return {
            detected: points_entity(detected, [message.position], stamp_ns, c["obstacles"], diameter=0.03),
            contacts: points_entity(contacts, message.contact_points, stamp_ns, c["contacts"]),
        }
    return {}


def scene_update(entities: Sequence) -> object:
    return require_foxglove().SceneUpdate(entities=list(entities))


class Scene:
    """The entities shown so far, by id; each update logs the whole scene, so a late viewer sees all."""

    def __init__(self, log):
        self._log = log  # a services.mcap_files.McapLog
        self._entities: dict[str, object] = {}

    def update(self, entities: dict[str, object], stamp_ns: int) -> None:
        """Add or replace ``entities`` (by id) and log the scene on SCENE_TOPIC at ``stamp_ns``."""
        if not entities:
            return
        self._entities.update(entities)
        self._log.log_foxglove(SCENE_TOPIC, scene_update(list(self._entities.values())), stamp_ns)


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
