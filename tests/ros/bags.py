"""Write real ROS bags with rosbags for the tests: rosbag2 (MCAP, sqlite3) and ROS 1."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from robocell.services.bags import BOOL, JOINT_STATE, POSE_STAMPED, STRING, TF_MESSAGE


def _time(types, t: float):
    sec = int(np.floor(t))
    return types["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)))


def _header(store, t: float, frame: str, ros1: bool):
    types = store.types
    if ros1:
        return types["std_msgs/msg/Header"](seq=0, stamp=_time(types, t), frame_id=frame)
    return types["std_msgs/msg/Header"](stamp=_time(types, t), frame_id=frame)


def pose_stamped(store, t: float, position, quaternion=(0.0, 0.0, 0.0, 1.0), frame="base_link", ros1=False):
    types = store.types
    pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](*[float(v) for v in position]),
        orientation=types["geometry_msgs/msg/Quaternion"](*[float(v) for v in quaternion]),
    )
    return types[POSE_STAMPED](header=_header(store, t, frame, ros1), pose=pose)


def tf_message(store, t: float, edges: dict[tuple[str, str], tuple], ros1=False):
    """A TFMessage of ``{(parent, child): (translation, rotation)}``."""
    types = store.types
    transforms = [
        types["geometry_msgs/msg/TransformStamped"](
            header=_header(store, t, parent, ros1),
            child_frame_id=child,
            transform=types["geometry_msgs/msg/Transform"](
                translation=types["geometry_msgs/msg/Vector3"](*[float(v) for v in translation]),
                rotation=types["geometry_msgs/msg/Quaternion"](*[float(v) for v in rotation]),
            ),
        )
        for (parent, child), (translation, rotation) in edges.items()
    ]
    return types[TF_MESSAGE](transforms=transforms)


def joint_state(store, t: float, names, positions, ros1=False):
    return store.types[JOINT_STATE](
        header=_header(store, t, "", ros1),
        name=list(names),
        position=np.asarray(positions, dtype=np.float64),
        velocity=np.zeros(0),
        effort=np.zeros(0),
    )


def marker(store, word: str | bool):
    if isinstance(word, bool):
        return store.types[BOOL](data=word)
    return store.types[STRING](data=word)


def write_bag(path: Path, messages: list[tuple[str, str, float, object]], kind: str = "mcap") -> Path:
    """Write ``(topic, msgtype, receive time s, message)`` rows; kind ``mcap``/``sqlite3`` (rosbag2, a
    directory) or ``ros1`` (a .bag file). Returns the bag's path."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    ros1 = kind == "ros1"
    store = store_for(kind)
    if ros1:
        writer = Writer1(path)
    else:
        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
    connections = {}
    with writer:
        for topic, msgtype, stamp, message in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            data = store.serialize_ros1(message, msgtype) if ros1 else store.serialize_cdr(message, msgtype)
            writer.write(connections[topic], int(round(stamp * 1e9)), data)
    return path


def store_for(kind: str):
    """The typestore to build messages of a bag ``kind`` with (ROS 1's lacks tf2_msgs: added here)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    if kind != "ros1":
        return get_typestore(Stores.ROS2_HUMBLE)
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF_MESSAGE))
    return store
