"""rmw_zenoh's wire rules: topic key expressions, liveliness tokens, QoS strings, attachments.

Implemented from rmw_zenoh's ``docs/design.md`` at commit
``2feea92b2e423b74ae2a4c0171c56ac851db45af`` (sections "Topic and Service name mapping to Zenoh
key expressions", "Graph Cache", "Publishers", "Quality of Service"); the parts the document
leaves to the code follow ``rmw_zenoh_cpp/src/detail``: ``qos_to_keyexpr`` and the default QoS
(``qos.cpp``: KEEP_LAST 42, RELIABLE, VOLATILE, infinite deadline, lifespan and lease,
AUTOMATIC) and the entity GID (XXH3-128 of the liveliness key expression, ``liveliness_utils.cpp``).
docs/ros2.md says what is verified and how.

Topic key expression: ``<domain_id>/<fully qualified name without its leading />/<type name>/
<type hash>``, e.g. ``0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66...``. Liveliness token
of a node: ``@ros2_lv/<domain_id>/<session_id>/<node_id>/<node_id>/NN/<enclave>/<namespace>/
<node_name>``; of a publisher or subscription: ``... /<node_id>/<entity_id>/MP|MS/<enclave>/
<namespace>/<node_name>/<mangled topic>/<type name>/<type hash>/<qos>``, where a mangled name
has every ``/`` replaced by ``%`` and an empty enclave or namespace is ``%``. A published
sample carries a 33-byte attachment: sequence number (int64 LE), source timestamp (ns since the
Unix epoch, int64 LE), the GID's length (one byte, 16) and the GID.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import Enum

import xxhash

ADMIN_SPACE = "@ros2_lv"
GID_SIZE = 16
_ATTACHMENT = struct.Struct("<qqB")
ATTACHMENT_SIZE = _ATTACHMENT.size + GID_SIZE  # 33


class ProtocolError(ValueError):
    """Bytes or names that do not follow rmw_zenoh's rules."""


class EntityKind(Enum):
    """``<entity_kind>`` of a liveliness token."""

    NODE = "NN"
    PUBLISHER = "MP"
    SUBSCRIPTION = "MS"
    SERVICE = "SS"
    CLIENT = "SC"


# rmw/types.h enumerations, as the QoS string writes them.
RELIABILITY = {"reliable": 1, "best_effort": 2}
DURABILITY = {"transient_local": 1, "volatile": 2}
HISTORY = {"keep_last": 1, "keep_all": 2}
LIVELINESS = {"automatic": 1, "manual_by_topic": 3}
# RMW_DURATION_INFINITE: {9223372036 s, 854775807 ns}.
INFINITE = (9223372036, 854775807)


@dataclass(frozen=True)
class Qos:
    """An rmw QoS profile (the fields ``qos_to_keyexpr`` writes); defaults are rmw_zenoh's."""

    reliability: str = "reliable"
    durability: str = "volatile"
    history: str = "keep_last"
    depth: int = 42
    deadline: tuple[int, int] = INFINITE
    lifespan: tuple[int, int] = INFINITE
    liveliness: str = "automatic"
    lease_duration: tuple[int, int] = INFINITE

    def keyexpr(self) -> str:
        """The compact ``<qos>`` chunk: each value is written only where it differs from the
        default, ``rel:dur:hist,depth:dl_s,dl_ns:ls_s,ls_ns:lv,lease_s,lease_ns``."""
        base = Qos()

        def one(value: object, default: object, text: str) -> str:
            return "" if value == default else text

        def duration(value: tuple[int, int], default: tuple[int, int]) -> str:
            sec = one(value[0], default[0], str(value[0]))
            return f"{sec},{one(value[1], default[1], str(value[1]))}"

        reliability = one(self.reliability, base.reliability, str(RELIABILITY[self.reliability]))
        durability = one(self.durability, base.durability, str(DURABILITY[self.durability]))
        history = one(self.history, base.history, str(HISTORY[self.history]))
        depth = one(self.depth, base.depth, str(self.depth))
        liveliness = one(self.liveliness, base.liveliness, str(LIVELINESS[self.liveliness]))
        parts = [
            reliability,
            durability,
            f"{history},{depth}",
            duration(self.deadline, base.deadline),
            duration(self.lifespan, base.lifespan),
            f"{liveliness},{duration(self.lease_duration, base.lease_duration)}",
        ]
        return ":".join(parts)


