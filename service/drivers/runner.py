"""Serve any :class:`~skillcell.service.drivers.contract.RobotDriver` on the Zenoh robot keys.

One runner for every kind, so that what the service relies on is the same whichever robot is
behind it: the setpoint limit check (:class:`skillcell.robot.limit_check.SetpointLimitChecker`,
the last guard before the controller), the sequence and staleness checks, the process signal on
``<prefix>/robot/io``, and every JointState stamped with the driver id, a sequence number one
higher per state and the driver's clock, while the liveliness token
``<prefix>/alive/driver/<id>`` is declared.

Three parts, apart: :class:`DriverRunner` declares the session's entities (set-up), its
:meth:`~DriverRunner.cycle` is the real-time loop body (read → take setpoints and commands →
write → publish), and :meth:`~DriverRunner.finish` writes the report and undeclares.
:func:`serve_driver` runs the three with a :class:`~skillcell.service.runtime.paced_loop.PacedLoop`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh
from google.protobuf.message import DecodeError

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import Keys
from skillcell.robot.limit_check import QUANTITIES, LimitViolation, SetpointLimitChecker
from skillcell.robot.limits import JointLimits
from skillcell.service.drivers.contract import Command, DriverFault, RobotDriver
from skillcell.service.drivers.process_log import ProcessLog
from skillcell.service.node.events import EventPublisher, RateLimiter, cut
from skillcell.service.runtime.paced_loop import PacedLoop


@dataclass
class DriverReport:
    """What the runner saw; printed as JSON when a driver process exits."""

    kind: str = ""
    driver_id: str = ""
    setpoints: int = 0
    rejected_setpoints: int = 0
    # Setpoints over a limit that the runner did not pass on (``enforce_limits``).
    refused_setpoints: int = 0
    violations: int = 0
    violations_by_quantity: dict[str, int] = field(
        default_factory=lambda: dict.fromkeys(QUANTITIES, 0)
    )
    first_violations: list[str] = field(default_factory=list)
    sequence_gaps: int = 0
    sequence_lost: int = 0
    stale_holds: int = 0
    states_published: int = 0
    # max over cycles of |last command − measured| (rad): the robot's lag behind its setpoints.
    max_tracking_error: float = 0.0
    max_limit_ratio: dict[str, float] = field(default_factory=dict)
    last_error: str = ""
    # The process commands received on <prefix>/robot/io, each with where on the path it acted
    # (service.drivers.process_log).
    process_commands: int = 0
    process_switches: list[dict] = field(default_factory=list)
    # Setpoints and commands past the log's bound, not logged (the switches cover the start).
    process_log_dropped: int = 0
    # The measured TCP's distance from the setpoints' TCP path (mm: p50, p99, max), None when
    # the driver measured nothing or no TCP was given.
    tcp_deviation_mm: dict[str, float] | None = None
    # A fault that ended the run (protective stop, lost connection...), empty when none did.
    fault: str = ""
    driver: dict[str, Any] = field(default_factory=dict)


@dataclass
class RunnerOptions:
    """How the runner serves a driver.

    Attributes
    ----------
    rate_hz : float
        Control rate: one read / write / JointState per period.
    driver_id : str
        Stamped on every JointState and named by the liveliness token.
    stale_setpoint_s : float
        During motion, no setpoint for this long means the stream is stale: the driver holds.
    enforce_limits : bool
        A setpoint over a limit is not written: the driver holds until a setpoint at rest at
        the robot's position starts a new stream. False (the ``sim`` kind): flagged and passed
        on, the stand-in's point being to tell.
    tcp_positions : callable, optional
        Joints (n, n_joints) → TCP positions (n, 3): the report says where on the path each
        process command acted.
    process_response_s : float
        The tool's response time after a command (a spray gun's opening), for the report.
    event_source : str
        The Events' source and kind prefix (``sim_robot`` for ``skillcell sim-robot``).
    """

    rate_hz: float
    driver_id: str = "sim"
    stale_setpoint_s: float = 0.1
    enforce_limits: bool = True
    tcp_positions: Callable[[np.ndarray], np.ndarray] | None = None
    process_response_s: float = 0.0
    event_source: str = "driver"


class SetpointGuard:
    """The checks in front of every driver: shape, finite values, sequence, limits.

    Parameters
    ----------
    limits : JointLimits
    report : DriverReport
        Counts what it saw.
    """

    MOVING_VELOCITY = 1e-6  # rad/s: below this a command is "at rest"
    RESTART_TOLERANCE = 1e-3  # rad: a refused stream restarts at the robot's position

    def __init__(self, limits: JointLimits, report: DriverReport) -> None:
        self.checker = SetpointLimitChecker(limits)
        self.n = limits.lower.shape[0]
        self.report = report
        self._last_sequence: int | None = None
        self.refusing = False

    def take(
        self, sequence: int, time_s: float, arrays: tuple[np.ndarray, np.ndarray, np.ndarray]
    ) -> tuple[Command | None, list[LimitViolation]]:
        """A received setpoint → the command to pass on (None: rejected) and its violations."""
        report = self.report
        q, qd, qdd = (np.asarray(a, dtype=float) for a in arrays)
        qd = qd if qd.size else np.zeros_like(q)
        qdd = qdd if qdd.size else np.zeros_like(q)
        if any(a.shape != (self.n,) or not np.isfinite(a).all() for a in (q, qd, qdd)):
            report.rejected_setpoints += 1
            report.last_error = (
                f"setpoint {sequence}: expected {self.n} finite joint values, "
                f"got q {q.shape} qd {qd.shape} qdd {qdd.shape}"
            )
            return None, []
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
        return Command(sequence, time_s, q, qd, qdd), found

    def restarts_at(self, command: Command, measured_q: np.ndarray) -> bool:
        """A refused stream may go on only from rest at the robot's measured position."""
        return bool(
            np.max(np.abs(command.qd)) <= self.MOVING_VELOCITY
            and np.max(np.abs(command.q - measured_q)) <= self.RESTART_TOLERANCE
        )


