"""What every tracker that drives recording does: a pose publisher and the record commands.

A tracker (the real bridge, :mod:`skillcell.service.trackers.bridge`, or the stand-in,
``skillcell sim-tracker``) publishes ``TrackerSample`` on ``<prefix>/tracker/<tool>/pose`` and
opens, closes or discards a demonstration with ``RecordRequest`` on ``<prefix>/demos/record``,
like a foot pedal. :class:`RecordingControl` holds which recording is open and sends STOP with
the last published time stamp: the STOP query may overtake the last samples on the wire, and
naming the last one makes the service wait for it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import zenoh

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ServiceClient


def declare_pose_publisher(client: ServiceClient, tool: str) -> zenoh.Publisher:
    """The tool's pose publisher: reliable, blocking when congested (a sample must not be lost)."""
    return client.session.declare_publisher(
        client.keys.tracker_pose(tool),
        encoding=codec.encoding_for(pb.TrackerSample),
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )


@dataclass
class RecordingControl:
    """Start, stop and discard one tool's demonstrations for a skill.

    ``note_published(t)`` after each published sample; ``stop()`` then names that time.
    Every method returns the service's reply (ClientError when it refuses).
    """

    client: ServiceClient
    skill: str
    tool: str
    recording: bool = field(default=False, init=False)
    last_time: float = field(default=0.0, init=False)

    def note_published(self, time_stamp: float) -> None:
        self.last_time = time_stamp

    def start(self, note: str = "") -> pb.RecordReply:
        reply = self.client.record(pb.RecordRequest.START, self.tool, self.skill, note)
        self.recording = True
        return reply

    def stop(self) -> pb.RecordReply:
        self.recording = False
        return self.client.record(
            pb.RecordRequest.STOP, self.tool, self.skill, end_time=self.last_time
        )

    def discard(self) -> pb.RecordReply:
        self.recording = False
        return self.client.record(pb.RecordRequest.DISCARD, self.tool, self.skill)
