"""A robot driver served by the real runner over real Zenoh on loopback, and a setpoint stream.

:class:`LoopbackDriver` runs :func:`skillcell.service.drivers.runner.serve_driver` in a thread
on a session that listens on a free 127.0.0.1 port (multicast scouting off); the test's own
session publishes setpoints and process commands the way the executor does and collects the
JointStates and Events. :func:`ruckig_stream` makes a jerk-limited stream for it.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import zenoh
from ruckig import InputParameter, OutputParameter, Result, Ruckig

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import Keys
from skillcell.robot.limits import JointLimits
from skillcell.service.drivers.contract import RobotDriver
from skillcell.service.drivers.runner import DriverReport, RunnerOptions, serve_driver
from skillcell.service.node.config import ZenohSection
from skillcell.service.node.zenoh_config import client_config, free_port, service_config


def ruckig_stream(
    start: np.ndarray, target: np.ndarray, limits: JointLimits, period_s: float
) -> np.ndarray:
    """Rest-to-rest jerk-limited setpoints, array shape (n, 3, n_joints): q, qd, qdd per cycle."""
    n = start.shape[0]
    otg, inp, out = Ruckig(n, period_s), InputParameter(n), OutputParameter(n)
    inp.current_position = start.tolist()
    inp.current_velocity = inp.current_acceleration = [0.0] * n
    inp.target_position = target.tolist()
    inp.max_velocity = limits.velocity.tolist()
    inp.max_acceleration = limits.acceleration.tolist()
    inp.max_jerk = limits.jerk.tolist()
    rows = []
    while True:
        result = otg.update(inp, out)
        rows.append([out.new_position, out.new_velocity, out.new_acceleration])
        out.pass_to_input(inp)
        if result == Result.Finished:
            return np.array(rows)
        assert result == Result.Working, result


class LoopbackDriver:
    """``with LoopbackDriver(driver, limits, options) as loop:`` … ``loop.report`` after."""

    def __init__(self, driver: RobotDriver, limits: JointLimits, options: RunnerOptions) -> None:
        self.keys = Keys("skillcell/test-drivers")
        self.driver, self.limits, self.options = driver, limits, options
        self.listen = ZenohSection(listen=[f"tcp/127.0.0.1:{free_port()}"])
        self.stop = threading.Event()
        self.ready = threading.Event()
        self.report: DriverReport | None = None
        self.states: list[pb.JointState] = []
        self.events: list[pb.Event] = []

    def __enter__(self) -> LoopbackDriver:
        self._robot_session = zenoh.open(service_config(self.listen))
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self.session = zenoh.open(client_config(self.listen, timeout_s=5.0))
        self._subs = [
            self.session.declare_subscriber(self.keys.robot_state, self._on_state),
            self.session.declare_subscriber(self.keys.events, self._on_event),
        ]
        self._setpoints = self.session.declare_publisher(
            self.keys.robot_setpoint,
            encoding=codec.encoding_for(pb.JointSetpoint),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        self._io = self.session.declare_publisher(
            self.keys.robot_io, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._thread.start()
        assert self.ready.wait(30), "the driver did not start"
        self.wait_for(lambda: len(self.states) > 5, "first states")
        return self

    def _serve(self) -> None:
        self.report = serve_driver(
            self._robot_session,
            self.keys,
            self.driver,
            self.limits,
            self.options,
            self.stop,
            ready=self.ready.set,
        )
        self.ready.set()

    def _on_state(self, sample: zenoh.Sample) -> None:
        self.states.append(pb.JointState.FromString(sample.payload.to_bytes()))

    def _on_event(self, sample: zenoh.Sample) -> None:
        self.events.append(pb.Event.FromString(sample.payload.to_bytes()))

    def wait_for(self, check, what: str, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while not check():
            assert time.monotonic() < deadline, f"{what}: not within {timeout:g} s"
            time.sleep(0.01)

    def stream(self, rows: np.ndarray, period_s: float, first_sequence: int = 0) -> None:
        """Publish setpoints (n, 3, n_joints) at the period (absolute deadlines)."""
        message = pb.JointSetpoint()
        start = time.perf_counter()
        for k, (q, qd, qdd) in enumerate(rows):
            message.sequence, message.time = first_sequence + k, k * period_s
            message.q[:], message.qd[:], message.qdd[:] = q.tolist(), qd.tolist(), qdd.tolist()
            self._setpoints.put(message.SerializeToString())
            delay = start + (k + 1) * period_s - time.perf_counter()
            if delay > 0:
                time.sleep(delay)

    def process(self, on: bool, sequence: int = 0) -> None:
        self._io.put(pb.ProcessCommand(sequence=sequence, on=on, level=1.0).SerializeToString())

    def liveliness_tokens(self) -> list[str]:
        return [
            str(reply.ok.key_expr)
            for reply in self.session.liveliness().get(f"{self.keys.prefix}/alive/**", timeout=2)
            if reply.ok is not None
        ]

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self._thread.join(timeout=10)
        for sub in self._subs:
            sub.undeclare()
        self.session.close()
        self._robot_session.close()
        assert not self._thread.is_alive(), "the runner did not stop"