class DriverRunner:
    """Set-up of one driver on the robot keys; :meth:`cycle` per period; :meth:`finish` once.

    The driver must be configured and activated before; the runner deactivates it in
    :meth:`finish`.
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        driver: RobotDriver,
        limits: JointLimits,
        options: RunnerOptions,
    ) -> None:
        self.driver = driver
        self.options = options
        info = driver.info()
        self.names = tuple(info.joint_names)
        self.report = DriverReport(kind=info.kind, driver_id=options.driver_id)
        self.guard = SetpointGuard(limits, self.report)
        self.events = EventPublisher(session, keys.events)
        self._setpoints = session.declare_subscriber(
            keys.robot_setpoint, zenoh.handlers.FifoChannel(8192)
        )
        self._io = session.declare_subscriber(keys.robot_io, zenoh.handlers.FifoChannel(1024))
        self._publisher = session.declare_publisher(
            keys.robot_state,
            encoding=codec.encoding_for(pb.JointState),
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        self._token = session.liveliness().declare_token(keys.alive_driver(options.driver_id))
        self.process_log = ProcessLog(len(self.names))
        self._limiter = RateLimiter(1.0)
        self._state = pb.JointState(joint_names=self.names, driver_id=options.driver_id)
        self._last: Command | None = None  # the newest command written
        self._last_setpoint_at: float | None = None
        self._holding = False
        self._process_on = False
        self.clock = time.perf_counter
        self.origin = self.clock()
        self._polled = self.origin  # the previous cycle's poll: what is read now arrived after it
        self.fault: DriverFault | None = None
        self.events.info(
            options.event_source,
            f"{options.event_source}.started",
            f"{info.kind} driver {options.driver_id!r}: {info.description or len(self.names)} "
            f"joints at {options.rate_hz:g} Hz",
            home=",".join(f"{v:.4f}" for v in driver.state.q),
            driver_kind=info.kind,
            **info.details,
        )

    # ------------------------------------------------------------------ the real-time cycle

    def cycle(self, index: int) -> bool:
        """One control period: read, take what arrived, write, publish. False: stop."""
        now = self.clock()
        since, self._polled = self._polled, now
        if self._failed(self.driver.read(now)):
            return False
        newest = None
        while (sample := self._setpoints.handler.try_recv()) is not None:
            newest = self._take_setpoint(sample, now, since) or newest
        while (sample := self._io.handler.try_recv()) is not None:
            if self._failed(self._take_process(sample, now, since)):
                return False
        if self.fault is not None:  # a hold for a refused setpoint failed
            return False
        if newest is None and self._went_stale(now):
            stale_ms = self.options.stale_setpoint_s * 1e3
            if not self._hold(now, f"no setpoint for {stale_ms:.0f} ms during motion"):
                return False
        if self._failed(self.driver.write(None if self._holding else newest, now)):
            return False
        self._publish(now)
        return True

    def _take_setpoint(self, sample: zenoh.Sample, now: float, since: float) -> Command | None:
        report = self.report
        try:  # a new message each time: one reused keeps every parse in its upb arena
            received = pb.JointSetpoint.FromString(sample.payload.to_bytes())
        except DecodeError as error:
            return self._reject(f"undecodable setpoint: {error}")
        if received.joint_names and tuple(received.joint_names) != self.names:
            return self._reject(
                f"setpoint {received.sequence} names joints {list(received.joint_names)}, "
                f"this robot has {list(self.names)}"
            )
        arrays = (np.array(received.q), np.array(received.qd), np.array(received.qdd))
        command, found = self.guard.take(received.sequence, received.time, arrays)
        if command is None:
            return self._reject(report.last_error, counted=True)
        measured = self.driver.state.q
        self.process_log.take_setpoint(
            command.sequence, now, command.q, since, received.time, measured=measured
        )
        if found:
            self._tell_violation(found)
        if self.guard.refusing and not self.guard.restarts_at(command, measured):
            report.refused_setpoints += 1
            return None
        if found and self.options.enforce_limits:
            report.refused_setpoints += 1
            self._hold(now, "a setpoint over a limit refused")
            return None
        self.guard.refusing = False
        self._holding = False
        self._last, self._last_setpoint_at = command, now
        error = float(np.max(np.abs(command.q - measured)))
        report.max_tracking_error = max(report.max_tracking_error, error)
        return command

    def _take_process(self, sample: zenoh.Sample, now: float, since: float) -> DriverFault | None:
        try:  # a new message each time (see _take_setpoint)
            command = pb.ProcessCommand.FromString(sample.payload.to_bytes())
        except DecodeError as error:
            self.report.last_error = f"undecodable process command: {error}"
            return None
        self.process_log.take_command(command, now, since)
        self.report.process_commands += 1
        on = command.on and not self._holding
        self._process_on = on
        return self.driver.set_process(on, float(command.level) if on else 0.0)

    def _went_stale(self, now: float) -> bool:
        last = self._last
        return (
            not self._holding
            and last is not None
            and self._last_setpoint_at is not None
            and float(np.max(np.abs(last.qd))) > SetpointGuard.MOVING_VELOCITY
            and now - self._last_setpoint_at > self.options.stale_setpoint_s
        )

    def _hold(self, now: float, reason: str) -> bool:
        """Stale stream or refused setpoint: the driver stops where it is, the process off.

        With ``enforce_limits`` (a real robot) it then holds until a stream starts at rest at
        its measured position: setpoints that went on meanwhile would make it jump.
        """
        self._holding = True
        self.guard.refusing = self.options.enforce_limits
        self.report.stale_holds += 1
        source = self.options.event_source
        then = "until a stream starts at rest here" if self.guard.refusing else "holding"
        self.events.warning(
            source,
            f"{source}.setpoint_stale",
            f"{reason}: {then}",
            holds=self.report.stale_holds,
        )
        if self._process_on and self._failed(self.driver.set_process(False, 0.0)):
            return False
        self._process_on = False
        return not self._failed(self.driver.hold(now))

    def _publish(self, now: float) -> None:
        state, measured = self._state, self.driver.state
        state.time = now - self.origin
        state.sequence = self.report.states_published  # one higher per state, from 0
        state.q[:] = measured.q.tolist()
        state.qd[:] = measured.qd.tolist()
        self._publisher.put(state.SerializeToString())
        self.report.states_published += 1

    # ------------------------------------------------------------------ errors as Events

    def _failed(self, fault: DriverFault | None) -> bool:
        """True when ``fault`` ends the run (the loop stops; :meth:`finish` reports it)."""
        if fault is None:
            return False
        source = self.options.event_source
        self.report.last_error = f"{fault.code}: {fault.message}"
        if not fault.stopped:
            allowed, held = self._limiter.allow(fault.code)
            if allowed:
                self.events.warning(
                    source, f"{source}.{fault.code}", fault.message, not_reported_since_last=held
                )
            return False
        self.fault = fault
        self.report.fault = fault.code
        # The last state says why: the executor stops at once and names the robot's fault,
        # instead of waiting for its feedback to go stale.
        self._state.fault = cut(f"{fault.code}: {fault.message}", 300)
        self._publish(self.clock())
        self.events.error(
            source,
            f"{source}.{fault.code}",
            f"the robot stopped: {fault.message}; process off, driver leaving",
            driver_id=self.options.driver_id,
        )
        return True

    def _reject(self, reason: str, *, counted: bool = False) -> None:
        if not counted:
            self.report.rejected_setpoints += 1
            self.report.last_error = reason
        allowed, _ = self._limiter.allow("rejected")
        if allowed:
            source = self.options.event_source
            self.events.warning(
                source,
                f"{source}.setpoint_rejected",
                reason,
                total=self.report.rejected_setpoints,
            )

    def _tell_violation(self, found: list[LimitViolation]) -> None:
        allowed, held = self._limiter.allow("violation")
        if allowed:
            source = self.options.event_source
            self.events.error(
                source,
                f"{source}.limit_violation",
                "; ".join(v.describe(self.names) for v in found[:3]),
                total=self.report.violations,
                not_reported_since_last=held,
                refused=str(self.options.enforce_limits).lower(),
            )

    # ------------------------------------------------------------------ the end

    def finish(self) -> DriverReport:
        """Process off, deactivate, report, undeclare (not real-time)."""
        report = self.report
        if self._process_on and self.fault is None:
            self.driver.set_process(False, 0.0)
        self.driver.deactivate()
        report.max_limit_ratio = dict(self.guard.checker.max_ratio)
        report.process_switches = self.process_log.switches(
            self.options.tcp_positions, self.options.process_response_s, self.origin
        )
        report.tcp_deviation_mm = self.process_log.tcp_deviation_mm(self.options.tcp_positions)
        report.process_log_dropped = self.process_log.n_dropped
        report.driver = self.driver.figures()
        source = self.options.event_source
        self.events.info(
            source,
            f"{source}.stopped",
            f"{report.setpoints} setpoints, {report.violations} limit violations"
            + (f", ended by {report.fault}" if report.fault else ""),
            violations=report.violations,
            sequence_gaps=report.sequence_gaps,
            stale_holds=report.stale_holds,
        )
        self._token.undeclare()
        self._publisher.undeclare()
        self._setpoints.undeclare()
        self._io.undeclare()
        self.events.close()
        return report


def serve_driver(
    session: zenoh.Session,
    keys: Keys,
    driver: RobotDriver,
    limits: JointLimits,
    options: RunnerOptions,
    stop: threading.Event,
    *,
    ready: Callable[[], None] | None = None,
) -> DriverReport:
    """Configure and activate ``driver``, serve it until ``stop`` is set or it faults, report.

    A fault in :meth:`~RobotDriver.configure` or :meth:`~RobotDriver.activate` ends the run at
    once: the report's ``fault`` says why and nothing was declared.
    """
    for step in (driver.configure, lambda: driver.activate(time.perf_counter())):
        fault = step()
        if fault is not None:
            driver.deactivate()
            return DriverReport(
                kind=driver.kind,
                driver_id=options.driver_id,
                fault=fault.code,
                last_error=f"{fault.code}: {fault.message}",
            )
    runner = DriverRunner(session, keys, driver, limits, options)
    if ready is not None:
        ready()
    try:
        if driver.paced_by_controller:
            index = 0
            while runner.cycle(index) and not stop.is_set():
                index += 1
        else:
            PacedLoop(options.rate_hz).run(lambda i: runner.cycle(i) and not stop.is_set())
    finally:
        report = runner.finish()
    return report
