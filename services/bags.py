"""Demonstrations from ROS bags: rosbag2 (MCAP or sqlite3 storage) and ROS 1 bags, read with ``rosbags``.

No ROS installation is needed: ``rosbags`` reads the storage, takes the message definitions the bag
carries and deserialises CDR (ROS 2) or ROS 1 messages. One topic is read as the demonstrated motion:

- ``geometry_msgs/msg/PoseStamped``: position and orientation (quaternion x, y, z, w);
- ``tf2_msgs/msg/TFMessage``: the transforms from a chosen parent frame to a chosen child frame (one
  edge of the tree as published, not a chain);
- ``sensor_msgs/msg/JointState``: the joint positions (rad or m), in the bag's joint order or the
  order asked for.

Sample times are the header stamps (the bag's receive time when a stamp is zero). One bag holding
several demonstrations is split (:func:`split_by_markers`, :func:`split_by_pauses`):

- by a marker topic (``std_msgs/msg/String`` ``"start"``/``"stop"``, or ``std_msgs/msg/Bool``
  true/false): a demonstration is every sample from a start to the next stop; a start without a stop
  is not a demonstration;
- else by pauses: a pause is a time of at least ``pause_s`` seconds in which the tool moves less than
  ``still_m`` (or no sample arrives at all); the motion between two pauses is one demonstration, from
  the last still sample before it to the first still sample after it.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robocell.lfd.errors import InputError
from robocell.schemas import Demonstration

POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
JOINT_STATE = "sensor_msgs/msg/JointState"
STRING = "std_msgs/msg/String"
BOOL = "std_msgs/msg/Bool"
#: The types a demonstration topic may have (ROS 1 bags name them without ``/msg/``).
MOTION_TYPES = (POSE_STAMPED, TF_MESSAGE, JOINT_STATE)
MARKER_TYPES = (STRING, BOOL)
#: Marker texts (case-insensitive) that open and close a demonstration.
#: How many of a TFMessage topic's edges an error lists at most.
MAX_EDGES_TOLD = 20
START_WORDS = frozenset({"start", "begin"})
STOP_WORDS = frozenset({"stop", "end"})

DEFAULT_PAUSE_S = 1.0
DEFAULT_STILL_M = 1e-3
#: A motion segment shorter than this many samples is not a demonstration.
MIN_SAMPLES = 2

ROSBAGS_MISSING = "reading ROS bags needs the ros2 extra: pip install 'robocell[ros2]' (the rosbags package)"


def require_rosbags():
    """The ``rosbags`` package, or an InputError saying how to install it."""
    try:
        import rosbags
    except ImportError:
        raise InputError(ROSBAGS_MISSING, field="extra", value="ros2") from None
    return rosbags


def ros2_type(msgtype: str) -> str:
    """``pkg/Type`` (ROS 1) or ``pkg/msg/Type`` (ROS 2) -> ``pkg/msg/Type``."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else msgtype


def is_ros_bag(path: str | Path) -> bool:
    """Whether ``path`` is a ROS bag: a ROS 1 ``.bag``, a rosbag2 directory (metadata.yaml), a ``.db3``, or
    an MCAP file whose profile is ``ros1``/``ros2`` (robocell's own MCAP files have profile ``robocell``)."""
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    if path.suffix in (".bag", ".db3"):
        return path.is_file()
    if path.suffix == ".mcap" and path.is_file():
        from mcap.reader import make_reader

        try:
            with path.open("rb") as stream:
                return make_reader(stream).get_header().profile in ("ros1", "ros2")
        except Exception:
            return False
    return False


