"""The robot-driver contract: what every kind of robot implements behind the Zenoh robot keys.

Shaped like ros2_control's hardware component (``hardware_component_interface.hpp``): a driver
is configured, activated, then :meth:`~RobotDriver.read` and :meth:`~RobotDriver.write` run once
every control cycle, and it is deactivated at the end. Every method says whether it is
real-time safe (``realtime`` below: no allocation that grows, no blocking I/O beyond the one
exchange with the controller, bounded time) and reports errors as values: a method returns
``None`` when all went well and a :class:`DriverFault` when not, never raises for something the
robot did.

The runner (:func:`skillcell.service.drivers.runner.serve_driver`) owns everything that is the
same for every kind, so no kind can forget it: the Zenoh keys, the setpoint limit check in front
of the driver, the sequence and staleness checks, the driver id, sequence number and clock
stamped on every JointState and the liveliness token. A driver owns only its robot.

Cycle, as the runner drives it::

    configure() → activate(now)                     # not real-time
    loop every 1 / rate_hz:
        read(now)          → fills driver.state      # real-time
        write(command, now)                          # real-time; command None: hold (stale)
        set_process(on, level)                       # real-time, when the executor switched
    deactivate()                                     # not real-time; process off, motion off
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

F = TypeVar("F", bound=Callable[..., Any])


def realtime(method: F) -> F:
    """Mark a driver method as real-time safe (called in the control cycle)."""
    method.__realtime__ = True  # type: ignore[attr-defined]
    return method


def not_realtime(method: F) -> F:
    """Mark a driver method as not real-time (may block, allocate, talk to a controller)."""
    method.__realtime__ = False  # type: ignore[attr-defined]
    return method


def is_realtime(method: Callable[..., Any]) -> bool | None:
    """A method's mark: True (real-time), False (not), None (unmarked)."""
    return getattr(method, "__realtime__", None)


@dataclass(frozen=True)
class DriverFault:
    """An error as a value: what went wrong in a driver, and whether the robot stopped.

    Attributes
    ----------
    code : str
        A short machine-readable name, e.g. ``protective_stop``, ``connection_lost``.
    message : str
        For people.
    stopped : bool
        The robot (or its connection) is gone for this run: the runner switches the process
        off, publishes an error Event and stops publishing states, so the service sees the
        driver go away and ends the execution as stopped by the robot.
    """

    code: str
    message: str
    stopped: bool = False


@dataclass
class Command:
    """One joint setpoint as the runner hands it to :meth:`RobotDriver.write`.

    Attributes
    ----------
    sequence : int
    time_s : float
        The executor's time stamp of the setpoint (s).
    q, qd, qdd : array, shape (n_joints,)
        Position (rad), velocity (rad/s), acceleration (rad/s²); zeros when not sent.
    """

    sequence: int
    time_s: float
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray


@dataclass
class JointMeasurement:
    """What :meth:`RobotDriver.read` measured: the robot's joints, never an echo of a command.

    Attributes
    ----------
    q, qd : array, shape (n_joints,)
        Measured position (rad) and velocity (rad/s).
    """

    q: np.ndarray
    qd: np.ndarray

    @classmethod
    def at_rest(cls, q: np.ndarray) -> JointMeasurement:
        q = np.array(q, dtype=float)
        return cls(q, np.zeros_like(q))


@dataclass
class ProcessState:
    """The tool's process signal as a driver last set it, and how often it switched."""

    on: bool = False
    level: float = 0.0
    switches: int = 0

    def set(self, on: bool, level: float) -> None:
        """Real-time: a few assignments."""
        if on != self.on:
            self.switches += 1
        self.on, self.level = on, level


@dataclass
class DriverInfo:
    """What a driver tells about itself once configured (printed and in the start Event)."""

    kind: str
    joint_names: tuple[str, ...]
    description: str = ""
    details: dict[str, str] = field(default_factory=dict)


class RobotDriver(abc.ABC):
    """One robot behind the contract. Subclasses implement every abstract method.

    Attributes
    ----------
    state : JointMeasurement
        The last measurement, filled by :meth:`read` (the runner publishes it).
    """

    kind: str = "abstract"
    state: JointMeasurement
    #: The controller paces the cycle (ur_rtde's initPeriod / waitPeriod inside read and write):
    #: the runner then runs the cycles back to back instead of sleeping to its own clock.
    paced_by_controller: bool = False

    @abc.abstractmethod
    @not_realtime
    def configure(self) -> DriverFault | None:
        """Load models, connect to the controller; fill :attr:`state` with the first reading."""

    @abc.abstractmethod
    @not_realtime
    def info(self) -> DriverInfo:
        """Kind, joint names and a description (after :meth:`configure`)."""

    @abc.abstractmethod
    @not_realtime
    def activate(self, now: float) -> DriverFault | None:
        """Start commanding: from here on :meth:`write` moves the robot. ``now``: the runner's
        clock (s, ``time.perf_counter``)."""

    @abc.abstractmethod
    @realtime
    def read(self, now: float) -> DriverFault | None:
        """Measure the joints into :attr:`state`."""

    @abc.abstractmethod
    @realtime
    def write(self, command: Command | None, now: float) -> DriverFault | None:
        """Command the robot for this cycle. ``command`` is the newest setpoint that passed the
        runner's checks this cycle; None when none arrived (keep following the last one) —
        :meth:`hold` tells when the stream went stale."""

    @abc.abstractmethod
    @realtime
    def hold(self, now: float) -> DriverFault | None:
        """The setpoint stream went stale during motion, or a setpoint was refused: stop where
        the robot is (a servo stop), until the next setpoint."""

    @abc.abstractmethod
    @realtime
    def set_process(self, on: bool, level: float) -> DriverFault | None:
        """Switch the tool's process signal (a spray gun's valve) on or off at ``level`` 0..1."""

    @abc.abstractmethod
    @not_realtime
    def deactivate(self) -> None:
        """Process off, motion stopped, connection closed. Called once, whatever happened."""

    @not_realtime
    def figures(self) -> dict[str, Any]:
        """Kind-specific figures for the report (saturations, servo settings...)."""
        return {}
