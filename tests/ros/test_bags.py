"""Demonstrations from real ROS bags written with rosbags: rosbag2 (MCAP, sqlite3) and ROS 1."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robocell.cli import main
from robocell.lfd.errors import InputError
from robocell.services.bags import (
    JOINT_STATE,
    POSE_STAMPED,
    STRING,
    TF_MESSAGE,
    marker_intervals,
    split_by_pauses,
)
from robocell.services.importer import demonstrations_from_path
from tests.helpers import running_stack
from tests.ros.bags import joint_state, marker, pose_stamped, store_for, tf_message, write_bag

T0 = 1_700_000_000.0  # header stamps in seconds since the epoch
KINDS = ("mcap", "sqlite3", "ros1")


def reach(n: int, offset: float) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)
    return np.stack([0.3 * s + offset, 0.1 * np.sin(np.pi * s), 0.2 + 0.05 * s], axis=1)


def quaternion(angle: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, float(np.sin(angle / 2)), float(np.cos(angle / 2)))


def two_reaches_with_a_pause(kind: str):
    """(rows, expected positions per demo): two 20-sample reaches at 10 Hz, 2 s still in between."""
    store, ros1 = store_for(kind), kind == "ros1"
    first, second = reach(20, 0.0), reach(20, 0.5)
    held = np.repeat(first[-1:], 20, axis=0)  # holds at the first reach's end for 2 s
    rows = []
    for i, p in enumerate(np.concatenate([first, held, second])):
        t = T0 + 0.1 * i
        rows.append(("/tool_pose", POSE_STAMPED, t, pose_stamped(store, t, p, quaternion(0.1 * i), ros1=ros1)))
    return rows, (first, second)


@pytest.mark.parametrize("kind", KINDS)
def test_pose_bag_splits_at_the_pause_into_demonstrations(tmp_path, kind):
    rows, (first, second) = two_reaches_with_a_pause(kind)
    bag = write_bag(tmp_path / ("demos.bag" if kind == "ros1" else "demos"), rows, kind)
    demos = demonstrations_from_path(bag, "pick", topic="/tool_pose")
    assert [d.demo_id for d in demos] == ["demos-1", "demos-2"]
    # the first demo ends at the pause's first still sample: its positions are the reach itself
    np.testing.assert_allclose(demos[0].positions_array(), first, atol=1e-12)
    # the second begins at the pause's last still sample, then the second reach
    np.testing.assert_allclose(demos[1].positions_array()[1:], second, atol=1e-12)
    for demo in demos:
        assert demo.times[0] == 0.0 and demo.metadata["type"] == POSE_STAMPED
        assert demo.metadata["frame"] == "base_link"  # the poses' header.frame_id
        assert np.allclose(np.diff(demo.times), 0.1, atol=1e-6)
    np.testing.assert_allclose(demos[0].orientations[5], quaternion(0.5), atol=1e-9)


def test_poses_in_two_frames_and_frames_for_a_pose_topic_are_refused(tmp_path):
    rows, _ = two_reaches_with_a_pause("mcap")
    store = store_for("mcap")
    topic, kind, t, _msg = rows[5]
    rows[5] = (topic, kind, t, pose_stamped(store, t, (0.1, 0.0, 0.2), frame="camera_link"))
    bag = write_bag(tmp_path / "mixed", rows, "mcap")
    with pytest.raises(InputError) as mixed:
        demonstrations_from_path(bag, "pick", topic="/tool_pose")
    assert mixed.value.field == "topic" and "['base_link', 'camera_link']" in str(mixed.value)
    one_frame = write_bag(tmp_path / "one", two_reaches_with_a_pause("mcap")[0], "mcap")
    with pytest.raises(InputError) as frames:
        demonstrations_from_path(one_frame, "pick", topic="/tool_pose", frames=("world", "tool"))
    assert frames.value.field == "frames" and "TFMessage" in str(frames.value)


def test_a_rosbag2_folder_without_its_metadata_names_the_bag_file_to_import(tmp_path):
    rows, _ = two_reaches_with_a_pause("mcap")
    bag = write_bag(tmp_path / "demos", rows, "mcap")
    (bag / "metadata.yaml").unlink()
    (storage,) = bag.iterdir()
    with pytest.raises(InputError, match=f"no metadata.yaml, but {storage.name}: import the bag file itself") as info:
        demonstrations_from_path(bag, "pick", topic="/tool_pose")
    assert (info.value.field, info.value.value) == ("path", str(bag))
    assert len(demonstrations_from_path(storage, "pick", topic="/tool_pose")) == 2


def test_bare_rosbag2_mcap_file_and_whole_topic(tmp_path):
    rows, (first, _) = two_reaches_with_a_pause("mcap")
    bag = write_bag(tmp_path / "demos", rows[:20], "mcap")
    (mcap_file,) = bag.glob("*.mcap")
    (demo,) = demonstrations_from_path(mcap_file, "pick", topic="/tool_pose", pause_s=None)
    np.testing.assert_allclose(demo.positions_array(), first, atol=1e-12)


@pytest.mark.parametrize("kind", ("mcap", "ros1"))
def test_tf_bag_follows_the_chosen_edge(tmp_path, kind):
    store, ros1 = store_for(kind), kind == "ros1"
    path = reach(15, 0.0)
    rows = []
    for i, p in enumerate(path):
        t = T0 + 0.1 * i
        edges = {("world", "base_link"): ((1.0, 2.0, 3.0), (0, 0, 0, 1)), ("base_link", "tool"): (p, quaternion(i))}
        rows.append(("/tf", TF_MESSAGE, t, tf_message(store, t, edges, ros1=ros1)))
    bag = write_bag(tmp_path / ("tf.bag" if ros1 else "tf"), rows, kind)
    (demo,) = demonstrations_from_path(bag, "pick", topic="/tf", frames=("base_link", "/tool"))
    np.testing.assert_allclose(demo.positions_array(), path, atol=1e-12)
    np.testing.assert_allclose(demo.orientations[3], quaternion(3), atol=1e-12)
    assert demo.metadata["frames"] == "base_link -> /tool"
    with pytest.raises(InputError, match="frames") as info:
        demonstrations_from_path(bag, "pick", topic="/tf")
    assert info.value.field == "frames"
    with pytest.raises(
        InputError, match="0 frames tool -> base_link; its edges: base_link -> tool, world -> base_link$"
    ):
        demonstrations_from_path(bag, "pick", topic="/tf", frames=("tool", "base_link"))


def test_joint_state_bag_in_the_asked_joint_order(tmp_path):
    store = store_for("sqlite3")
    q = reach(12, 0.0)
    rows = [
        ("/joint_states", JOINT_STATE, T0 + 0.05 * i, joint_state(store, T0 + 0.05 * i, ["j1", "j2", "j3"], q[i]))
        for i in range(len(q))
    ]
    bag = write_bag(tmp_path / "joints", rows, "sqlite3")
    (demo,) = demonstrations_from_path(bag, "pick", topic="/joint_states", joints=["j3", "j1"])
    np.testing.assert_allclose(demo.positions_array(), q[:, [2, 0]], atol=1e-12)
    assert demo.metadata["space"] == "joint" and demo.metadata["joints"] == "j3,j1"
    assert demo.orientations is None
    with pytest.raises(InputError, match="lacks joints") as info:
        demonstrations_from_path(bag, "pick", topic="/joint_states", joints=["j9"])
    assert info.value.value == ["j9"]


@pytest.mark.parametrize("word", ("text", "bool"))
def test_marker_topic_splits_start_to_stop(tmp_path, word):
    store = store_for("mcap")
    path = reach(60, 0.0)
    rows = [
        ("/tool_pose", POSE_STAMPED, T0 + 0.1 * i, pose_stamped(store, T0 + 0.1 * i, p)) for i, p in enumerate(path)
    ]
    opened = (lambda: marker(store, "start")) if word == "text" else (lambda: marker(store, True))
    closed = (lambda: marker(store, "stop")) if word == "text" else (lambda: marker(store, False))
    msgtype = STRING if word == "text" else "std_msgs/msg/Bool"
    for start, stop in ((0.95, 2.05), (3.0, 4.45)):
        rows.append(("/demo_marker", msgtype, T0 + start, opened()))
        rows.append(("/demo_marker", msgtype, T0 + stop, closed()))
    rows.append(("/demo_marker", msgtype, T0 + 5.2, opened()))  # never closed: not a demonstration
    bag = write_bag(tmp_path / "marked", sorted(rows, key=lambda r: r[2]), "mcap")
    demos = demonstrations_from_path(bag, "pick", topic="/tool_pose", marker_topic="/demo_marker")
    assert len(demos) == 2
    np.testing.assert_allclose(demos[0].positions_array(), path[10:21], atol=1e-12)
    np.testing.assert_allclose(demos[1].positions_array(), path[30:45], atol=1e-12)
    with pytest.raises(InputError, match="no start/stop message") as info:
        demonstrations_from_path(bag, "pick", topic="/tool_pose", marker_topic="/nothing")
    assert info.value.field == "marker_topic"


def test_the_bridges_start_skill_markers_split_by_skill(tmp_path):
    # A bag recorded from the ROS 2 bridge's own topics: its markers are "start <skill>" and "stop". Each
    # import takes the intervals of its own skill (and those naming none); they were all refused as no marker.
    store = store_for("mcap")
    path = reach(60, 0.0)
    rows = [
        ("/tool_pose", POSE_STAMPED, T0 + 0.1 * i, pose_stamped(store, T0 + 0.1 * i, p)) for i, p in enumerate(path)
    ]
    for start, stop, text in ((0.95, 2.05, "start pick"), (3.0, 4.45, "Start place"), (4.8, 5.5, "begin")):
        rows.append(("/demo_marker", STRING, T0 + start, marker(store, text)))
        rows.append(("/demo_marker", STRING, T0 + stop, marker(store, "stop")))
    bag = write_bag(tmp_path / "bridge", sorted(rows, key=lambda r: r[2]), "mcap")
    picks = demonstrations_from_path(bag, "pick", topic="/tool_pose", marker_topic="/demo_marker")
    places = demonstrations_from_path(bag, "place", topic="/tool_pose", marker_topic="/demo_marker")
    assert [len(d.times) for d in picks] == [11, 8] and [len(d.times) for d in places] == [15, 8]
    np.testing.assert_allclose(picks[0].positions_array(), path[10:21], atol=1e-12)
    np.testing.assert_allclose(places[0].positions_array(), path[30:45], atol=1e-12)


def test_bad_values_in_a_bag_are_refused_naming_the_demonstration_and_field(tmp_path):
    store = store_for("mcap")
    path = reach(12, 0.0)

    def poses(quaternions):
        rows = [
            ("/tool_pose", POSE_STAMPED, T0 + 0.1 * i, pose_stamped(store, T0 + 0.1 * i, p, q))
            for i, (p, q) in enumerate(zip(path, quaternions, strict=True))
        ]
        return write_bag(tmp_path / f"poses{len(list(tmp_path.iterdir()))}", rows, "mcap")

    # All-zero quaternions (ROS 1's default Quaternion) are a position-only topic ...
    (demo,) = demonstrations_from_path(poses([(0.0, 0.0, 0.0, 0.0)] * 12), "pick", topic="/tool_pose", pause_s=None)
    assert demo.orientations is None
    np.testing.assert_allclose(demo.positions_array(), path, atol=1e-12)
    # ... one among unit ones is refused by the demonstration's check, naming it (it was a traceback).
    with pytest.raises(
        InputError, match=r"poses\d-1 \(/tool_pose in poses\d\): Demonstration: orientations\[4\]"
    ) as info:
        demonstrations_from_path(
            poses([(0.0, 0.0, 0.0, 1.0)] * 4 + [(0.0, 0.0, 0.0, 0.0)] + [(0.0, 0.0, 0.0, 1.0)] * 7),
            "pick",
            topic="/tool_pose",
            pause_s=None,
        )
    assert info.value.field.startswith("orientations")
    joints = reach(12, 0.0)
    joints[3, 1] = np.nan
    nan_rows = [
        ("/joint_states", JOINT_STATE, T0 + 0.05 * i, joint_state(store, T0 + 0.05 * i, ["j1", "j2", "j3"], q))
        for i, q in enumerate(joints)
    ]
    with pytest.raises(InputError, match=r"/joint_states in nan: sample 3 \(t = .*\) is not finite") as info:
        demonstrations_from_path(write_bag(tmp_path / "nan", nan_rows, "mcap"), "pick", topic="/joint_states")
    assert info.value.field == "positions[3]"
    empty = [
        ("/joint_states", JOINT_STATE, T0 + 0.05 * i, joint_state(store, T0 + 0.05 * i, ["j1", "j2"], []))
        for i in range(12)
    ]
    with pytest.raises(InputError, match="has 0 positions for its 2 joints") as info:
        demonstrations_from_path(write_bag(tmp_path / "empty", empty, "mcap"), "pick", topic="/joint_states")
    assert (info.value.field, info.value.value) == ("position", 0)


def test_markers_on_another_clock_than_the_stamps_are_told_with_both_ranges(tmp_path):
    store = store_for("mcap")
    sim = 12.0  # poses stamped by a simulated clock from 12 s, markers received on the bag's wall clock
    rows = [
        ("/tool_pose", POSE_STAMPED, T0 + 0.1 * i, pose_stamped(store, sim + 0.1 * i, p))
        for i, p in enumerate(reach(30, 0.0))
    ]
    rows += [
        ("/demo_marker", STRING, T0 + 0.5, marker(store, "start")),
        ("/demo_marker", STRING, T0 + 2.5, marker(store, "stop")),
    ]
    bag = write_bag(tmp_path / "clocks", sorted(rows, key=lambda r: r[2]), "mcap")
    with pytest.raises(InputError) as info:
        demonstrations_from_path(bag, "pick", topic="/tool_pose", marker_topic="/demo_marker")
    told = str(info.value)
    assert "the samples are stamped 12.000..14.900 s (header stamps)" in told
    assert f"the markers {T0 + 0.5:.3f}..{T0 + 2.5:.3f} s (the bag's receive times)" in told


def test_bag_errors_name_the_field_and_value(tmp_path):
    store = store_for("mcap")
    rows = [
        ("/tool_pose", POSE_STAMPED, T0 + 0.1 * i, pose_stamped(store, T0 + 0.1 * i, p))
        for i, p in enumerate(reach(5, 0))
    ]
    rows.append(("/note", STRING, T0, marker(store, "hello")))
    bag = write_bag(tmp_path / "b", rows, "mcap")
    with pytest.raises(InputError, match=r"no topic '/nope'.*/tool_pose \(geometry_msgs/msg/PoseStamped\)") as info:
        demonstrations_from_path(bag, "pick", topic="/nope")
    assert (info.value.field, info.value.value) == ("topic", "/nope")
    with pytest.raises(InputError, match="is std_msgs/msg/String") as info:
        demonstrations_from_path(bag, "pick", topic="/note")
    with pytest.raises(InputError, match="give the --topic"):
        demonstrations_from_path(bag, "pick")
    broken = tmp_path / "broken.bag"
    broken.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 64)
    with pytest.raises(InputError) as info:
        demonstrations_from_path(broken, "pick", topic="/tool_pose")
    assert info.value.field == "path"


@pytest.mark.parametrize("kind", ("mcap", "sqlite3"))
@pytest.mark.parametrize("damage", ("metadata", "storage"))
def test_a_damaged_rosbag2_folder_is_refused_naming_the_bag(tmp_path, kind, damage):
    rows, _ = two_reaches_with_a_pause(kind)
    bag = write_bag(tmp_path / "demos", rows, kind)
    (storage,) = (p for p in bag.iterdir() if p.name != "metadata.yaml")
    target = bag / "metadata.yaml" if damage == "metadata" else storage
    data = target.read_bytes()
    target.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError) as info:
        demonstrations_from_path(bag, "pick", topic="/tool_pose")
    assert (info.value.field, info.value.value) == ("path", str(bag)) and str(info.value).startswith("demos: ")


def test_marker_intervals_pair_starts_with_the_next_stop():
    markers = [(0.5, "stop"), (5.0, "stop"), (1.0, "start"), (1.5, "start"), (2.0, "stop"), (3.0, None), (4.0, "start")]
    assert marker_intervals(markers) == [(1.0, 2.0), (4.0, 5.0)]
    assert marker_intervals([(1.0, "start"), (2.0, "start")]) == []


@settings(max_examples=30, deadline=None)
@given(
    durations=st.lists(st.integers(min_value=3, max_value=25), min_size=1, max_size=4),
    pause_samples=st.integers(min_value=12, max_value=30),
    seed=st.integers(0, 2**16),
)
def test_split_by_pauses_finds_each_motion(durations, pause_samples, seed):
    """Motions (each moving > still_m per sample) separated by still stretches longer than the pause
    come back as one part each, covering the motion's samples."""
    rng = np.random.default_rng(seed)
    values, motions, position = [], [], np.zeros(3)
    for n in durations:
        for _ in range(pause_samples):
            values.append(position + rng.uniform(-2e-4, 2e-4, 3))
        first = len(values)
        for _ in range(n):
            position = position + rng.uniform(0.01, 0.02, 3)
            values.append(position.copy())
        motions.append((first, len(values) - 1))
    values = np.array(values)
    times = 0.1 * np.arange(len(values))
    parts = split_by_pauses(times, values, pause_s=1.0, still_m=1e-3)
    assert len(parts) == len(motions)
    for (first, last), (m_first, m_last) in zip(parts, motions):
        assert first <= m_first and last >= m_last  # the whole motion is inside its part
        assert first >= m_first - pause_samples  # and no earlier than the pause before it


