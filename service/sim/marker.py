"""A tracker stand-in that measures a marker on the robot's flange, for ``skillcell calibrate``.

Honest in the ways that matter for a calibration: it knows a ground truth the service does not
(``base_T_tracker``, ``flange_T_marker``: :class:`MarkerTruth`), it measures from the joint
states the robot driver publishes on ``<prefix>/robot/state`` (the robot's actual joints, not
the setpoints), in its own frame, with Gaussian noise per axis (position σ, rotation-vector σ)
and a latency: a sample is stamped with the tracker time it was measured at and published
``latency_s`` later, on ``<prefix>/tracker/<marker>/pose`` at ``rate_hz``.

A bad measurement on demand (:class:`Reflection`): while the robot is at one joint
configuration, the first time (or the first few times) it comes there, the marker is measured
off by a fixed offset, as a reflection on the marker or a half-occluded marker makes a real
tracker do; later visits measure cleanly. ``skillcell calibrate`` must then measure that pose
once more and keep it (tests/integration/test_integration_calibration.py).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import zenoh
from google.protobuf.message import DecodeError

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import Keys
from skillcell.robot.model import RobotModel


@dataclass(frozen=True, eq=False)
class MarkerTruth:
    """The hidden ground truth and the sensor model.

    Attributes
    ----------
    base_T_tracker : pinocchio.SE3
    flange_T_marker : pinocchio.SE3
    noise_m : float
        Position noise σ per axis (m).
    noise_rad : float
        Rotation noise σ per axis of the rotation vector (rad).
    latency_s : float
    """

    base_T_tracker: pin.SE3
    flange_T_marker: pin.SE3
    noise_m: float = 1e-4
    noise_rad: float = math.radians(0.05)
    latency_s: float = 0.02

    def measure(self, base_T_flange: pin.SE3, rng: np.random.Generator | None = None) -> pin.SE3:
        """``tracker_T_marker`` for a flange pose, with noise when ``rng`` is given."""
        exact = self.base_T_tracker.actInv(base_T_flange * self.flange_T_marker)
        if rng is None:
            return exact
        noise = np.concatenate(
            [rng.normal(0.0, self.noise_m, 3), rng.normal(0.0, self.noise_rad, 3)]
        )
        return pin.SE3(exact.rotation @ pin.exp3(noise[3:]), exact.translation + noise[:3])


@dataclass(frozen=True, eq=False)
class Reflection:
    """Where and how the stand-in measures badly.

    Attributes
    ----------
    q : array, shape (n_joints,)
        The joint configuration (rad) at which the marker is measured badly.
    offset_mm, offset_deg : float
        The bad measurement is the true one moved by ``offset_mm`` along the tracker frame's
        (1, -1, 1)/√3 and turned by ``offset_deg`` about the marker's (1, 1, 0)/√2, noise on top.
    visits : int
        How many visits are bad: 1 (the first only) by default, 0 for every one.
    tolerance_rad : float
        At ``q``: every joint within this of it.
    """

    q: np.ndarray
    offset_mm: float = 5.0
    offset_deg: float = 2.0
    visits: int = 1
    tolerance_rad: float = 1e-3

    @property
    def offset(self) -> pin.SE3:
        """The spoiling transform: translation in the tracker frame, rotation in the marker's."""
        move = np.array([1.0, -1.0, 1.0]) / math.sqrt(3.0) * self.offset_mm / 1e3
        turn = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0) * math.radians(self.offset_deg)
        return pin.SE3(pin.exp3(turn), move)


class ReflectionVisits:
    """Counts the robot's visits to :attr:`Reflection.q` and says when a measurement is bad."""

    def __init__(self, reflection: Reflection) -> None:
        self.reflection = reflection
        self.visits = 0
        self._inside = False

    def spoils(self, q: np.ndarray) -> bool:
        """Whether the measurement at joints ``q`` is a bad one (call once per measurement)."""
        near = bool(np.max(np.abs(q - self.reflection.q)) <= self.reflection.tolerance_rad)
        if near and not self._inside:
            self.visits += 1
        self._inside = near
        return near and (self.reflection.visits == 0 or self.visits <= self.reflection.visits)


