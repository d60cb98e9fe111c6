"""An MCAP file of skillcell protobuf messages: one channel per topic, the schema embedded.

What :mod:`.mcap_export` (demonstrations, skills from the store) and
:mod:`skillcell.service.executor.recording` (executions as they run) write with. Built on the
``mcap`` writer and ``mcap-protobuf-support``'s schema registration (a ``FileDescriptorSet`` of the
message's ``.proto`` file, which Foxglove, ``mcap cat`` and every protobuf MCAP reader decode with),
but it takes either a message or its serialized bytes: the execution recorder writes the payloads it
receives over Zenoh as they are, without decoding them, so a field added to a message reaches the
file without a change here.

Times: MCAP log and publish times are unsigned nanoseconds; :func:`to_ns` converts seconds and
refuses what cannot be one (negative, non-finite), the caller choosing the clock (the tracker's
for demonstrations, the service's Unix time for executions: docs/recording.md).

The topics, in one place (``TOPIC_*`` templates; docs/recording.md lists them).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import IO, Any

from google.protobuf.message import Message
from mcap.well_known import MessageEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap_protobuf.schema import register_schema

from skillcell.service.version import package_version

PROFILE = ""  # no MCAP profile: the protobuf well-known encoding says it all
LIBRARY = f"skillcell {package_version()}"

# Topics (MCAP channel names). Demonstrations and skills by id / name, an execution by role.
TOPIC_DEMO = "/demos/{id}"  # Demo (the record: skill, tool, state, quality), once
TOPIC_DEMO_POSE = "/demos/{id}/pose"  # TrackerSample per stored sample
TOPIC_SKILL = "/skills/{name}"  # Skill (summary, report, trajectory, key points), once
TOPIC_SKILL_TRAJECTORY = "/skills/{name}/trajectory"  # TrackerSample per trajectory sample
TOPIC_SKILL_KEYPOINTS = "/skills/{name}/keypoints"  # TrackerSample per key point
TOPIC_SETPOINT = "/robot/setpoint"  # JointSetpoint, as the control process published it
TOPIC_STATE = "/robot/state"  # JointState, as the robot driver published it
TOPIC_PROCESS = "/robot/io"  # ProcessCommand, the process signal as the control loop switched it
TOPIC_EVENTS = "/events"  # Event

METADATA_NAME = "skillcell"  # the file's metadata record: what it holds, from which service


class McapFileError(ValueError):
    """A value that cannot go into an MCAP file (a time before 0, a topic's type changed)."""


def to_ns(seconds: float) -> int:
    """Seconds as MCAP nanoseconds; McapFileError for negative, non-finite or too large times
    (beyond 2**64 ns, ~585 years: a stored time must never become an OverflowError)."""
    if not math.isfinite(seconds) or seconds < 0 or seconds * 1e9 >= MAX_NS:
        raise McapFileError(f"time {seconds!r} s cannot be an MCAP time (unsigned nanoseconds)")
    return round(seconds * 1e9)


MAX_NS = 2**64


class ProtobufMcapWriter:
    """Write protobuf messages to an MCAP file, one channel per topic.

    Parameters
    ----------
    output : path or binary file
        Where to write; a path is opened (and closed by :meth:`finish`).
    compression : CompressionType
        Of the chunks (zstd: the ``mcap`` package's default, ``zstandard`` is its dependency).
    chunk_size : int
        Bytes per chunk before it is compressed and written.
    """

    def __init__(
        self,
        output: str | Path | IO[bytes],
        *,
        compression: CompressionType = CompressionType.ZSTD,
        chunk_size: int = 1 << 20,
    ) -> None:
        self._file: IO[bytes] | None = None
        if isinstance(output, str | Path):
            self._file = open(output, "wb")  # noqa: SIM115 (closed in finish)
            output = self._file
        self._output = output
        self._writer = McapWriter(output, chunk_size=chunk_size, compression=compression)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._schemas: dict[str, int] = {}  # message full name -> schema id
        self._channels: dict[str, tuple[int, str]] = {}  # topic -> (channel id, message name)
        self._sequence: dict[str, int] = {}
        self._types: dict[str, tuple[int, type[Message]]] = {}  # topic -> (channel id, type)
        self.n_messages = 0
        self._finished = False

    def channel(self, topic: str, message_type: type[Message]) -> int:
        """The channel id of ``topic`` (registered with its schema on first use)."""
        name = message_type.DESCRIPTOR.full_name
        known = self._channels.get(topic)
        if known is not None:
            if known[1] != name:
                raise McapFileError(f"topic {topic!r} carries {known[1]}, not {name}")
            return known[0]
        schema_id = self._schemas.get(name)
        if schema_id is None:
            schema_id = register_schema(self._writer, message_type)
            self._schemas[name] = schema_id
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding=MessageEncoding.Protobuf, schema_id=schema_id
        )
        self._channels[topic] = (channel_id, name)
        self._sequence[topic] = 0
        return channel_id

    def write(
        self,
        topic: str,
        message: Message | bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        message_type: type[Message] | None = None,
    ) -> None:
        """One message on ``topic``: a message, or serialized bytes of ``message_type``."""
        if isinstance(message, bytes):
            if message_type is None:
                raise TypeError("serialized bytes need their message_type")
            data = message
        else:
            message_type = type(message)
            data = message.SerializeToString()
        known = self._types.get(topic)
        if known is not None and known[1] is message_type:
            channel_id = known[0]  # the common case, per message: no descriptor lookups
        else:
            channel_id = self.channel(topic, message_type)
            self._types[topic] = (channel_id, message_type)
        sequence = self._sequence[topic]
        self._sequence[topic] = sequence + 1
        self._writer.add_message(
            channel_id=channel_id,
            log_time=log_time_ns,
            data=data,
            publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
            sequence=sequence,
        )
        self.n_messages += 1

    @property
    def bytes_written(self) -> int:
        """Bytes in the file so far (the open chunk not included)."""
        return self._output.tell()

    def metadata(self, fields: dict[str, Any]) -> None:
        """The file's ``skillcell`` metadata record (values as text; JSON for non-strings)."""
        self._writer.add_metadata(
            METADATA_NAME,
            {k: v if isinstance(v, str) else json.dumps(v) for k, v in fields.items()},
        )

    def finish(self) -> None:
        """Write the summary and footer; close the file opened from a path."""
        if self._finished:
            return
        self._finished = True
        try:
            self._writer.finish()
        finally:
            if self._file is not None:
                self._file.close()

    def __enter__(self) -> ProtobufMcapWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish()
