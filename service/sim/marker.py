"""A tracker stand-in that measures a marker on the robot's flange, for ``skillcell calibrate``.

Honest in the ways that matter for a calibration: it knows a ground truth the service does not
(``base_T_tracker``, ``flange_T_marker``: :class:`MarkerTruth`), it measures from the joint
states the robot driver publishes on ``<prefix>/robot/state`` (the robot's actual joints, not
the setpoints), in its own frame, with Gaussian noise per axis (position σ, rotation-vector σ)
and a latency: a sample is stamped with the tracker time it was measured at and published
``latency_s`` later, on ``<prefix>/tracker/<marker>/pose`` at ``rate_hz``.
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
) -> int:
    """Measure and publish until ``stop``; returns the number of samples published.

    No sample goes out before the first JointState arrives (the tracker sees no marker).
    """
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
