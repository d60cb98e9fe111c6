"""A robot-driver stand-in: consumes joint setpoints, reports joint states, flags limit violations.

The limits are checked by :class:`skillcell.robot.limit_check.SetpointLimitChecker`, the part a
real cell wants on its side of the wire too; this module adds the simulated joints
(:class:`SimRobotCore`) and the Zenoh loop around them (:func:`run_sim_robot`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import zenoh
from google.protobuf.message import DecodeError

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import Keys
from skillcell.robot.limit_check import QUANTITIES, LimitViolation, SetpointLimitChecker
from skillcell.robot.limits import JointLimits
from skillcell.service.node.events import EventPublisher, RateLimiter
from skillcell.service.runtime.paced_loop import PacedLoop
from skillcell.service.sim.process_log import ProcessLog

# ------------------------------------------------------------------------------ the robot


@dataclass
class SimRobotReport:
    """What the simulated robot saw; printed as JSON when it exits."""

    setpoints: int = 0
    rejected_setpoints: int = 0
    violations: int = 0
    violations_by_quantity: dict[str, int] = field(
        default_factory=lambda: dict.fromkeys(QUANTITIES, 0)
    )
    first_violations: list[str] = field(default_factory=list)
    sequence_gaps: int = 0
    sequence_lost: int = 0
    stale_holds: int = 0
    states_published: int = 0
    max_tracking_error: float = 0.0
    max_limit_ratio: dict[str, float] = field(default_factory=dict)
    last_error: str = ""
    # The process commands received on <prefix>/robot/io, each with where on the path it acted
    # (service.sim.process_log).
    process_commands: int = 0
    process_switches: list[dict] = field(default_factory=list)


class SimRobotCore:
    """The simulated joints: follow setpoints with an optional first-order lag, hold when stale.

    Parameters
    ----------
    limits : JointLimits
        The robot's limits, for flagging setpoints.
    home : array, shape (n_joints,)
        Start configuration.
    period_s : float
        Control period (one ``step`` per period).
    lag_s : float
        Time constant of the first-order lag between command and measured position (0: none).
    stale_setpoint_s : float
        During motion, no setpoint for this long means the stream is stale: hold.
    """

    MOVING_VELOCITY = 1e-6  # rad/s: below this the last command is "at rest"

    def __init__(
        self,
        limits: JointLimits,
        home: np.ndarray,
        period_s: float,
        *,
        lag_s: float = 0.0,
        stale_setpoint_s: float = 0.1,
    ) -> None:
        home = np.asarray(home, dtype=float)
        if home.shape != limits.lower.shape:
            raise ValueError(f"home has shape {home.shape}, expected {limits.lower.shape}")
        self.checker = SetpointLimitChecker(limits)
        self.period_s = period_s
        self.stale_setpoint_s = stale_setpoint_s
        # Fraction of the remaining error removed per period by the lag.
        self._alpha = 1.0 if lag_s <= 0 else 1.0 - float(np.exp(-period_s / lag_s))
        self.q = home.copy()
        self.qd = np.zeros_like(home)
        self.command = home.copy()
        self._command_velocity = np.zeros_like(home)
        self._last_setpoint_at: float | None = None
        self._last_sequence: int | None = None
        self.holding = False
        self.report = SimRobotReport()

    @property
    def moving(self) -> bool:
        return bool(np.max(np.abs(self._command_velocity)) > self.MOVING_VELOCITY)

    def take_setpoint(
        self, sequence: int, time_s: float, q: np.ndarray, qd: np.ndarray, now: float
    ) -> list[LimitViolation]:
        """A received setpoint; returns the limits it violates (it is applied even so, as a
        real driver with a safety layer off would: the point of the stand-in is to tell)."""
        report = self.report
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float) if len(qd) else np.zeros_like(q)
        if (
            q.shape != self.q.shape
            or qd.shape != self.q.shape
            or not (np.isfinite(q).all() and np.isfinite(qd).all())
        ):
            report.rejected_setpoints += 1
            report.last_error = (
                f"setpoint {sequence}: expected {self.q.shape[0]} finite joint values, "
                f"got q {q.shape} qd {qd.shape}"
            )
            return []
        if self._last_sequence is not None and sequence != self._last_sequence + 1:
            report.sequence_gaps += 1
            if sequence > self._last_sequence:
                report.sequence_lost += sequence - self._last_sequence - 1
        self._last_sequence = sequence
        report.setpoints += 1
        found = self.checker.check(sequence, time_s, q)
        if found:
            report.violations += len(found)
            for violation in found:
                report.violations_by_quantity[violation.quantity] += 1
                if len(report.first_violations) < 20:
                    report.first_violations.append(violation.describe())
        self.command = q
        self._command_velocity = qd
        self._last_setpoint_at = now
        self.holding = False
        return found

    def step(self, now: float) -> bool:
        """Advance one period; returns True when the setpoint stream just went stale."""
        went_stale = False
        if (
            self.moving
            and self._last_setpoint_at is not None
            and now - self._last_setpoint_at > self.stale_setpoint_s
        ):
            # Motion commanded but no more setpoints: hold where we are.
            self.command = self.q.copy()
            self._command_velocity = np.zeros_like(self.q)
            self.holding = True
            self.report.stale_holds += 1
            went_stale = True
        previous = self.q
        self.q = previous + self._alpha * (self.command - previous)
        self.qd = (self.q - previous) / self.period_s
        error = float(np.max(np.abs(self.command - self.q)))
        if error > self.report.max_tracking_error:
            self.report.max_tracking_error = error
        return went_stale


# ------------------------------------------------------------------------------ over Zenoh


def run_sim_robot(
    session: zenoh.Session,
    keys: Keys,
    core: SimRobotCore,
    joint_names: tuple[str, ...],
    rate_hz: float,
    stop: threading.Event,
    *,
    ready: Callable[[], None] | None = None,
    tcp_positions: Callable[[np.ndarray], np.ndarray] | None = None,
    process_response_s: float = 0.0,
    driver_id: str = "sim",
) -> SimRobotReport:
    """Serve as the robot driver until ``stop`` is set; returns what was seen.

    Every cycle: take every setpoint and process command received since the last one (FIFO
    channels, read here so no Zenoh thread competes for the GIL mid-cycle), step the joints,
    publish the JointState. ``tcp_positions`` (joints to TCP positions) lets the report say
    where on the path each process command acted, ``process_response_s`` after it arrived.
    Every state carries ``driver_id``, the id of the liveliness token declared while it runs.
    """
    events = EventPublisher(session, keys.events)
    setpoints = session.declare_subscriber(keys.robot_setpoint, zenoh.handlers.FifoChannel(8192))
    io = session.declare_subscriber(keys.robot_io, zenoh.handlers.FifoChannel(1024))
    process_log = ProcessLog(core.q.shape[0])
    command = pb.ProcessCommand()
    state_publisher = session.declare_publisher(
        keys.robot_state,
        encoding=codec.encoding_for(pb.JointState),
        priority=zenoh.Priority.REAL_TIME,
        express=True,
    )
    token = session.liveliness().declare_token(keys.alive_driver(driver_id))
    report = core.report
    limiter = RateLimiter(1.0)
    names = tuple(joint_names)
    state = pb.JointState(joint_names=names, driver_id=driver_id)
    received = pb.JointSetpoint()
    clock = time.perf_counter
    origin = clock()

    def take(sample: zenoh.Sample, now: float, since: float) -> None:
        try:
            received.ParseFromString(sample.payload.to_bytes())
        except DecodeError as error:
            report.rejected_setpoints += 1
            report.last_error = f"undecodable setpoint: {error}"
            return
        if received.joint_names and tuple(received.joint_names) != names:
            report.rejected_setpoints += 1
            report.last_error = (
                f"setpoint {received.sequence} names joints {list(received.joint_names)}, "
                f"this robot has {list(names)}"
            )
            return
        rejected = report.rejected_setpoints
        q = np.array(received.q)
        found = core.take_setpoint(received.sequence, received.time, q, np.array(received.qd), now)
        if report.rejected_setpoints == rejected:
            process_log.take_setpoint(received.sequence, now, q, since, received.time)
        if found:
            allowed, held = limiter.allow("violation")
            if allowed:
                events.error(
                    "sim_robot",
                    "sim_robot.limit_violation",
                    "; ".join(v.describe(names) for v in found[:3]),
                    total=report.violations,
                    not_reported_since_last=held,
                )
        if report.rejected_setpoints > rejected:
            allowed, held = limiter.allow("rejected")
            if allowed:
                events.warning(
                    "sim_robot",
                    "sim_robot.setpoint_rejected",
                    report.last_error,
                    total=report.rejected_setpoints,
                )

    polled = [origin]  # the previous cycle's poll: what is read now arrived after it

    def cycle(index: int) -> bool:
        now = clock()
        since, polled[0] = polled[0], now
        while (sample := setpoints.handler.try_recv()) is not None:
            take(sample, now, since)
        while (sample := io.handler.try_recv()) is not None:
            try:
                command.ParseFromString(sample.payload.to_bytes())
            except DecodeError as error:
                report.last_error = f"undecodable process command: {error}"
                continue
            process_log.take_command(command, now, since)
            report.process_commands += 1
        if core.step(now):
            events.warning(
                "sim_robot",
                "sim_robot.setpoint_stale",
                f"no setpoint for {core.stale_setpoint_s * 1e3:.0f} ms during motion: holding",
                holds=report.stale_holds,
            )
        state.time = now - origin
        state.sequence = index
        state.q[:] = core.q.tolist()
        state.qd[:] = core.qd.tolist()
        state_publisher.put(state.SerializeToString())
        report.states_published += 1
        return not stop.is_set()

    events.info(
        "sim_robot",
        "sim_robot.started",
        f"simulated robot with {len(names)} joints at {rate_hz:g} Hz",
        home=",".join(f"{v:.4f}" for v in core.q),
    )
    if ready is not None:
        ready()
    try:
        PacedLoop(rate_hz).run(cycle)
    finally:
        report.max_limit_ratio = dict(core.checker.max_ratio)
        report.process_switches = process_log.switches(tcp_positions, process_response_s, origin)
        events.info(
            "sim_robot",
            "sim_robot.stopped",
            f"{report.setpoints} setpoints, {report.violations} limit violations",
            violations=report.violations,
            sequence_gaps=report.sequence_gaps,
            stale_holds=report.stale_holds,
        )
        token.undeclare()
        state_publisher.undeclare()
        setpoints.undeclare()
        io.undeclare()
        events.close()
    return report
