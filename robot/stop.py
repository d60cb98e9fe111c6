"""A jerk-limited stop from any state: ruckig's velocity interface to rest, set up in one place.

Three users need the same stop: :class:`~skillcell.robot.otg.SetpointStream` brakes this way
when asked to stop (or to hold during the approach), :func:`~skillcell.robot.plan.plan_motion`
checks that a stop started anywhere along a reference stays inside the position limits, and the
executor's control process tells how long a stop takes (``StopReply.stop_duration``).
:func:`configure_stop` sets a ruckig input for it; :class:`StopPlanner` computes whole stops.
"""

from __future__ import annotations

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, RuckigError, Trajectory

from skillcell.robot.limits import JointLimits


def configure_stop(inp: InputParameter, limits: JointLimits) -> None:
    """Make ``inp`` a stop: velocity interface, target velocity and acceleration zero, the full
    velocity, acceleration and jerk limits, no minimum duration.

    The current state of ``inp`` is left as it is: a stream keeps braking from where it is.

    Parameters
    ----------
    inp : ruckig.InputParameter
        For ``limits.n_joints`` degrees of freedom.
    limits : JointLimits
    """
    n = limits.n_joints
    inp.control_interface = ControlInterface.Velocity
    inp.minimum_duration = None
    inp.target_velocity = [0.0] * n
    inp.target_acceleration = [0.0] * n
    inp.max_velocity = limits.velocity.tolist()
    inp.max_acceleration = limits.acceleration.tolist()
    inp.max_jerk = limits.jerk.tolist()


class StopPlanner:
    """Whole stops for one set of limits: the ruckig engine and input are set up once.

    Parameters
    ----------
    limits : JointLimits
    """

    def __init__(self, limits: JointLimits) -> None:
        n = limits.n_joints
        self.limits = limits
        self._otg = Ruckig(n)
        self._inp = InputParameter(n)
        configure_stop(self._inp, limits)
        self.trajectory = Trajectory(n)

    def plan(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> Result:
        """The stop from this state into :attr:`trajectory`; ruckig's result.

        Parameters
        ----------
        q, qd, qdd : array, shape (n_joints,)
            Position, velocity and acceleration the stop starts from.

        Raises
        ------
        ruckig.RuckigError
            When ruckig rejects the input (non-finite values, for instance).
        """
        inp = self._inp
        inp.current_position = np.asarray(q, dtype=float).tolist()
        inp.current_velocity = np.asarray(qd, dtype=float).tolist()
        inp.current_acceleration = np.asarray(qdd, dtype=float).tolist()
        return self._otg.calculate(inp, self.trajectory)

    def duration(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> float:
        """Seconds a stop from this state takes to standstill (0 when ruckig rejects it).

        Parameters
        ----------
        q, qd, qdd : array, shape (n_joints,)
        """
        try:
            self.plan(q, qd, qdd)
        except RuckigError:
            return 0.0
        return float(self.trajectory.duration)