@dataclass(frozen=True)
class Track:
    """The samples of the motion topic: times (N,) s since the epoch, values (N, D), orientations (N, 4)
    quaternions x, y, z, w or None, and the names of the D coordinates."""

    times: np.ndarray
    values: np.ndarray
    orientations: np.ndarray | None
    names: tuple[str, ...]
    space: str  # "cartesian" (m) or "joint" (rad or m)
    frame: str | None = None  # the poses' header.frame_id (PoseStamped), when they name one

    def part(self, first: int, last: int) -> Track:
        """Samples ``first..last`` inclusive."""
        sl = slice(first, last + 1)
        quats = None if self.orientations is None else self.orientations[sl]
        return Track(self.times[sl], self.values[sl], quats, self.names, self.space, self.frame)


def _stamp_s(header, receive_ns: int) -> float:
    stamp = header.stamp
    stamp_ns = int(stamp.sec) * 1_000_000_000 + int(getattr(stamp, "nanosec", getattr(stamp, "nsec", 0)))
    return (stamp_ns if stamp_ns > 0 else receive_ns) * 1e-9


def _frame(name: str) -> str:
    return name.lstrip("/")


def _pose_rows(msg, receive_ns: int):
    pose = msg.pose
    p, q = pose.position, pose.orientation
    yield _stamp_s(msg.header, receive_ns), [p.x, p.y, p.z], [q.x, q.y, q.z, q.w]


def _tf_rows(msg, receive_ns: int, parent: str, child: str):
    for transform in msg.transforms:
        if _frame(transform.header.frame_id) == parent and _frame(transform.child_frame_id) == child:
            t, q = transform.transform.translation, transform.transform.rotation
            yield _stamp_s(transform.header, receive_ns), [t.x, t.y, t.z], [q.x, q.y, q.z, q.w]


