"""The ``sim`` driver kind: a kinematic stand-in for a robot, behind the driver contract.

It follows each setpoint through an optional first-order lag (no dynamics, no torque limits):
the robot the service was developed against. The limit check, the sequence and staleness checks
and the Zenoh keys are the runner's (:func:`skillcell.service.drivers.runner.serve_driver`),
as for every kind; ``skillcell sim-robot`` runs this kind with the runner passing a setpoint over
a limit on (``enforce_limits=False``) and flagging it, the stand-in's point being to tell.
"""

from __future__ import annotations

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


class SimDriver(RobotDriver):
    """Simulated joints: follow the commanded position with a first-order lag, hold on request.

    Parameters
    ----------
    joint_names : tuple of str
    home : array, shape (n_joints,)
        Start configuration (rad).
    period_s : float
        Control period (one ``write`` per period).
    lag_s : float
        Time constant of the lag between command and measured position (0: none, the
        measured joints are the command of the cycle before).
    protective_stop_after : int
        After this many setpoints the robot protective-stops, as a real one does when its
        safety system trips: ``read`` reports a stopping fault (0: never). For the tests of
        what the executor does then.
    """

    kind = "sim"

    def __init__(
        self,
        joint_names: tuple[str, ...],
        home: np.ndarray,
        period_s: float,
        *,
        lag_s: float = 0.0,
        protective_stop_after: int = 0,
    ) -> None:
        home = np.asarray(home, dtype=float)
        if home.shape != (len(joint_names),):
            raise ValueError(f"home has shape {home.shape}, expected ({len(joint_names)},)")
        if not period_s > 0 or lag_s < 0:
            raise ValueError("period_s must be > 0 and lag_s >= 0")
        if protective_stop_after < 0:
            raise ValueError("protective_stop_after must be >= 0")
        self.protective_stop_after = protective_stop_after
        self.n_setpoints = 0
        self.joint_names = tuple(joint_names)
        self.period_s = period_s
        self.lag_s = lag_s
        # Fraction of the remaining error removed per period by the lag.
        self._alpha = 1.0 if lag_s <= 0 else 1.0 - float(np.exp(-period_s / lag_s))
        self.state = JointMeasurement.at_rest(home)
        self.target = home.copy()
        self.process = ProcessState()

    @not_realtime
    def configure(self) -> DriverFault | None:
        return None

    @not_realtime
    def info(self) -> DriverInfo:
        return DriverInfo(
            self.kind,
            self.joint_names,
            f"simulated robot with {len(self.joint_names)}",
            {
                "lag_ms": f"{self.lag_s * 1e3:g}",
                "protective_stop_after": str(self.protective_stop_after),
            },
        )

    @not_realtime
    def activate(self, now: float) -> DriverFault | None:
        return None

    @realtime
    def read(self, now: float) -> DriverFault | None:
        after = self.protective_stop_after
        if after and self.n_setpoints >= after:
            return DriverFault(
                "protective_stop",
                f"the robot is protective-stopped (simulated, after {after} setpoints)",
                stopped=True,
            )
        return None  # the joints moved in write(); nothing to measure

    @realtime
    def write(self, command: Command | None, now: float) -> DriverFault | None:
        if command is not None:
            self.target = command.q
            self.n_setpoints += 1
        previous = self.state.q
        q = previous + self._alpha * (self.target - previous)
        self.state = JointMeasurement(q, (q - previous) / self.period_s)
        return None

    @realtime
    def hold(self, now: float) -> DriverFault | None:
        self.target = self.state.q.copy()
        self.state = JointMeasurement.at_rest(self.state.q)
        return None

    @realtime
    def set_process(self, on: bool, level: float) -> DriverFault | None:
        self.process.set(on, level)
        return None

    @not_realtime
    def deactivate(self) -> None:
        self.process.set(False, 0.0)

    @not_realtime
    def figures(self) -> dict[str, Any]:
        return {"lag_ms": self.lag_s * 1e3, "process_switches": self.process.switches}
