"""What a test's own Zenoh session sees of a cell: its Events and its setpoint stream.

Shared by the test folders (``pythonpath = ["tests"]`` in pyproject.toml). Each log is a
subscriber callback plus thread-safe views; indices from ``mark()`` let a test look only at
what came after it acted.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np
import zenoh

from skillcell.proto import skillcell_pb2 as pb


@dataclass
class EventLog:
    """Every Event seen on ``<prefix>/events`` by one session."""

    events: list[pb.Event] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_sample(self, sample: zenoh.Sample) -> None:
        event = pb.Event()
        event.ParseFromString(sample.payload.to_bytes())
        with self.lock:
            self.events.append(event)

    def mark(self) -> int:
        with self.lock:
            return len(self.events)

    def kinds(self, since: int = 0) -> list[str]:
        with self.lock:
            return [e.kind for e in self.events[since:]]

    def of_kind(self, kind: str, since: int = 0) -> list[pb.Event]:
        with self.lock:
            return [e for e in self.events[since:] if e.kind == kind]

    def wait_for(self, kinds: tuple[str, ...], since: int, timeout: float) -> pb.Event:
        """The first event of one of ``kinds`` after ``since``; AssertionError after timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                for event in self.events[since:]:
                    if event.kind in kinds:
                        return event
            time.sleep(0.02)
        raise AssertionError(f"no {kinds} event within {timeout} s; saw {self.kinds(since)}")


Setpoint = tuple[int, float, np.ndarray, np.ndarray, np.ndarray]  # sequence, time, q, qd, qdd


@dataclass
class SetpointLog:
    """Every JointSetpoint seen on ``<prefix>/robot/setpoint`` by one session."""

    setpoints: list[Setpoint] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_sample(self, sample: zenoh.Sample) -> None:
        message = pb.JointSetpoint()
        message.ParseFromString(sample.payload.to_bytes())
        setpoint = (
            message.sequence,
            message.time,
            np.array(message.q),
            np.array(message.qd),
            np.array(message.qdd),
        )
        with self.lock:
            self.setpoints.append(setpoint)

    def mark(self) -> int:
        with self.lock:
            return len(self.setpoints)

    def since(self, since: int) -> list[Setpoint]:
        with self.lock:
            return list(self.setpoints[since:])

    def sequences(self, since: int = 0) -> list[int]:
        return [s[0] for s in self.since(since)]


@dataclass
class StreamWatch:
    """Both logs of one session: what an operator watching the cell sees."""

    setpoints: SetpointLog = field(default_factory=SetpointLog)
    events: EventLog = field(default_factory=EventLog)

    def mark(self) -> tuple[int, int]:
        """(setpoints, events) seen so far."""
        return self.setpoints.mark(), self.events.mark()