def read_track(
    path: str | Path,
    topic: str,
    *,
    frames: tuple[str, str] | None = None,
    joints: Iterable[str] | None = None,
) -> tuple[Track, list[tuple[float, str | None, str | None, str]], str]:
    """The motion of ``topic`` in the bag at ``path``, sorted by time.

    Parameters
    ----------
    frames : (parent, child)
        For a TFMessage topic: which transform to follow (required there).
    joints : names
        For a JointState topic: the joints, in this order (default: the first message's order).

    Returns
    -------
    (track, markers, msgtype): markers are (the bag's receive time, s since the epoch; word and skill of
    :func:`parse_marker`; topic) of every String or Bool message of any topic; msgtype the topic's ROS 2
    type name.

    Raises
    ------
    InputError
        Missing topic (the bag's topics named), unsupported type, no sample of the chosen frames/joints,
        an unreadable bag.
    """
    require_rosbags()
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
    except Exception as exc:
        raise InputError(f"{path} is not a readable ROS bag: {exc}", field="path", value=str(path)) from None
    rows: list[tuple[float, list[float], list[float] | None]] = []
    pose_frames: set[str] = set()
    tf_edges: set[tuple[str, str]] = set()  # the (parent, child) edges a TFMessage topic holds, to tell
    joint_order = list(joints) if joints is not None else None
    try:
        with reader:
            connections = [c for c in reader.connections if c.topic == topic]
            if not connections:
                topics = ", ".join(f"{c.topic} ({ros2_type(c.msgtype)})" for c in reader.connections)
                raise InputError(f"{path.name} has no topic {topic!r}; it has {topics}", field="topic", value=topic)
            msgtype = ros2_type(connections[0].msgtype)
            if msgtype not in MOTION_TYPES:
                raise InputError(
                    f"topic {topic} is {msgtype}; a demonstration topic is one of {', '.join(MOTION_TYPES)}",
                    field="topic",
                    value=msgtype,
                )
            if msgtype == TF_MESSAGE and frames is None:
                raise InputError(
                    f"topic {topic} is a TFMessage: give the parent and child frames (--frames PARENT CHILD)",
                    field="frames",
                    value=None,
                )
            if msgtype != TF_MESSAGE and frames is not None:  # before any message is read
                raise InputError(
                    f"--frames PARENT CHILD chooses a transform of a TFMessage topic; {topic} is {msgtype}",
                    field="frames",
                    value=list(frames),
                )
            for connection, receive_ns, raw in reader.messages(connections=connections):
                msg = reader.deserialize(raw, connection.msgtype)
                if msgtype == POSE_STAMPED:
                    rows.extend(_pose_rows(msg, receive_ns))
                    pose_frames.add(_frame(msg.header.frame_id))
                elif msgtype == TF_MESSAGE:
                    rows.extend(_tf_rows(msg, receive_ns, _frame(frames[0]), _frame(frames[1])))
                    if len(tf_edges) < MAX_EDGES_TOLD:
                        tf_edges.update((_frame(t.header.frame_id), _frame(t.child_frame_id)) for t in msg.transforms)
                else:
                    if joint_order is None:
                        joint_order = list(msg.name)
                    index = {name: i for i, name in enumerate(msg.name)}
                    missing = [name for name in joint_order if name not in index]
                    if missing:
                        raise InputError(
                            f"a JointState on {topic} lacks joints {missing} (it has {list(msg.name)})",
                            field="joints",
                            value=missing,
                        )
                    position = np.asarray(msg.position, dtype=float)
                    if position.size != len(msg.name):  # velocities or efforts only
                        raise InputError(
                            f"a JointState on {topic} has {position.size} positions for its {len(msg.name)} joints",
                            field="position",
                            value=int(position.size),
                        )
                    rows.append((_stamp_s(msg.header, receive_ns), position[[index[n] for n in joint_order]], None))
            marker_connections = [c for c in reader.connections if ros2_type(c.msgtype) in MARKER_TYPES]
            markers = (
                [
                    (receive_ns * 1e-9, *_marker(reader.deserialize(raw, c.msgtype), ros2_type(c.msgtype)), c.topic)
                    for c, receive_ns, raw in reader.messages(connections=marker_connections)
                ]
                if marker_connections
                else []
            )  # no connections given: the reader yields every message
    except InputError:
        raise
    except Exception as exc:  # the reader's own errors: a corrupt file, unknown definitions
        raise InputError(f"{path.name}: {type(exc).__name__}: {exc}", field="path", value=str(path)) from None
    if len(pose_frames) > 1:  # positions in two frames are no one motion
        raise InputError(
            f"the poses on {topic} in {path.name} are in frames {sorted(pose_frames)}: a demonstration's poses "
            "must share one frame_id",
            field="topic",
            value=topic,
        )
    if len(rows) < MIN_SAMPLES:
        what = f"frames {frames[0]} -> {frames[1]}" if msgtype == TF_MESSAGE else "samples"
        told = f"{topic} in {path.name} has {len(rows)} {what}"
        if msgtype == TF_MESSAGE:  # --frames names one published edge, not a chain: say which edges there are
            told += f"; its edges: {', '.join(f'{a} -> {b}' for a, b in sorted(tf_edges)) or 'none'}"
        raise InputError(told, field="topic", value=topic)
    rows.sort(key=lambda row: row[0])
    rows = [row for k, row in enumerate(rows) if k == 0 or row[0] > rows[k - 1][0]]  # one sample per stamp
    times = np.array([r[0] for r in rows])
    values = np.array([r[1] for r in rows], dtype=float)
    _check_finite(values, "positions", topic, path, times)
    if msgtype == JOINT_STATE:
        track = Track(times, values, None, tuple(joint_order), "joint")
    else:
        quats = np.array([r[2] for r in rows], dtype=float)
        _check_finite(quats, "orientations", topic, path, times)
        if not quats.any():  # all (0, 0, 0, 0): a position-only topic (ROS 1's default Quaternion)
            quats = None
        frame = next(iter(pose_frames), None) or None  # an empty frame_id names none
        track = Track(times, values, quats, ("x", "y", "z"), "cartesian", frame)
    return track, markers, msgtype