def mangle(name: str) -> str:
    """A name as one key chunk: every ``/`` becomes ``%``; empty becomes ``%``."""
    return name.replace("/", "%") if name else "%"


def dds_type_name(ros_type: str) -> str:
    """``pkg/msg/Name`` as DDS names it in CDR: ``pkg::msg::dds_::Name_``."""
    parts = ros_type.split("/")
    if len(parts) != 3 or not all(parts):
        raise ProtocolError(f"not a ROS 2 interface type name (pkg/msg/Name): {ros_type!r}")
    package, kind, name = parts
    return f"{package}::{kind}::dds_::{name}_"


def fully_qualified(namespace: str, name: str) -> str:
    """A topic name resolved against the node's namespace (``/ns/name``; absolute kept)."""
    if name.startswith("/"):
        return name
    return f"{namespace.rstrip('/')}/{name}"


def topic_keyexpr(domain_id: int, topic: str, ros_type: str, type_hash: str) -> str:
    """``<domain_id>/<fully qualified name>/<type name>/<type hash>`` for a topic."""
    if not topic.startswith("/"):
        raise ProtocolError(f"topic {topic!r} is not fully qualified (starts with '/')")
    return f"{domain_id}/{topic.strip('/')}/{dds_type_name(ros_type)}/{type_hash}"


@dataclass(frozen=True)
class Node:
    """The identity every token of one ROS 2 node shares."""

    domain_id: int
    session_id: str  # the Zenoh session id as zenoh prints it (hex, leading zeros dropped)
    node_id: int
    name: str
    namespace: str = ""
    enclave: str = ""

    def _head(self, entity_id: int, kind: EntityKind) -> str:
        return "/".join(
            (
                ADMIN_SPACE,
                str(self.domain_id),
                self.session_id,
                str(self.node_id),
                str(entity_id),
                kind.value,
                mangle(self.enclave),
                mangle(self.namespace),
                self.name,
            )
        )

    def token(self) -> str:
        """The node's own liveliness token (``NN``; entity id = node id)."""
        return self._head(self.node_id, EntityKind.NODE)

    def entity_token(
        self,
        entity_id: int,
        kind: EntityKind,
        topic: str,
        ros_type: str,
        type_hash: str,
        qos: Qos,
    ) -> str:
        """The liveliness token of one publisher, subscription, service or client."""
        if kind is EntityKind.NODE:
            raise ProtocolError("a node's token is Node.token()")
        if not topic.startswith("/"):
            raise ProtocolError(f"topic {topic!r} is not fully qualified (starts with '/')")
        return "/".join(
            (
                self._head(entity_id, kind),
                mangle(topic),
                dds_type_name(ros_type),
                type_hash,
                qos.keyexpr(),
            )
        )


def entity_gid(token: str) -> bytes:
    """The 16-byte GID rmw_zenoh_cpp gives the entity with liveliness token ``token``:
    XXH3-128 of the token, low 64 bits then high 64 bits, each little-endian."""
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(GID_SIZE, "little")


@dataclass(frozen=True)
class Attachment:
    """The per-sample attachment of a publication (or service request / reply)."""

    sequence: int
    timestamp_ns: int
    gid: bytes

    def encode(self) -> bytes:
        if len(self.gid) != GID_SIZE:
            raise ProtocolError(f"a GID has {GID_SIZE} bytes, got {len(self.gid)}")
        return _ATTACHMENT.pack(self.sequence, self.timestamp_ns, GID_SIZE) + self.gid

    @classmethod
    def decode(cls, data: bytes) -> Attachment:
        """Parse the 33 bytes; ProtocolError naming what is wrong otherwise."""
        if len(data) != ATTACHMENT_SIZE:
            raise ProtocolError(
                f"attachment has {len(data)} bytes, rmw_zenoh's has {ATTACHMENT_SIZE}"
            )
        sequence, timestamp_ns, gid_size = _ATTACHMENT.unpack_from(data)
        if gid_size != GID_SIZE:
            raise ProtocolError(f"attachment GID length is {gid_size}, expected {GID_SIZE}")
        return cls(sequence, timestamp_ns, bytes(data[_ATTACHMENT.size :]))