def test_cli_import_of_a_bag_reaches_the_store(tmp_path, capsys):
    rows, _ = two_reaches_with_a_pause("mcap")
    bag = write_bag(tmp_path / "demos", rows, "mcap")
    with running_stack(tmp_path / "store", processes=False) as (stack, client):
        code = main(["import", str(bag), "--skill", "pick", "--topic", "/tool_pose", "--connect", stack.endpoint])
        assert code == 0
        assert [s.demo_id for s in client.list_demos("pick")] == ["demos-1", "demos-2"]
    assert "imported 2 demonstrations of pick" in capsys.readouterr().out


def test_missing_rosbags_says_which_extra_to_install(tmp_path, monkeypatch):
    import sys

    rows, _ = two_reaches_with_a_pause("mcap")
    bag = write_bag(tmp_path / "demos", rows, "mcap")
    monkeypatch.setitem(sys.modules, "rosbags", None)  # import rosbags now raises ImportError
    with pytest.raises(InputError, match=r"robocell\[ros2\]") as info:
        demonstrations_from_path(bag, "pick", topic="/tool_pose")
    assert (info.value.field, info.value.value) == ("extra", "ros2")


def test_short_demonstrations_are_those_under_a_third_of_the_median():
    from robocell.schemas import Demonstration
    from robocell.services.importer import short_demonstrations

    def demo(name: str, duration: float, n: int = 5) -> Demonstration:
        times = np.linspace(0.0, duration, n)
        return Demonstration(skill="s", demo_id=name, times=times, positions=np.zeros((n, 3)) + times[:, None])

    median, short = short_demonstrations([demo("a", 9.0), demo("back", 0.6, 2), demo("b", 10.0), demo("c", 8.0)])
    assert median == pytest.approx(8.5) and short == [("back", pytest.approx(0.6), 2)]
    assert short_demonstrations([demo("a", 9.0), demo("back", 0.6, 2)])[1] == []  # two: no median to judge by
    assert short_demonstrations([demo(str(i), 1.0 + i) for i in range(4)])[1] == []