def _check_finite(values: np.ndarray, field: str, topic: str, path: Path, times: np.ndarray) -> None:
    """Refuse a sample (a row of ``values``) with a NaN or an infinity before the track is split (a NaN
    would hide the pauses), naming the sample and its time."""
    bad = np.flatnonzero(~np.isfinite(values).all(axis=1))
    if bad.size:
        i = int(bad[0])
        raise InputError(
            f"{topic} in {path.name}: sample {i} (t = {times[i]:.3f} s) is not finite, {values[i].tolist()} "
            f"({bad.size} such samples)",
            field=f"{field}[{i}]",
            value=values[i].tolist(),
        )


def marker_word(text: str) -> str | None:
    """``"start"``, ``"stop"`` or None (another text) of a marker's first word, case and spaces ignored."""
    return parse_marker(text)[0]


def parse_marker(text: str) -> tuple[str | None, str | None]:
    """(word, skill) of a marker's text ``"start [<skill>]"`` or ``"stop"``: the word ``"start"``, ``"stop"`` or
    None (another first word, case ignored), and the second word as it is (None when there is none), the
    skill the ROS 2 bridge's ``start <skill>`` names."""
    words = text.split()
    word = words[0].lower() if words else ""
    word = "start" if word in START_WORDS else "stop" if word in STOP_WORDS else None
    return word, words[1] if len(words) > 1 else None


def _marker(msg, msgtype: str) -> tuple[str | None, str | None]:
    """(word, skill) of a String (:func:`parse_marker`) or Bool (true = start, false = stop) marker message."""
    if msgtype == BOOL:
        return ("start" if msg.data else "stop"), None
    return parse_marker(str(msg.data))


def marker_intervals(markers: Iterable[tuple[float, str | None]]) -> list[tuple[float, float]]:
    """(start, stop) times of the start/stop pairs, in time order: a start opens (a second start while
    open is ignored), the next stop closes; a stop with nothing open and a start never closed are dropped.
    """
    intervals, opened = [], None
    for stamp, word in sorted(markers, key=lambda m: m[0]):
        if word == "start" and opened is None:
            opened = stamp
        elif word == "stop" and opened is not None:
            intervals.append((opened, stamp))
            opened = None
    return intervals


def split_by_markers(times: np.ndarray, intervals: list[tuple[float, float]]) -> list[tuple[int, int]]:
    """(first, last) sample indices inside each (start, stop) interval, both ends included; intervals
    with fewer than MIN_SAMPLES samples are left out."""
    parts = []
    for start, stop in intervals:
        inside = np.flatnonzero((times >= start) & (times <= stop))
        if len(inside) >= MIN_SAMPLES:
            parts.append((int(inside[0]), int(inside[-1])))
    return parts


def split_by_pauses(
    times: np.ndarray, values: np.ndarray, pause_s: float = DEFAULT_PAUSE_S, still_m: float = DEFAULT_STILL_M
) -> list[tuple[int, int]]:
    """(first, last) sample indices of each motion between pauses (the module docstring's rule).

    Parameters
    ----------
    times : (N,) s, non-decreasing. values : (N, D). pause_s : s, > 0. still_m : same unit as values, >= 0.

    A run of samples all within ``still_m`` (Euclidean) of the run's first sample, lasting at least
    ``pause_s``, or a gap of at least ``pause_s`` between two samples, is a pause. A motion that never
    leaves ``still_m`` of its first sample is not a demonstration.
    """
    if pause_s <= 0:
        raise InputError(f"pause must be > 0 s, got {pause_s}", field="pause_s", value=pause_s)
    n = len(times)
    pauses: list[tuple[int, int]] = []  # (first still sample, last still sample)
    i = 0
    while i < n:
        j = i
        while j + 1 < n and np.linalg.norm(values[j + 1] - values[i]) <= still_m and times[j + 1] - times[j] < pause_s:
            j += 1
        if j > i and times[j] - times[i] >= pause_s:
            pauses.append((i, j))
        if j + 1 < n and times[j + 1] - times[j] >= pause_s:
            pauses.append((j, j + 1))
        i = j + 1
    bounds = [(-1, 0), *pauses, (n - 1, n)]
    parts = []
    for (_, start), (end, _) in zip(bounds, bounds[1:]):
        if end - start + 1 >= MIN_SAMPLES:
            segment = values[start : end + 1]
            if np.linalg.norm(segment - segment[0], axis=1).max() > still_m:
                parts.append((start, end))
    return parts


