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

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import zenoh
from google.protobuf.message import DecodeError

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.node.events import cut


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
    driver_id : str
        Who measured it (``JointState.driver_id``; empty from a driver that does not say).
    sequence : int
        The driver's count of its states (+1 per state).
    fault : str
        Non-empty in a driver's last state when the robot stopped itself ("<code>: <message>").
    """

    q: np.ndarray
    qd: np.ndarray
    stamp: float
    received_at: float
    names: tuple[str, ...] = ()
    driver_id: str = ""
    sequence: int = 0
    fault: str = ""


class FeedbackMonitor:
    """Latest feedback of the configured driver, its age, and what was refused and why.

    Trusts nothing on the wire (issue 25): a state is taken only from ``driver_id`` while its
    liveliness token is alive (:meth:`set_driver_alive`), with the robot's joint count and
    names, finite values, a sequence that increases, a clock that does not go back and no
    implausible jump from the previous state. Anything else is counted by reason
    (``rejections``); a state of another publisher (another or no ``driver_id``) is *foreign*:
    counted per id and remembered, so that a motion neither starts nor goes on while somebody
    else speaks on the robot's keys (:meth:`disagreeing`). After ``stale_after_s`` of silence
    the sequence, clock and jump checks start afresh (a driver restarted).

    Parameters
    ----------
    stale_after_s : float
        Feedback older than this is stale (default config: 0.1 s).
    n_joints : int, optional
        When given, reports with another number of joints are refused.
    driver_id : str, optional
        The configured driver; None: any publisher (no identity, liveness or sequence checks).
    joint_names : tuple of str, optional
        The robot's joint names; a state naming others is refused (no names: not checked).
    max_jump_rad : float
        Largest plausible change of any joint between two consecutive states.
    foreign_hold_s : float
        A foreign state keeps the monitor :meth:`disagreeing` this long.

    Thread-safe: a Zenoh callback may update it while another thread reads it.
    """

    MAX_FOREIGN_IDS = 8  # distinct foreign ids remembered (a flood of ids must not grow memory)
    # At rest, for the start reference: reported speeds below REST_SPEED and the position
    # within REST_SPEED * REST_HOLD_S of where it stood REST_HOLD_S (driver time) before. The
    # reported qd alone is not enough: a driver that differences its positions (the sim) reports
    # qd = 0 in every cycle without a new setpoint, mid-move under another commander's stream,
    # and one that sends no qd reports zeros.
    REST_SPEED = 1e-3  # rad/s
    REST_HOLD_S = 0.1

    def __init__(
        self,
        stale_after_s: float,
        n_joints: int | None = None,
        *,
        driver_id: str | None = None,
        joint_names: tuple[str, ...] = (),
        max_jump_rad: float = float("inf"),
        foreign_hold_s: float = 1.0,
    ) -> None:
        if not stale_after_s > 0:
            raise ValueError(f"stale_after_s must be positive, got {stale_after_s}")
        self.stale_after_s = float(stale_after_s)
        self.n_joints = n_joints
        self.driver_id = driver_id
        self.joint_names = tuple(joint_names)
        self.max_jump_rad = float(max_jump_rad)
        self.foreign_hold_s = float(foreign_hold_s)
        self.received = 0
        self.rejected = 0
        self.rejections: dict[str, int] = {}
        self.sequence_gaps = 0
        self.foreign = 0
        self.foreign_ids: dict[str, int] = {}
        self.last_foreign_at: float | None = None  # perf_counter of the latest foreign state
        self.last_error = ""
        self.driver_alive = driver_id is None
        self.streak = 0  # consecutive states of the driver, none refused or lost in between
        self.rest_q: np.ndarray | None = None  # the last state confirmed at rest
        self._still: JointFeedback | None = None  # the first state where the robot stands now
        self._latest: JointFeedback | None = None
        self._lock = threading.Lock()

    def set_driver_alive(self, alive: bool) -> None:
        """The driver's liveliness token appeared (True) or went (False)."""
        with self._lock:
            self.driver_alive = alive
            self.streak = 0

    def note_foreign(self, driver_id: str, received_at: float) -> None:
        """A state on the robot's keys from another publisher than the driver."""
        with self._lock:
            self.foreign += 1
            self.streak = 0
            self.last_foreign_at = received_at
            label = driver_id or "<none>"
            if label in self.foreign_ids or len(self.foreign_ids) < self.MAX_FOREIGN_IDS:
                self.foreign_ids[label] = self.foreign_ids.get(label, 0) + 1
            self.last_error = f"robot state from {cut(label)!r}, not the driver {self.driver_id!r}"

    def update(self, feedback: JointFeedback) -> bool:
        """Take a new report; returns False (and counts it by reason) when it is refused."""
        if self.driver_id is not None and feedback.driver_id != self.driver_id:
            self.note_foreign(feedback.driver_id, feedback.received_at)
            return False
        reason, problem = self._shape_problem(feedback)
        with self._lock:
            previous = self._latest
            if previous is not None and (
                feedback.received_at - previous.received_at > self.stale_after_s
            ):
                previous = None  # after a silence: a restarted driver starts afresh
            if not reason and previous is not None and self.driver_id is not None:
                reason, problem = self._continuity_problem(previous, feedback)
            if reason:
                self._count(reason, problem)
                return False
            if previous is not None and feedback.sequence > previous.sequence + 1:
                self.sequence_gaps += 1  # lost states: taken, but no longer consecutive
                self.streak = 0
            self.streak += 1
            self.received += 1
            self._latest = feedback
            self._note_rest(feedback)
        return True

    def _note_rest(self, feedback: JointFeedback) -> None:
        """(Lock held.) ``rest_q`` := this state once the robot has stood still long enough."""
        still = self._still
        if float(np.max(np.abs(feedback.qd), initial=0.0)) >= self.REST_SPEED:
            self._still = None
        elif still is None or float(np.max(np.abs(feedback.q - still.q), initial=0.0)) > (
            self.REST_SPEED * self.REST_HOLD_S
        ):
            self._still = feedback
        elif feedback.stamp - still.stamp >= self.REST_HOLD_S:
            self.rest_q = feedback.q

    def _shape_problem(self, feedback: JointFeedback) -> tuple[str, str]:
        q, qd = feedback.q, feedback.qd
        if q.ndim != 1 or q.shape != qd.shape:
            return "shape", f"q shape {q.shape} and qd shape {qd.shape} do not match"
        if self.n_joints is not None and q.shape[0] != self.n_joints:
            return "joint_count", f"expected {self.n_joints} joints, got {q.shape[0]}"
        if self.joint_names and feedback.names and feedback.names != self.joint_names:
            return (
                "joint_names",
                f"joint names {cut(str(list(feedback.names)))} are not the robot's",
            )
        if not (np.isfinite(q).all() and np.isfinite(qd).all()):
            return "non_finite", "non-finite joint values"
        if not math.isfinite(feedback.stamp):
            return "non_finite", "non-finite time stamp"
        if not self.driver_alive:
            return "driver_not_alive", f"driver {self.driver_id!r} has no liveliness token"
        return "", ""

    def _continuity_problem(
        self, previous: JointFeedback, feedback: JointFeedback
    ) -> tuple[str, str]:
        if feedback.sequence <= previous.sequence:
            return "sequence", (
                f"sequence {feedback.sequence} after {previous.sequence} (replayed or reordered)"
            )
        if feedback.stamp < previous.stamp:
            return "time_backwards", f"time {feedback.stamp:.6f} s after {previous.stamp:.6f} s"
        lost = min(feedback.sequence - previous.sequence, 10)
        jump = float(np.max(np.abs(feedback.q - previous.q)))
        if jump > self.max_jump_rad * lost:
            return "jump", f"a {jump:.3f} rad jump in one state (at most {self.max_jump_rad:g})"
        return "", ""

    def _count(self, reason: str, problem: str) -> None:
        """(Lock held.) Count a refused report and remember why."""
        self.rejected += 1
        self.rejections[reason] = self.rejections.get(reason, 0) + 1
        self.last_error = problem
        self.streak = 0

    def reject(self, reason: str, kind: str = "undecodable") -> None:
        """Count an unusable report and remember why."""
        with self._lock:
            self._count(kind, reason)

    def disagreeing(self, now: float | None = None) -> str:
        """Why the robot's keys cannot be trusted now (a foreign publisher within
        ``foreign_hold_s``, or the driver without its token); empty when they can."""
        now = time.perf_counter() if now is None else now
        with self._lock:
            if not self.driver_alive:
                return f"robot driver {self.driver_id!r} is not alive (no liveliness token)"
            if self.last_foreign_at is not None and (
                now - self.last_foreign_at <= self.foreign_hold_s
            ):
                ids = ", ".join(repr(cut(i, 40)) for i in self.foreign_ids)
                return (
                    f"another publisher on the robot state key ({self.foreign} state(s) from "
                    f"{ids}; the driver is {self.driver_id!r})"
                )
        return ""

    def counts(self) -> dict[str, int]:
        """Received, refused by reason, foreign and lost, for status."""
        with self._lock:
            return {
                "received": self.received,
                "foreign": self.foreign,
                "sequence_gaps": self.sequence_gaps,
                **{f"rejected_{k}": v for k, v in sorted(self.rejections.items())},
            }

    def latest(self) -> JointFeedback | None:
        with self._lock:
            return self._latest

    def robot_fault(self) -> str:
        """The fault the driver's latest state names (it stopped the robot and left), empty
        when none: a driver that comes back sends states without one."""
        latest = self.latest()
        return "" if latest is None else latest.fault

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
        False: a callback subscriber (arrival time exact; every state's sender checked at once).
        Through a ``ServiceContext`` it is a :class:`~skillcell.service.node.streams.Stream`,
        which never holds up Zenoh's routing of the same states to the control process.
        True: a small ring channel drained by ``poll()``, for the control loop.
    on_foreign : callable, optional
        Called with the sender's id of each foreign state (callback mode, the callback's thread).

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
        on_foreign: Callable[[str], None] | None = None,
    ) -> None:
        self.monitor = monitor
        self._on_foreign = on_foreign
        self._decode = decode
        self._polled = polled
        self._pending: tuple[zenoh.Sample, float] | None = None
        self._pending_lock = threading.Lock()
        if polled:
            self._subscriber = declarer.declare_subscriber(
                key, zenoh.handlers.RingChannel(self.RING)
            )
        else:
            self._subscriber = declarer.declare_subscriber(key, self._on_sample)

    RING = 8  # states kept between two polls of the control loop (a spoofer at 4x the rate)

    def _take(self, sample: zenoh.Sample, now: float) -> None:
        try:
            feedback = self._decode(sample.payload.to_bytes(), now)
        except (ValueError, TypeError) as error:
            self.monitor.reject(f"undecodable robot state: {error}")
            return
        self.monitor.update(feedback)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Callback: every state's sender is checked (a foreign one must not hide behind the
        driver's next state); only the newest of the driver's waits for :meth:`poll`."""
        now = time.perf_counter()
        driver_id = self.monitor.driver_id
        if driver_id is not None:
            # A new message per state, never a reused one: parsing into the same protobuf
            # message keeps every parse's memory in its upb arena until the message is freed
            # (+457 bytes a state, ~14 MB a minute at 500 Hz: issue 25's soak).
            try:
                state = pb.JointState.FromString(sample.payload.to_bytes())
            except DecodeError as error:
                self.monitor.reject(f"undecodable robot state: {error}")
                return
            if state.driver_id != driver_id:
                self.monitor.note_foreign(state.driver_id, now)
                if self._on_foreign is not None:
                    self._on_foreign(state.driver_id)
                return
            if state.fault:  # the driver's last state: taken now, while its token still lives
                with self._pending_lock:
                    self._pending = None  # older than this one
                self._take(sample, now)
                return
        with self._pending_lock:
            self._pending = (sample, now)

    def poll(self) -> None:
        """Decode what arrived since the last poll (polled: every state in the ring, at most
        :attr:`RING`; callback: the newest); cheap when nothing did."""
        if self._polled:
            handler = self._subscriber.handler
            for _ in range(self.RING):
                sample = handler.try_recv()
                if sample is None:
                    return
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
        driver_id=message.driver_id,
        sequence=message.sequence,
        fault=message.fault,
    )


def watch_driver(session: zenoh.Session, key: str, monitor: FeedbackMonitor) -> Any:
    """A liveliness subscriber on the driver's token ``key`` (``Keys.alive_driver``) that tells
    ``monitor`` when the driver appears and goes (the tokens present now included). Its
    callback runs on a Zenoh thread, rarely (a token's put or delete). Returns it; the caller
    undeclares it."""

    def changed(sample: zenoh.Sample) -> None:
        monitor.set_driver_alive(sample.kind == zenoh.SampleKind.PUT)

    return session.liveliness().declare_subscriber(key, changed, history=True)
