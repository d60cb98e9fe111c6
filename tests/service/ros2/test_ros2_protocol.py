"""rmw_zenoh's wire rules and the bridge's messages, byte for byte.

Against rmw_zenoh's docs/design.md (commit 2feea92b): its key-expression and liveliness-token
examples, its attachment layout. Against rosbags: type hashes and CDR bytes. Against
rmw_zenoh_cpp's own GID code: the values below were printed by its
``rmw_zenoh_cpp/src/detail/simplified_xxhash3.cpp`` (rolling, commit bfc065f8), compiled with g++
and called as ``liveliness_utils.cpp`` does (low64 then high64, copied little-endian).
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from skillcell.service.node.config import ConfigError, from_dict
from skillcell.service.ros2 import messages
from skillcell.service.ros2.rmw_zenoh import (
    ATTACHMENT_SIZE,
    Attachment,
    EntityKind,
    Node,
    ProtocolError,
    Qos,
    dds_type_name,
    entity_gid,
    fully_qualified,
    mangle,
    topic_keyexpr,
)

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
ROS = get_typestore(Stores.ROS2_JAZZY)


def test_type_hash_is_rosbags_and_matches_the_design_document():
    assert messages.type_hash("std_msgs/msg/String") == STRING_HASH  # design.md's example
    for ros_type in (messages.JOINT_STATE, messages.POSE_STAMPED):
        assert messages.type_hash(ros_type) == ROS.hash_rihs01(ros_type)
        assert len(messages.type_hash(ros_type)) == len("RIHS01_") + 64


@pytest.mark.parametrize(
    ("domain", "topic", "expected"),
    [
        (0, "/chatter", f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"),
        (0, "/robot1/chatter", f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"),
    ],
)
def test_topic_key_expressions_are_the_design_documents_examples(domain, topic, expected):
    assert topic_keyexpr(domain, topic, "std_msgs/msg/String", STRING_HASH) == expected


def test_liveliness_tokens_are_the_design_documents_examples():
    listener = Node(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "listener")
    assert listener.token() == "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    assert listener.entity_token(
        10, EntityKind.SUBSCRIPTION, "/chatter", "std_msgs/msg/String", STRING_HASH, Qos(depth=10)
    ) == (
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/"
        f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,"
    )
    talker = Node(2, "8b20917502ee955ac4476e0266340d5c", 0, "talker")
    assert talker.entity_token(
        10, EntityKind.PUBLISHER, "/chatter", "std_msgs/msg/String", STRING_HASH, Qos(depth=7)
    ) == (
        "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
        f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,"
    )


def test_namespaces_and_enclaves_are_mangled():
    node = Node(0, "ab", 3, "bridge", namespace="/cell1/left", enclave="/sros/cell")
    assert node.token() == "@ros2_lv/0/ab/3/3/NN/%sros%cell/%cell1%left/bridge"
    assert mangle("") == "%" and mangle("/a/b") == "%a%b"
    assert fully_qualified("/cell1", "joint_states") == "/cell1/joint_states"
    assert fully_qualified("", "joint_states") == "/joint_states"
    assert fully_qualified("/cell1", "/joint_states") == "/joint_states"


def test_qos_string_writes_only_what_differs_from_rmw_zenohs_default():
    assert Qos().keyexpr() == "::,:,:,:,,"
    assert Qos(reliability="best_effort").keyexpr() == "2::,:,:,:,,"
    assert Qos(durability="transient_local", history="keep_all").keyexpr() == ":1:2,:,:,:,,"
    assert Qos(deadline=(1, 500)).keyexpr() == "::,:1,500:,:,,"
    assert Qos(lifespan=(0, 9)).keyexpr() == "::,:,:0,9:,,"
    assert Qos(liveliness="manual_by_topic", lease_duration=(5, 0)).keyexpr() == "::,:,:,:3,5,0"


def test_type_names_and_bad_names_are_refused():
    assert dds_type_name("sensor_msgs/msg/JointState") == "sensor_msgs::msg::dds_::JointState_"
    with pytest.raises(ProtocolError):
        dds_type_name("JointState")
    with pytest.raises(ProtocolError):
        topic_keyexpr(0, "relative", "std_msgs/msg/String", STRING_HASH)
    with pytest.raises(ProtocolError):
        Node(0, "ab", 0, "n").entity_token(1, EntityKind.NODE, "/t", "a/msg/B", "h", Qos())


@pytest.mark.parametrize(
    ("token", "gid_hex"),
    [
        (
            "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
            f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,",
            "ac170f31eadcd9ff0cd86d7a17907d1c",
        ),
        ("", "7f498d4624c30160d8984701d306aa99"),
        ("a" * 300, "217eebd88175d1c105208db22c3f565e"),
    ],
)
def test_gid_is_rmw_zenoh_cpps(token, gid_hex):
    assert entity_gid(token).hex() == gid_hex


def test_attachment_layout_is_the_design_documents():
    gid = bytes(range(16))
    data = Attachment(sequence=42, timestamp_ns=1_700_000_000_123_456_789, gid=gid).encode()
    assert len(data) == ATTACHMENT_SIZE == 8 + 8 + 1 + 16
    assert data[:8] == (42).to_bytes(8, "little")
    assert data[8:16] == (1_700_000_000_123_456_789).to_bytes(8, "little")
    assert data[16] == 16 and data[17:] == gid
    assert Attachment.decode(data) == Attachment(42, 1_700_000_000_123_456_789, gid)
    assert Attachment.decode(struct.pack("<qqB", -1, -2, 16) + gid).sequence == -1


@pytest.mark.parametrize(
    "data",
    [b"", b"\x00" * 32, b"\x00" * 34, struct.pack("<qqB", 1, 2, 15) + bytes(16)],
)
def test_malformed_attachments_are_refused(data):
    with pytest.raises(ProtocolError):
        Attachment.decode(data)
    with pytest.raises(ProtocolError):
        Attachment(1, 2, bytes(15)).encode()


def test_joint_state_bytes_are_rosbags_cdr():
    stamp = 1_700_000_000_250_000_000
    data = messages.joint_state_cdr(stamp, ["a", "b"], [0.5, -1.25], [0.0, 2.0])
    T = ROS.types
    reference = T["sensor_msgs/msg/JointState"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=1_700_000_000, nanosec=250_000_000),
            frame_id="",
        ),
        name=["a", "b"],
        position=np.array([0.5, -1.25]),
        velocity=np.array([0.0, 2.0]),
        effort=np.array([], dtype=np.float64),
    )
    assert data == bytes(ROS.serialize_cdr(reference, "sensor_msgs/msg/JointState"))
    assert data[:4] == b"\x00\x01\x00\x00"  # CDR little-endian encapsulation
    decoded = ROS.deserialize_cdr(data, "sensor_msgs/msg/JointState")
    assert decoded.header.stamp.sec == 1_700_000_000
    assert decoded.header.stamp.nanosec == 250_000_000
    assert decoded.name == ["a", "b"]
    np.testing.assert_array_equal(decoded.position, [0.5, -1.25])
    np.testing.assert_array_equal(decoded.velocity, [0.0, 2.0])
    assert decoded.effort.size == 0


def test_pose_stamped_becomes_a_tracker_sample():
    data = messages.pose_stamped_cdr(12_500_000_001, (1.0, 2.0, 3.0), (0.0, 0.0, 0.6, 0.8), "m")
    decoded = ROS.deserialize_cdr(data, messages.POSE_STAMPED)
    assert decoded.header.frame_id == "m" and decoded.pose.orientation.z == 0.6
    sample = messages.tracker_sample(data, "mocap", 7)
    assert sample.time == pytest.approx(12.500000001, abs=1e-12)
    assert (sample.position.x, sample.position.y, sample.position.z) == (1.0, 2.0, 3.0)
    q = sample.orientation
    assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, 0.6, 0.8)
    assert sample.tool == "mocap" and sample.sequence == 7


@pytest.mark.parametrize(
    "data",
    [b"", b"\x00\x01\x00\x00", b"\x00\x01\x00\x00" + b"\xff" * 12, b"not cdr at all"],
)
def test_bytes_that_are_not_a_pose_stamped_are_a_message_error(data):
    with pytest.raises(messages.MessageError):
        messages.tracker_sample(data, "mocap", 0)


def test_ros2_section_is_off_by_default_and_validated():
    assert from_dict({}).ros2.enabled is False
    section = from_dict({"ros2": {"enabled": True, "namespace": "/cell1"}}).ros2
    assert section.enabled and section.namespace == "/cell1"
    for bad in (
        {"domain_id": 233},
        {"namespace": "cell1"},
        {"state_topic": "joint states"},
        {"pose_topic": "/a//b"},
        {"node_name": "1node"},
        {"pose_tool": "a/b"},
        {"joint_names": ["a", "a"]},
        {"reliability": "sometimes"},
        {"depth": 0},
        {"max_rate_hz": -1.0},
        {"setpoint_topic": "joint_states"},
        {"colour": "red"},
    ):
        with pytest.raises(ConfigError):
            from_dict({"ros2": bad})
