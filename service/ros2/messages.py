"""ROS 2 messages of the bridge, serialized by ``rosbags``: JointState out, PoseStamped in.

CDR bytes and RIHS01 type hashes both come from rosbags' ``ros2_jazzy`` typestore (the two
types' definitions, hence their hashes, are the same from Iron to Lyrical in rosbags 0.11);
nothing here writes CDR by hand.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore

from skillcell.proto import skillcell_pb2 as pb

JOINT_STATE = "sensor_msgs/msg/JointState"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
_T = TYPESTORE.types


class MessageError(ValueError):
    """Bytes that are not a valid CDR message of the expected type."""


def type_hash(ros_type: str) -> str:
    """``RIHS01_<sha256 hex>`` of ``ros_type`` (REP-2016), as rosbags computes it."""
    return TYPESTORE.hash_rihs01(ros_type)


def _stamp(time_ns: int) -> object:
    sec, nanosec = divmod(time_ns, 1_000_000_000)
    return _T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def joint_state_cdr(
    stamp_ns: int,
    names: Sequence[str],
    position: Sequence[float],
    velocity: Sequence[float] = (),
    frame_id: str = "",
) -> bytes:
    """A ``sensor_msgs/msg/JointState`` as CDR bytes (little-endian CDR, encapsulation header
    included); ``effort`` is empty, ``velocity`` may be."""
    header = _T["std_msgs/msg/Header"](stamp=_stamp(stamp_ns), frame_id=frame_id)
    message = _T[JOINT_STATE](
        header=header,
        name=list(names),
        position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64),
        effort=np.zeros(0, dtype=np.float64),
    )
    return bytes(TYPESTORE.serialize_cdr(message, JOINT_STATE))


def decode(data: bytes, ros_type: str) -> object:
    """Deserialize CDR ``data`` as ``ros_type``; MessageError when it is not one."""
    try:
        return TYPESTORE.deserialize_cdr(data, ros_type)
    except (SerdeError, ValueError, IndexError, UnicodeDecodeError) as exc:
        raise MessageError(f"not a CDR {ros_type}: {exc}") from exc


def pose_stamped_cdr(
    stamp_ns: int, position: Sequence[float], orientation: Sequence[float], frame_id: str = ""
) -> bytes:
    """A ``geometry_msgs/msg/PoseStamped`` as CDR bytes (``orientation`` is x, y, z, w)."""
    x, y, z = (float(v) for v in position)
    qx, qy, qz, qw = (float(v) for v in orientation)
    pose = _T["geometry_msgs/msg/Pose"](
        position=_T["geometry_msgs/msg/Point"](x=x, y=y, z=z),
        orientation=_T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
    )
    header = _T["std_msgs/msg/Header"](stamp=_stamp(stamp_ns), frame_id=frame_id)
    message = _T[POSE_STAMPED](header=header, pose=pose)
    return bytes(TYPESTORE.serialize_cdr(message, POSE_STAMPED))


def tracker_sample(data: bytes, tool: str, sequence: int) -> pb.TrackerSample:
    """A CDR PoseStamped as our TrackerSample: time from ``header.stamp`` (seconds), position
    and orientation as given (the recorder validates them like any tracker's)."""
    message = decode(data, POSE_STAMPED)
    stamp = message.header.stamp  # type: ignore[attr-defined]
    pose = message.pose  # type: ignore[attr-defined]
    p, q = pose.position, pose.orientation
    return pb.TrackerSample(
        time=stamp.sec + stamp.nanosec * 1e-9,
        tool=tool,
        position=pb.Vector3(x=p.x, y=p.y, z=p.z),
        orientation=pb.Quaternion(x=q.x, y=q.y, z=q.z, w=q.w),
        sequence=max(sequence, 0),
    )
