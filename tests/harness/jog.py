"""Another commander moving the genuine robot while the service is idle: a teach pendant's jog.

:class:`Jog` publishes its own ``JointSetpoint`` stream on ``<prefix>/robot/setpoint`` (what a
pendant or a second program driving the robot does): one joint from where the driver measures
it, a cosine profile, at rest to at rest, well within the robot's limits. The driver follows
it and reports genuine states (its id, its sequence); nothing on ``robot/state`` is forged. The
service therefore sees its robot move although it commanded nothing: what the start-distance
check (issue 25) is for.
"""

from __future__ import annotations

import math
import threading
import time

import zenoh

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import Keys
from skillcell.service.node.config import ZenohSection
from skillcell.service.node.zenoh_config import client_config


class Jog:
    """A jerk-free move of ``joint`` by ``distance`` rad over ``duration_s`` (use in ``with``).

    Parameters
    ----------
    endpoint : str
        The service's listen endpoint; the jog connects there as a Zenoh client (as the
        spoofer does: the service routes the driver's states to a client).
    keys : Keys
    joint : int
        Index of the joint to move.
    distance : float
        rad, signed.
    duration_s : float
    rate_hz : float
        Setpoint rate (the driver's control rate).
    """

    def __init__(
        self,
        endpoint: str,
        keys: Keys,
        joint: int,
        distance: float,
        duration_s: float,
        rate_hz: float = 500.0,
    ) -> None:
        self.joint, self.distance, self.duration_s, self.rate_hz = (
            joint, distance, duration_s, rate_hz,
        )  # fmt: skip
        conf = client_config(ZenohSection(listen=[endpoint]), timeout_s=20)
        conf.insert_json5("mode", '"client"')
        self._session = session = zenoh.open(conf)
        self._latest = pb.JointState()
        self._lock = threading.Lock()
        self._states = session.declare_subscriber(keys.robot_state, self._on_state)
        self._publisher = session.declare_publisher(
            keys.robot_setpoint,
            encoding=codec.encoding_for(pb.JointSetpoint),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        self._thread: threading.Thread | None = None
        self.began_at: float | None = None  # time.monotonic() of the first setpoint
        self.start_q: list[float] = []

    def _on_state(self, sample: zenoh.Sample) -> None:
        state = pb.JointState()
        state.ParseFromString(sample.payload.to_bytes())
        with self._lock:
            self._latest = state

    def measured(self, timeout: float = 5.0) -> pb.JointState:
        """The driver's latest state (waits for the first)."""
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                if self._latest.q:
                    copy = pb.JointState()
                    copy.CopyFrom(self._latest)
                    return copy
            if time.monotonic() > deadline:
                raise AssertionError("no robot state heard")
            time.sleep(0.01)

    def offset_at(self, elapsed: float) -> tuple[float, float, float]:
        """(position, velocity, acceleration) of the moved joint ``elapsed`` s into the jog."""
        s = min(max(elapsed / self.duration_s, 0.0), 1.0)
        w = math.pi / self.duration_s
        half = 0.5 * self.distance
        return (
            half * (1.0 - math.cos(math.pi * s)),
            half * w * math.sin(math.pi * s),
            half * w * w * math.cos(math.pi * s) if s < 1.0 else 0.0,
        )

    def start(self) -> None:
        """Begin at the robot's measured position; returns at once (the jog runs in a thread)."""
        state = self.measured()
        self.start_q = list(state.q)
        n = len(self.start_q)
        period = 1.0 / self.rate_hz
        cycles = round(self.duration_s * self.rate_hz) + 1

        def publish() -> None:
            setpoint = pb.JointSetpoint(joint_names=state.joint_names)
            next_at = time.perf_counter()
            for index in range(cycles):
                q, qd, qdd = list(self.start_q), [0.0] * n, [0.0] * n
                offset, qd[self.joint], qdd[self.joint] = self.offset_at(index * period)
                q[self.joint] += offset
                setpoint.sequence, setpoint.time = index, index * period
                setpoint.q[:], setpoint.qd[:], setpoint.qdd[:] = q, qd, qdd
                self._publisher.put(setpoint.SerializeToString())
                next_at += period
                delay = next_at - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)

        self.began_at = time.monotonic()
        self._thread = threading.Thread(target=publish, name="jog", daemon=True)
        self._thread.start()

    def join(self) -> None:
        """Wait for the last setpoint (the robot is then at rest at the jog's end)."""
        if self._thread is not None:
            self._thread.join(timeout=self.duration_s + 10)
            self._thread = None

    def __enter__(self) -> Jog:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.join()
        self._states.undeclare()
        self._publisher.undeclare()
        self._session.close()