def spoiled(pose: pin.SE3, offset: pin.SE3) -> pin.SE3:
    """``pose`` (tracker_T_marker) moved by ``offset``'s translation in the tracker frame and
    turned by its rotation in the marker frame."""
    return pin.SE3(pose.rotation @ offset.rotation, pose.translation + offset.translation)


def parse_frame(text: str) -> pin.SE3:
    """``"x,y,z,roll,pitch,yaw"`` (m, deg, fixed axes x y z) as SE3; ValueError otherwise."""
    values = [float(v) for v in text.split(",")]
    if len(values) != 6 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"a frame is x,y,z,roll,pitch,yaw (m, deg), got {text!r}")
    rpy = np.radians(values[3:])
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.array(values[:3]))


def sample_message(pose: pin.SE3, tool: str, time_s: float, sequence: int) -> pb.TrackerSample:
    x, y, z, w = pin.Quaternion(pose.rotation).coeffs().tolist()
    px, py, pz = pose.translation.tolist()
    return pb.TrackerSample(
        time=time_s,
        tool=tool,
        position=pb.Vector3(x=px, y=py, z=pz),
        orientation=pb.Quaternion(x=x, y=y, z=z, w=w),
        sequence=sequence,
    )


def run_marker_tracker(
    session: zenoh.Session,
    keys: Keys,
    robot: RobotModel,
    truth: MarkerTruth,
    tool: str,
    stop: threading.Event,
    *,
    rate_hz: float = 100.0,
    seed: int = 0,
    reflection: Reflection | None = None,
) -> int:
    """Measure and publish until ``stop``; returns the number of samples published.

    No sample goes out before the first JointState arrives (the tracker sees no marker). With a
    ``reflection``, the measurements at its joint configuration are spoiled as it says.
    """
    if reflection is not None and reflection.q.shape != (robot.n_joints,):
        raise ValueError(
            f"the reflection's configuration has {reflection.q.size} joints, the robot "
            f"{robot.n_joints}"
        )
    visits = ReflectionVisits(reflection) if reflection is not None else None
    rng = np.random.default_rng(seed)
    flange = robot.with_tcp(pin.SE3.Identity())
    data = flange.new_data()
    states = session.declare_subscriber(keys.robot_state, zenoh.handlers.RingChannel(1))
    publisher = session.declare_publisher(
        keys.tracker_pose(tool),
        encoding=codec.encoding_for(pb.TrackerSample),
        congestion_control=zenoh.CongestionControl.BLOCK,
    )
    token = session.liveliness().declare_token(keys.alive("sim-marker-tracker"))
    q: np.ndarray | None = None
    pending: deque[tuple[float, bytes]] = deque()
    origin = time.monotonic()
    period = 1.0 / rate_hz
    published = 0
    sequence = 0
    next_due = origin
    try:
        while not stop.is_set():
            while (sample := states.handler.try_recv()) is not None:
                try:  # a new message each time: a reused one keeps every parse (upb arena)
                    state = pb.JointState.FromString(sample.payload.to_bytes())
                except DecodeError:
                    continue
                if len(state.q) == robot.n_joints:
                    q = np.array(state.q, dtype=float)
            now = time.monotonic()
            if q is not None and now >= next_due:
                pose = truth.measure(flange.tcp_pose(q, data), rng)
                if visits is not None and visits.spoils(q):
                    pose = spoiled(pose, visits.reflection.offset)
                message = sample_message(pose, tool, now - origin, sequence)
                pending.append((now + truth.latency_s, message.SerializeToString()))
                sequence += 1
                next_due += period
                if next_due < now:
                    next_due = now + period
            while pending and pending[0][0] <= now:
                publisher.put(pending.popleft()[1])
                published += 1
            time.sleep(0.001)
    finally:
        token.undeclare()
        publisher.undeclare()
        states.undeclare()
    return published
