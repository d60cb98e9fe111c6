"""Robot feedback: the latest JointState from the robot driver, and whether it has gone stale.

``FeedbackMonitor`` is the pure logic (latest sample, its arrival time on the monotonic clock,
staleness). ``RobotFeedback`` binds it to the ``<prefix>/robot/state`` subscriber. Two ways of
receiving fit the two users:

- the service's executor keeps a callback subscriber so the arrival time is the real one even if
  nobody looks for a while (planning asks "where is the robot now, and is that fresh?"); the
  callback only notes the newest sample and its arrival time, ``poll()`` decodes it when asked
  (decoding 1000 states a second in the service cost CPU a 2-core cell PC lacks);
- the control loop polls a one-slot ring channel once per cycle, so no Zenoh thread takes the
  GIL at arbitrary moments inside the timing-critical process; its arrival times are exact to
  one control cycle.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import zenoh

from skillcell.proto import skillcell_pb2 as pb


@dataclass(frozen=True, eq=False)
class JointFeedback:
    """One robot state report.

    Attributes
    ----------
    q : array, shape (n_joints,)
        Measured joint positions (rad or m).
    qd : array, shape (n_joints,)
        Measured joint velocities (zeros when the driver does not report them).
    stamp : float
        The driver's own time stamp, seconds.
    received_at : float
        Arrival time on this process's monotonic clock (``time.perf_counter``).
    names : tuple of str
        Joint names as the driver sent them (may be empty).
    """

    q: np.ndarray
    qd: np.ndarray
    stamp: float
    received_at: float
    names: tuple[str, ...] = ()


class FeedbackMonitor:
    """Latest feedback and its age.

    Parameters
    ----------
    stale_after_s : float
        Feedback older than this is stale (default config: 0.1 s).
    n_joints : int, optional
        When given, reports with another number of joints are refused (counted in
        ``rejected``) instead of replacing good feedback.
    """

    def __init__(self, stale_after_s: float, n_joints: int | None = None) -> None:
        if not stale_after_s > 0:
            raise ValueError(f"stale_after_s must be positive, got {stale_after_s}")
        self.stale_after_s = float(stale_after_s)
        self.n_joints = n_joints
        self.received = 0
        self.rejected = 0
        self.last_error = ""
        self._latest: JointFeedback | None = None
        self._lock = threading.Lock()

    def update(self, feedback: JointFeedback) -> bool:
        """Take a new report; returns False (and counts it) when it is unusable."""
        q, qd = feedback.q, feedback.qd
        problem = ""
        if q.ndim != 1 or q.shape != qd.shape:
            problem = f"q shape {q.shape} and qd shape {qd.shape} do not match"
        elif self.n_joints is not None and q.shape[0] != self.n_joints:
            problem = f"expected {self.n_joints} joints, got {q.shape[0]}"
        elif not (np.isfinite(q).all() and np.isfinite(qd).all()):
            problem = "non-finite joint values"
        if problem:
            self.reject(problem)
            return False
        with self._lock:
            self.received += 1
            self._latest = feedback
        return True

    def reject(self, reason: str) -> None:
        """Count an unusable report and remember why."""
        with self._lock:
            self.rejected += 1
            self.last_error = reason

    def latest(self) -> JointFeedback | None:
        with self._lock:
            return self._latest

    def age(self, now: float | None = None) -> float | None:
        """Seconds since the latest good report arrived, or None if none ever did."""
        latest = self.latest()
        if latest is None:
            return None
        return (time.perf_counter() if now is None else now) - latest.received_at

    def is_stale(self, now: float | None = None) -> bool:
        """True when no report arrived within ``stale_after_s`` (or never)."""
        age = self.age(now)
        return age is None or age > self.stale_after_s

    def fresh(self, now: float | None = None) -> JointFeedback | None:
        """The latest report if it is fresh, else None."""
        latest = self.latest()
        if latest is None:
            return None
        now = time.perf_counter() if now is None else now
        return latest if now - latest.received_at <= self.stale_after_s else None


Decoder = Callable[[bytes, float], JointFeedback]
"""Turns a JointState payload and its arrival time into ``JointFeedback`` (raises ValueError)."""


class SubscriberDeclarer(Protocol):
    """What declares the subscriber: a ``zenoh.Session``, or a component's ``ServiceContext``
    (which undeclares it with the component's other entities)."""

    def declare_subscriber(self, key: str, handler: Any) -> Any: ...


class RobotFeedback:
    """The ``<prefix>/robot/state`` subscriber feeding a ``FeedbackMonitor``.

    Parameters
    ----------
    declarer : zenoh.Session or ServiceContext
        Declares the subscriber. :meth:`close` undeclares it; a ``ServiceContext`` does that
        itself when the service stops.
    key : str
        The robot state key expression.
    monitor : FeedbackMonitor
    decode : callable
        Payload decoder (see ``decode_joint_state``).
    polled : bool
        False: a callback subscriber (arrival time exact). True: a one-slot ring channel read by
        ``poll()``, for the control loop.

    Call ``poll()`` before reading the monitor: it decodes what arrived since (in both modes).
    """

    def __init__(
        self,
        declarer: SubscriberDeclarer,
        key: str,
        monitor: FeedbackMonitor,
        decode: Decoder,
        *,
        polled: bool = False,
    ) -> None:
        self.monitor = monitor
        self._decode = decode
        self._polled = polled
        self._pending: tuple[zenoh.Sample, float] | None = None
        self._pending_lock = threading.Lock()
        if polled:
            self._subscriber = declarer.declare_subscriber(key, zenoh.handlers.RingChannel(1))
        else:
            self._subscriber = declarer.declare_subscriber(key, self._on_sample)

    def _take(self, sample: zenoh.Sample, now: float) -> None:
        try:
            feedback = self._decode(sample.payload.to_bytes(), now)
        except (ValueError, TypeError) as error:
            self.monitor.reject(f"undecodable robot state: {error}")
            return
        self.monitor.update(feedback)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        now = time.perf_counter()
        with self._pending_lock:
            self._pending = (sample, now)

    def poll(self) -> None:
        """Decode the newest sample that arrived since the last poll; cheap when none did."""
        if self._polled:
            sample = self._subscriber.handler.try_recv()
            if sample is not None:
                self._take(sample, time.perf_counter())
            return
        with self._pending_lock:
            pending, self._pending = self._pending, None
        if pending is not None:
            self._take(*pending)

    def close(self) -> None:
        self._subscriber.undeclare()


def decode_joint_state(payload: bytes, received_at: float) -> JointFeedback:
    """A JointState payload as JointFeedback (raises ValueError when malformed)."""
    message = pb.JointState()
    try:
        message.ParseFromString(payload)
    except Exception as error:  # protobuf raises its own DecodeError type
        raise ValueError(str(error)) from error
    # fromiter: a third of np.array's cost on a repeated field (this runs every control cycle).
    n = len(message.q)
    q = np.fromiter(message.q, float, n)
    n_qd = len(message.qd)
    qd = np.fromiter(message.qd, float, n_qd) if n_qd else np.zeros(n)
    return JointFeedback(
        q=q,
        qd=qd,
        stamp=message.time,
        received_at=received_at,
        names=tuple(message.joint_names),
    )
