"""RIHS01 type hashes against the values rmw_zenoh's design document publishes, and the attachment."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robocell.lfd.errors import InputError
from robocell.services import ros2_types
from robocell.services.ros2_bridge import attachment, mangle, mangled_namespace, parse_attachment

#: Published in ros2/rmw_zenoh docs/design.md (the chatter topic and the add_two_ints service keys).
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
ADD_TWO_INTS_HASH = "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a"


def test_message_and_service_hashes_match_the_published_ones():
    assert ros2_types.type_hash("std_msgs/msg/String") == STRING_HASH
    # the hash reads the module's typestore: give it AddTwoInts the way robocell_msgs' services are given
    ros2_types.register_service(
        ros2_types.typestore(), "example_interfaces/srv/AddTwoInts", "int64 a\nint64 b\n---\nint64 sum\n"
    )
    assert ros2_types.type_hash("example_interfaces/srv/AddTwoInts") == ADD_TWO_INTS_HASH


@pytest.mark.parametrize(
    "typename",
    [
        "nav_msgs/msg/Path",
        "geometry_msgs/msg/PoseStamped",
        "trajectory_msgs/msg/JointTrajectory",
        "robocell_msgs/msg/Anomaly",
    ],
)
def test_message_hashes_equal_rosbags_own(typename):
    """rosbags hashes messages by its own code: both readings of REP-2016 agree."""
    assert ros2_types.type_hash(typename) == ros2_types.typestore().hash_rihs01(typename)


def test_dds_names_and_unknown_types():
    assert ros2_types.dds_type_name("nav_msgs/msg/Path") == "nav_msgs::msg::dds_::Path_"
    assert ros2_types.dds_type_name("robocell_msgs/srv/PlanRecovery") == "robocell_msgs::srv::dds_::PlanRecovery_"
    with pytest.raises(InputError) as info:
        ros2_types.type_hash("nope_msgs/msg/Nothing")
    assert (info.value.field, info.value.value) == ("type", "nope_msgs/msg/Nothing")
    assert mangle("/robocell/plan_recovery") == "%robocell%plan_recovery" and mangle("") == "%"
    # rmw_zenoh's design document: the root namespace is "%", a namespace keeps its leading slash, "%cellA".
    assert mangle("/") == "%" and mangled_namespace("") == "%"
    assert mangled_namespace("cellA") == "%cellA" and mangled_namespace("cell/a") == "%cell%a"


@settings(max_examples=40, deadline=None)
@given(sequence=st.integers(0, 2**63 - 1), stamp=st.integers(0, 2**63 - 1), gid=st.binary(min_size=16, max_size=16))
def test_attachment_round_trip_and_layout(sequence, stamp, gid):
    data = attachment(sequence, stamp, gid)
    assert len(data) == 33 and data[16] == 16
    assert int.from_bytes(data[:8], "little") == sequence and int.from_bytes(data[8:16], "little") == stamp
    assert parse_attachment(data) == (sequence, stamp, gid)


@pytest.mark.parametrize("data", [b"", b"\x00" * 16, b"\x00" * 16 + b"\x10" + b"\x00" * 3])
def test_short_attachments_are_refused(data):
    with pytest.raises(InputError) as info:
        parse_attachment(data)
    assert info.value.field == "attachment"


def test_cli_prints_every_endpoint_key(capsys):
    from robocell.cli import main
    from robocell.services.ros2_bridge import TOPICS, Endpoint

    assert main(["ros2", "types", "--domain", "3"]) == 0
    out = capsys.readouterr().out
    for name, typename in TOPICS.values():
        assert Endpoint("MP", f"/{name}", typename, 1).key(3) in out
