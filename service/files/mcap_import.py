"""Import tracker-pose channels of an MCAP file as demonstrations, through the recorder's checks.

Channels read (docs/recording.md):

- ``skillcell.v1.TrackerSample`` (protobuf): our own export and any tool writing our schema;
  the payloads go to the recorder's checks as they are;
- ROS 2 ``geometry_msgs/msg/PoseStamped`` and ``geometry_msgs/msg/TransformStamped`` in CDR,
  decoded with ``mcap-ros2-support`` from the ``ros2msg`` schema in the file: time =
  ``header.stamp`` (the log time when the stamp is zero), position and orientation as they are
  (the frame ids are not interpreted: the poses must be in the tracker frame), tool =
  ``child_frame_id`` of a transform.

Each channel becomes one demonstration (``--topic`` chooses; by default every pose channel but
a skill's ``/skills/...`` trajectory and key points). Every sample goes through
:func:`skillcell.service.ingest.batches.check_batch`, the live recorder's decoding and
per-sample rules (:mod:`skillcell.service.files.pose_import`, shared with the C3D import): a
channel with a rejected sample (non-finite, out of order, duplicate stamp, zero quaternion, too
far) is refused with the message index, time and reason, and nothing of the
file is stored; so is a file that is not MCAP or has no pose channel.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap_ros2.decoder import DecoderFactory

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.files.pose_import import (
    ImportedDemo,
    ImportRefused,
    PoseChannel,
    import_channels,
)
from skillcell.service.node.config import RecorderSection
from skillcell.service.storage.store import Store

TRACKER_SAMPLE = pb.TrackerSample.DESCRIPTOR.full_name
POSE_STAMPED = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/PoseStamped")
TRANSFORM_STAMPED = ("geometry_msgs/msg/TransformStamped", "geometry_msgs/TransformStamped")


class McapImportError(ImportRefused):
    """An MCAP file or channel that cannot become a demonstration (message for people)."""


def _kind(schema_encoding: str, schema_name: str, message_encoding: str) -> str:
    if message_encoding == MessageEncoding.Protobuf and schema_name == TRACKER_SAMPLE:
        return "skillcell"
    if message_encoding == MessageEncoding.CDR and schema_encoding == SchemaEncoding.ROS2:
        if schema_name in POSE_STAMPED:
            return "pose"
        if schema_name in TRANSFORM_STAMPED:
            return "transform"
    return ""


def _ros_sample(kind: str, message: object, log_time_ns: int) -> tuple[pb.TrackerSample, str]:
    stamp = message.header.stamp
    seconds = (
        stamp.sec + stamp.nanosec * 1e-9 if (stamp.sec or stamp.nanosec) else log_time_ns * 1e-9
    )
    if kind == "pose":
        position, rotation, tool = message.pose.position, message.pose.orientation, ""
    else:
        transform = message.transform
        position, rotation, tool = transform.translation, transform.rotation, message.child_frame_id
    sample = pb.TrackerSample(time=seconds, tool=tool)
    sample.position.x, sample.position.y, sample.position.z = position.x, position.y, position.z
    o = sample.orientation
    o.x, o.y, o.z, o.w = rotation.x, rotation.y, rotation.z, rotation.w
    return sample, tool


def read_pose_channels(path: str | Path, topics: Iterable[str] = ()) -> list[PoseChannel]:
    """The pose channels of the MCAP file at ``path`` (only ``topics`` when given)."""
    wanted = set(topics)
    channels: dict[str, PoseChannel] = {}
    demos: dict[str, pb.Demo] = {}  # our Demo records by their pose topic
    others: dict[str, str] = {}
    factory = DecoderFactory()
    try:
        with open(path, "rb") as handle:
            reader = make_reader(handle)
            for schema, channel, message in reader.iter_messages():
                schema_name = schema.name if schema is not None else ""
                schema_encoding = schema.encoding if schema is not None else ""
                topic = channel.topic
                if schema_name == pb.Demo.DESCRIPTOR.full_name:
                    demos[topic + "/pose"] = pb.Demo.FromString(message.data)
                    continue
                kind = _kind(schema_encoding, schema_name, channel.message_encoding)
                selected = topic in wanted if wanted else not topic.startswith("/skills/")
                if not kind or not selected:
                    others.setdefault(topic, schema_name or channel.message_encoding)
                    continue
                pose = channels.get(topic)
                if pose is None:
                    # A skill's trajectory, asked for by name, belongs to the skill.
                    owner = topic.split("/")[2] if topic.startswith("/skills/") else ""
                    pose = channels[topic] = PoseChannel(topic, schema_name, skill=owner)
                if kind == "skillcell":
                    pose.payloads.append(bytes(message.data))
                    continue
                decode = factory.decoder_for(channel.message_encoding, schema)
                sample, tool = _ros_sample(kind, decode(message.data), message.log_time)
                pose.tool = pose.tool or tool
                pose.payloads.append(sample.SerializeToString())
    except FileNotFoundError as error:
        raise McapImportError(f"{path}: no such file") from error
    except (McapError, struct.error, EOFError, ValueError, AttributeError, OSError) as error:
        raise McapImportError(f"{path} is not a readable MCAP file: {error}") from error
    missing = wanted - set(channels)
    if missing:
        raise McapImportError(
            f"{path}: no pose channel {', '.join(sorted(missing))}; " + _listing(channels, others)
        )
    if not channels:
        raise McapImportError(f"{path}: no tracker-pose channel; " + _listing(channels, others))
    for pose_topic, demo in demos.items():
        if pose_topic in channels:
            pose = channels[pose_topic]
            pose.skill, pose.tool, pose.note = demo.skill, pose.tool or demo.tool, demo.note
    return list(channels.values())


def _listing(channels: dict[str, PoseChannel], others: dict[str, str]) -> str:
    found = [f"{t} ({c.schema})" for t, c in channels.items()]
    found += [f"{t} ({s})" for t, s in others.items()]
    return (
        "channels: "
        + (", ".join(found) if found else "none")
        + (f"; readable: {TRACKER_SAMPLE}, {POSE_STAMPED[0]}, {TRANSFORM_STAMPED[0]}")
    )


def import_file(
    store: Store,
    path: str | Path,
    limits: RecorderSection,
    *,
    topics: Iterable[str] = (),
    skill: str = "",
    tool: str = "",
    note: str = "",
) -> list[ImportedDemo]:
    """Import the file's pose channels; all or nothing (every channel is checked first)."""
    channels = read_pose_channels(path, topics)
    try:
        return import_channels(
            store, channels, limits, source=Path(path).name, skill=skill, tool=tool, note=note
        )
    except McapImportError:
        raise
    except ImportRefused as error:
        raise McapImportError(str(error)) from error
