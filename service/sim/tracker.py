"""A tracker stand-in: publishes synthetic demonstrations and drives recording like a foot pedal.

For each demonstration: RecordRequest START on ``<prefix>/demos/record``, the samples on
``<prefix>/tracker/<tool>/pose`` paced at 100 Hz × speed (tracker time stamps stay at 100 Hz),
then STOP (:mod:`skillcell.service.client.tracker_feed`, as the real bridge does); the
service's replies are returned (and printed by the command).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import zenoh

from skillcell.learning.demonstration import Demonstration
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ServiceClient
from skillcell.service.client.tracker_feed import RecordingControl, declare_pose_publisher

# Wall-clock slice in which due samples are published together (sleep granularity).
PACING_SLICE_S = 0.005


@dataclass(frozen=True)
class DemoOutcome:
    index: int
    start: pb.RecordReply
    stop: pb.RecordReply
    published: int
    seconds: float


def tracker_samples(
    demo: Demonstration, tool: str, time_offset: float = 0.0, first_sequence: int = 0
) -> list[pb.TrackerSample]:
    """The demonstration as TrackerSample messages (time stamps shifted by ``time_offset``),
    with the process signal where the demo has one."""
    samples = []
    for i in range(demo.n_steps):
        x, y, z = demo.positions[i]
        sample = pb.TrackerSample(
            time=float(demo.times[i] + time_offset),
            tool=tool,
            position=pb.Vector3(x=float(x), y=float(y), z=float(z)),
            sequence=first_sequence + i,
        )
        if demo.orientations is not None:
            qx, qy, qz, qw = demo.orientations[i]
            sample.orientation.CopyFrom(
                pb.Quaternion(x=float(qx), y=float(qy), z=float(qz), w=float(qw))
            )
        if demo.process_on is not None:
            sample.process_on = bool(demo.process_on[i])
        if demo.process_level is not None:
            sample.process_level = float(demo.process_level[i])
        samples.append(sample)
    return samples


def publish_paced(
    publisher: zenoh.Publisher,
    samples: Sequence[pb.TrackerSample],
    rate_hz: float,
) -> int:
    """Publish ``samples`` at ``rate_hz`` wall-clock rate; return how many were published."""
    period = 1.0 / rate_hz
    start = time.monotonic()
    for i, sample in enumerate(samples):
        due = start + i * period
        delay = due - time.monotonic()
        if delay > PACING_SLICE_S:
            time.sleep(delay)
        publisher.put(sample.SerializeToString())
    return len(samples)


def run(
    client: ServiceClient,
    demos: Sequence[Demonstration],
    *,
    skill: str,
    tool: str,
    speed: float = 1.0,
    rate_hz: float = 100.0,
    pause_s: float = 0.2,
    on_outcome: Callable[[DemoOutcome], None] | None = None,
) -> list[DemoOutcome]:
    """Record every demo through the service; ClientError if the service refuses."""
    if speed <= 0:
        raise ValueError(f"speed must be positive, got {speed}")
    publisher = declare_pose_publisher(client, tool)
    control = RecordingControl(client, skill, tool)
    outcomes = []
    clock = 0.0  # tracker time keeps increasing across demos
    sequence = 0
    try:
        for index, demo in enumerate(demos):
            t0 = time.monotonic()
            start = control.start()
            samples = tracker_samples(demo, tool, clock, sequence)
            published = publish_paced(publisher, samples, rate_hz * speed)
            control.note_published(samples[-1].time)
            stop = control.stop()
            clock += demo.duration + 1.0
            sequence += demo.n_steps
            outcome = DemoOutcome(index, start, stop, published, time.monotonic() - t0)
            outcomes.append(outcome)
            if on_outcome is not None:
                on_outcome(outcome)
            if index + 1 < len(demos):
                time.sleep(pause_s / speed)
    finally:
        publisher.undeclare()
    return outcomes
