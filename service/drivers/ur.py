"""The ``ur`` driver kind: a Universal Robots arm over RTDE, through the ``ur_rtde`` library.

Per control cycle, as ur_rtde's own servo examples run it: ``initPeriod()`` at the start
(:meth:`URDriver.read`), the actual joints from ``RTDEReceiveInterface`` (``getActualQ``,
``getActualQd``) and its robot and safety state, then ``servoJ(q, velocity, acceleration, dt,
lookahead_time, gain)`` with the newest setpoint and ``waitPeriod()`` at the end
(:meth:`URDriver.write`): the controller paces the loop (``paced_by_controller``), the runner
does not sleep on top. The process signal goes to a standard digital output or an analog
output (``RTDEIOInterface``). A stale setpoint stream or a refused setpoint ends servoing with
``servoStop``; the configured home is reached with ``moveJ`` at activation, the only move that
is not a stream of setpoints.

A protective stop, an emergency stop, a robot mode other than running, a refused servoJ or
I/O write and a lost connection are faults that stop the run (:class:`DriverFault` with
``stopped``): the runner switches the process off, publishes an error Event and leaves — its
liveliness token goes and its states stop, so the service's executor ends the execution as
stopped by the robot (lost feedback).

What was verified without a robot, and how to verify on URSim or a real UR: docs/drivers.md.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from skillcell.service.drivers.contract import (
    Command,
    DriverFault,
    DriverInfo,
    JointMeasurement,
    ProcessState,
    RobotDriver,
    not_realtime,
    realtime,
)
from skillcell.service.drivers.settings import URSettings

# RTDE robot_mode (UR's documentation): 7 = ROBOT_MODE_RUNNING.
ROBOT_MODE_RUNNING = 7
# RTDE safety_mode: 1 normal, 2 reduced; 3 protective stop, 6/7 (system/robot) emergency stop...
SAFETY_MODES_OK = (1, 2)
SERVO_STOP_DECELERATION = 2.0  # rad/s², servoStop's argument: a firm but not abrupt stop


@dataclass
class RTDEInterfaces:
    """The three ur_rtde interfaces of one robot (real ones, or a test's double)."""

    control: Any  # rtde_control.RTDEControlInterface
    receive: Any  # rtde_receive.RTDEReceiveInterface
    io: Any  # rtde_io.RTDEIOInterface


def connect_rtde(host: str, frequency: float) -> RTDEInterfaces:
    """Connect the real ur_rtde interfaces to ``host`` (raises RuntimeError when unreachable)."""
    import rtde_control
    import rtde_io
    import rtde_receive

    control = rtde_control.RTDEControlInterface(host, frequency)
    receive = rtde_receive.RTDEReceiveInterface(host, frequency)
    return RTDEInterfaces(control, receive, rtde_io.RTDEIOInterface(host))


class URDriver(RobotDriver):
    """A UR arm behind the driver contract.

    Parameters
    ----------
    joint_names : tuple of str
        The model's six joint names, base to wrist 3 (RTDE's order).
    settings : URSettings
    period_s : float
        The control period: servoJ's ``time`` argument.
    home : array, shape (6,), optional
        moveJ there at activation (None: start where the robot is).
    connect : callable, optional
        ``(host, frequency) -> RTDEInterfaces``; the real ur_rtde by default.
    """

    kind = "ur"
    paced_by_controller = True

    def __init__(
        self,
        joint_names: tuple[str, ...],
        settings: URSettings,
        period_s: float,
        *,
        home: np.ndarray | None = None,
        connect: Callable[[str, float], RTDEInterfaces] = connect_rtde,
    ) -> None:
        self.joint_names = tuple(joint_names)
        self.settings = settings
        self.period_s = period_s
        self.home = None if home is None else np.array(home, dtype=float)
        self._connect = connect
        self.rtde: RTDEInterfaces | None = None
        self.state = JointMeasurement.at_rest(np.zeros(len(self.joint_names)))
        self._target: list[float] | None = None  # the last servoJ target; None: not servoing
        self._period_start: Any = None
        self.servo_commands = 0
        self.servo_stops = 0
        self.process = ProcessState()

    # ------------------------------------------------------------------ not real-time

    @not_realtime
    def configure(self) -> DriverFault | None:
        settings = self.settings
        if len(self.joint_names) != 6:
            return DriverFault("model", f"a UR arm has 6 joints, the model {len(self.joint_names)}")
        if not settings.host:
            return DriverFault("bad_settings", "no robot address: --host or [driver.ur] host")
        if not 0.03 <= settings.lookahead_time_s <= 0.2 or not 100 <= settings.gain <= 2000:
            return DriverFault(
                "bad_settings", "servoJ needs lookahead_time_s in 0.03..0.2 and gain in 100..2000"
            )
        if settings.process_output not in ("digital", "analog"):
            return DriverFault("bad_settings", "process_output must be 'digital' or 'analog'")
        try:
            self.rtde = self._connect(settings.host, settings.rtde_frequency)
        except RuntimeError as error:
            return DriverFault("connection_lost", f"cannot connect to {settings.host}: {error}")
        return self._measure() or self._check_modes()

    @not_realtime
    def info(self) -> DriverInfo:
        settings = self.settings
        return DriverInfo(
            self.kind,
            self.joint_names,
            f"Universal Robots at {settings.host} over RTDE, servoJ lookahead "
            f"{settings.lookahead_time_s:g} s gain {settings.gain:g}, with",
            {"process_output": f"{settings.process_output}:{settings.process_output_index}"},
        )

    @not_realtime
    def activate(self, now: float) -> DriverFault | None:
        if self.home is None:
            return None
        settings = self.settings
        moved = self._call(
            lambda c: c.control.moveJ(
                self.home.tolist(), settings.move_speed, settings.move_acceleration
            )
        )
        if isinstance(moved, DriverFault):
            return moved
        if not moved:
            return DriverFault("move_refused", "moveJ to home was refused", stopped=True)
        return self._measure()

    @not_realtime
    def deactivate(self) -> None:
        """servoStop, process off, the control script stopped, every interface disconnected."""
        rtde = self.rtde
        if rtde is None:
            return
        if self._target is not None:
            self._call(lambda c: c.control.servoStop(SERVO_STOP_DECELERATION))
            self._target = None
        self._call(lambda c: self._write_output(c, False, 0.0))
        self._call(lambda c: c.control.stopScript())
        for interface in (rtde.control, rtde.receive, rtde.io):
            self._call(lambda _c, i=interface: i.disconnect())
        self.rtde = None

    @not_realtime
    def figures(self) -> dict[str, Any]:
        return {
            "host": self.settings.host,
            "servo_commands": self.servo_commands,
            "servo_stops": self.servo_stops,
            "process_switches": self.process.switches,
        }

    # ------------------------------------------------------------------ real-time

    @realtime
    def read(self, now: float) -> DriverFault | None:
        started = self._call(lambda c: c.control.initPeriod())
        if isinstance(started, DriverFault):
            return started
        self._period_start = started
        return self._check_modes() or self._measure()

    @realtime
    def write(self, command: Command | None, now: float) -> DriverFault | None:
        if command is not None:
            self._target = command.q.tolist()
        if self._target is not None:
            settings = self.settings
            target = self._target
            accepted = self._call(
                lambda c: c.control.servoJ(
                    target,
                    settings.servo_velocity,
                    settings.servo_acceleration,
                    self.period_s,
                    settings.lookahead_time_s,
                    settings.gain,
                )
            )
            if isinstance(accepted, DriverFault):
                return accepted
            if not accepted:
                return DriverFault("servo_refused", "servoJ was refused", stopped=True)
            self.servo_commands += 1
        if self._period_start is not None:
            start, self._period_start = self._period_start, None
            waited = self._call(lambda c: c.control.waitPeriod(start))
            if isinstance(waited, DriverFault):
                return waited
        return None

    @realtime
    def hold(self, now: float) -> DriverFault | None:
        if self._target is None:
            return None
        self._target = None
        self.servo_stops += 1
        stopped = self._call(lambda c: c.control.servoStop(SERVO_STOP_DECELERATION))
        if isinstance(stopped, DriverFault):
            return stopped
        return None if stopped else DriverFault("servo_stop_refused", "servoStop was refused")

    @realtime
    def set_process(self, on: bool, level: float) -> DriverFault | None:
        written = self._call(lambda c: self._write_output(c, on, level))
        if isinstance(written, DriverFault):
            return written
        if not written:
            state = "on" if on else "off"
            return DriverFault("io_refused", f"the process output refused {state}", stopped=True)
        self.process.set(on, level)
        return None

    # ------------------------------------------------------------------ helpers

    def _write_output(self, rtde: RTDEInterfaces, on: bool, level: float) -> bool:
        index = self.settings.process_output_index
        if self.settings.process_output == "digital":
            return bool(rtde.io.setStandardDigitalOut(index, on))
        return bool(rtde.io.setAnalogOutputVoltage(index, min(max(level, 0.0), 1.0) if on else 0))

    def _measure(self) -> DriverFault | None:
        q = self._call(lambda c: c.receive.getActualQ())
        if isinstance(q, DriverFault):
            return q
        qd = self._call(lambda c: c.receive.getActualQd())
        if isinstance(qd, DriverFault):
            return qd
        if len(q) != 6 or len(qd) != 6:
            return DriverFault("connection_lost", "RTDE sent no joint state", stopped=True)
        self.state = JointMeasurement(np.array(q, dtype=float), np.array(qd, dtype=float))
        return None

    def _check_modes(self) -> DriverFault | None:
        rtde = self.rtde
        if rtde is None:
            return DriverFault("connection_lost", "not connected", stopped=True)
        checks = self._call(
            lambda c: (
                c.receive.isConnected() and c.control.isConnected(),
                c.receive.isEmergencyStopped(),
                c.receive.isProtectiveStopped(),
                c.receive.getRobotMode(),
                c.receive.getSafetyMode(),
            )
        )
        if isinstance(checks, DriverFault):
            return checks
        connected, emergency, protective, robot_mode, safety_mode = checks
        if not connected:
            return DriverFault("connection_lost", "the RTDE connection was lost", stopped=True)
        if emergency:
            return DriverFault("emergency_stop", "the robot is emergency-stopped", stopped=True)
        if protective:
            return DriverFault("protective_stop", "the robot is protective-stopped", stopped=True)
        if safety_mode not in SAFETY_MODES_OK:
            return DriverFault("safety_mode", f"RTDE safety mode {safety_mode}", stopped=True)
        if robot_mode != ROBOT_MODE_RUNNING:
            return DriverFault("robot_mode", f"RTDE robot mode {robot_mode}", stopped=True)
        return None

    def _call(self, call: Callable[[RTDEInterfaces], Any]) -> Any:
        """``call(interfaces)``, a lost connection (ur_rtde raises RuntimeError) as a fault."""
        if self.rtde is None:
            return DriverFault("connection_lost", "not connected", stopped=True)
        try:
            return call(self.rtde)
        except RuntimeError as error:
            return DriverFault("connection_lost", f"RTDE: {error}", stopped=True)