def demonstrations_from_bag(
    path: str | Path,
    skill: str,
    topic: str,
    *,
    frames: tuple[str, str] | None = None,
    joints: Iterable[str] | None = None,
    marker_topic: str | None = None,
    pause_s: float | None = DEFAULT_PAUSE_S,
    still_m: float = DEFAULT_STILL_M,
) -> list[Demonstration]:
    """The demonstrations of ``topic`` in a ROS bag, split by ``marker_topic`` or by pauses
    (``pause_s`` None: the whole topic is one demonstration). Demo ids are ``<bag stem>-<n>``, times
    start at 0 s; the metadata names the bag, topic, type, frames or joints.
    """
    path = Path(path)
    track, markers, msgtype = read_track(path, topic, frames=frames, joints=joints)
    if marker_topic is not None:
        # A marker naming another skill (the bridge's "start <skill>") is another skill's demonstration.
        on_topic = [(t, word) for t, word, named, where in markers if where == marker_topic and named in (None, skill)]
        if not on_topic:
            raise InputError(
                f"{path.name} has no start/stop message on {marker_topic!r}", field="marker_topic", value=marker_topic
            )
        parts = split_by_markers(track.times, marker_intervals(on_topic))
        rule = f"markers on {marker_topic}"
    elif pause_s is not None:
        parts = split_by_pauses(track.times, track.values, pause_s, still_m)
        rule = f"pauses of {pause_s:g} s within {still_m:g}"
    else:
        parts, rule = [(0, len(track.times) - 1)], "whole topic"
    if not parts:
        told = f"{topic} in {path.name} holds no demonstration ({rule})"
        if marker_topic is not None:  # most often two clocks: stamps of another clock than the bag's receive times
            marks = [stamp for stamp, _word in on_topic]
            told += (
                f": the samples are stamped {track.times[0]:.3f}..{track.times[-1]:.3f} s (header stamps), the "
                f"markers {min(marks):.3f}..{max(marks):.3f} s (the bag's receive times); no start-stop interval "
                f"holds {MIN_SAMPLES} samples"
            )
        raise InputError(told, field="topic", value=topic)
    stem = path.stem if path.is_file() else path.name
    demos = []
    for n, (first, last) in enumerate(parts, start=1):
        part = track.part(first, last)
        metadata = {"bag": path.name, "topic": topic, "type": msgtype, "split": rule, "space": track.space}
        if frames is not None:  # a TFMessage's edge (read_track refuses frames for other types)
            metadata["frames"] = f"{frames[0]} -> {frames[1]}"
        if track.frame is not None:
            metadata["frame"] = track.frame
        if track.space == "joint":
            metadata["joints"] = ",".join(track.names)
        fields = {
            "skill": skill,
            "demo_id": f"{stem}-{n}",
            "times": (part.times - part.times[0]).tolist(),
            "positions": part.values.tolist(),
            "orientations": None if part.orientations is None else part.orientations.tolist(),
            "source": f"rosbag:{path.name}{topic}",
            "metadata": metadata,
        }
        try:
            demos.append(Demonstration.from_data(fields))
        except InputError as exc:  # a NaN joint, a zero quaternion among unit ones: say which demonstration
            raise InputError(
                f"{fields['demo_id']} ({topic} in {path.name}): {exc.message}", field=exc.field, value=exc.value
            ) from None
    return demos
