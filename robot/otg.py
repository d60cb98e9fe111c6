"""Streaming jerk-limited setpoints with ruckig (Community Version), one ``update()`` per cycle.

ruckig's per-cycle pattern: the stream holds an explicit input state (current position, velocity,
acceleration = the last setpoint), sets a target each cycle, calls ``Ruckig.update`` and returns
the output state as the next :class:`Setpoint`.

Phases: ``approach`` (time-optimal state-to-state to the path start, at a fraction of the limits),
``skill`` (each cycle the target is the joint reference a few milliseconds ahead — position,
velocity and acceleration — with ``minimum_duration`` = that horizon, so a feasible reference is
tracked almost exactly),
``stopping`` (velocity control to zero: a jerk-limited stop from any state), ``done``.
Pause/resume and speed changes move a time-scale factor σ with its own jerk-limited 1-D profile,
so the tool slows down and speeds up *along the path*.

ruckig's position limits are Pro-only: targets are clamped inside the position limits minus the
margin, and every output is checked against the hard limits. ruckig's intermediate waypoints are
never used (the Community Version computes them with a remote service). Errors are values: a
failed cycle returns a setpoint with ``error`` set and starts a stop; it never returns a silent
zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numba
import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, RuckigError

from skillcell.robot.limits import JointLimits
from skillcell.robot.stop import configure_stop


class Phase(StrEnum):
    APPROACH = "approach"
    SKILL = "skill"
    STOPPING = "stopping"
    DONE = "done"


@dataclass(frozen=True, eq=False)
class Setpoint:
    """One cycle's output.

    Attributes
    ----------
    time : float
        Seconds since the stream started (cycle index × dt).
    q, qd, qdd : array, shape (n_joints,)
        Joint position (rad), velocity (rad/s), acceleration (rad/s²).
    phase : Phase
    progress : float
        Fraction of the skill's reference time done (0 during the approach).
    done : bool
        True once the motion is over and the robot at rest (finished or stopped).
    paused : bool
        True while held at rest by :meth:`SetpointStream.pause`.
    reference_time : float
        Time along the skill's reference (s) the setpoint corresponds to.
    error : str
        Empty, or why this cycle failed (the stream then stops).
    """

    time: float
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    phase: Phase
    progress: float
    done: bool
    paused: bool = False
    reference_time: float = 0.0
    error: str = ""

    @property
    def ok(self) -> bool:
        return not self.error

    @property
    def at_rest(self) -> bool:
        """Velocity and acceleration are (numerically) zero, e.g. held by a pause."""
        return float(np.max(np.abs(self.qd))) < 1e-9 and float(np.max(np.abs(self.qdd))) < 1e-7


@dataclass(frozen=True)
class Ack:
    """Answer to a command (pause, resume, speed change, stop)."""

    accepted: bool
    reason: str = ""


@dataclass(frozen=True)
class TimeScaleLimits:
    """How fast σ (reference time per real time) may change: 1/s, 1/s², 1/s³."""

    rate: float = 1.0
    acceleration: float = 4.0
    jerk: float = 40.0


@dataclass(frozen=True, eq=False)
class JointReference:
    """A reference sampled at the control rate (from
    :meth:`skillcell.robot.timing.TimedReference.sample`).

    Attributes
    ----------
    q, qd, qdd : array, shape (n_samples, n_joints)
    rate_hz : float
    """

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    rate_hz: float

    @property
    def duration(self) -> float:
        return (self.q.shape[0] - 1) / self.rate_hz


class SetpointStream:
    """Jerk-limited setpoints for an approach then a skill reference.

    Parameters
    ----------
    reference : JointReference
        The skill's joint reference; it starts and ends at rest.
    limits : JointLimits
        Full limits ruckig enforces.
    q_current : array, shape (n_joints,)
        The robot's configuration now.
    qd_current : array, shape (n_joints,), optional
        The robot's velocity now (default at rest).
    approach_fraction : float
        Share of the velocity, acceleration and jerk limits used by the approach.
    time_scale_limits : TimeScaleLimits, optional
    tracking_horizon_s : float
        How far ahead on the reference each cycle's ruckig target lies (rounded to whole
        cycles, at least one).
    """

    def __init__(
        self,
        reference: JointReference,
        limits: JointLimits,
        q_current: np.ndarray,
        qd_current: np.ndarray | None = None,
        approach_fraction: float = 0.5,
        time_scale_limits: TimeScaleLimits | None = None,
        tracking_horizon_s: float = 0.002,
    ) -> None:
        n = limits.n_joints
        self.reference = reference
        self.limits = limits
        self.rate_hz = reference.rate_hz
        self.dt = 1.0 / reference.rate_hz
        self._horizon = max(1, round(tracking_horizon_s * reference.rate_hz)) * self.dt
        self._n = n
        self._otg = Ruckig(n, self.dt)
        self._inp = InputParameter(n)
        self._out = OutputParameter(n)
        self._lower = np.array(limits.safe_lower)
        self._upper = np.array(limits.safe_upper)
        self._hard_lower = np.array(limits.lower) - 1e-9
        self._hard_upper = np.array(limits.upper) + 1e-9
        self._full = (limits.velocity.tolist(), limits.acceleration.tolist(), limits.jerk.tolist())
        fraction = approach_fraction
        self._approach_limits = (
            (limits.velocity * fraction).tolist(),
            (limits.acceleration * fraction).tolist(),
            (limits.jerk * fraction).tolist(),
        )
        q0 = np.asarray(q_current, dtype=float)
        qd0 = np.zeros(n) if qd_current is None else np.asarray(qd_current, dtype=float)
        inp = self._inp
        inp.current_position = q0.tolist()
        inp.current_velocity = qd0.tolist()
        inp.current_acceleration = [0.0] * n
        self._q, self._qd, self._qdd = q0.copy(), qd0.copy(), np.zeros(n)
        # Time scale σ: its own 1-D jerk-limited profile (target 1 = planned timing).
        scale_limits = time_scale_limits or TimeScaleLimits()
        self._sigma_otg = Ruckig(1, self.dt)
        self._sigma_inp = InputParameter(1)
        self._sigma_out = OutputParameter(1)
        si = self._sigma_inp
        si.current_position, si.current_velocity, si.current_acceleration = [1.0], [0.0], [0.0]
        si.target_position, si.target_velocity, si.target_acceleration = [1.0], [0.0], [0.0]
        si.max_velocity = [scale_limits.rate]
        si.max_acceleration = [scale_limits.acceleration]
        si.max_jerk = [scale_limits.jerk]
        self._sigma, self._sigma_rate = 1.0, 0.0
        self._speed_scale = 1.0
        self._tau = 0.0  # reference time
        self._duration = reference.duration
        self._target_q, self._target_qd, self._target_qdd = np.zeros(n), np.zeros(n), np.zeros(n)
        self._cycle = 0
        self._paused = False
        self._phase = Phase.APPROACH
        self._stop_reason = ""
        self._last_error = ""
        start = reference.q[0]
        if not (np.all(np.isfinite(q0)) and np.all(np.isfinite(qd0))) or q0.shape != (n,):
            if q0.shape != (n,):
                self._q, self._qd = np.full(n, np.nan), np.full(n, np.nan)
            self._fail_now("the current robot state is not a finite configuration")
            return
        if np.any(start < self._lower - 1e-9) or np.any(start > self._upper + 1e-9):
            self._fail_now("the reference starts outside the joint limits")
        if np.any(q0 < self._hard_lower) or np.any(q0 > self._hard_upper):
            self._fail_now("the current configuration is outside the joint limits")
        self._configure_approach()

    # --- commands -----------------------------------------------------------------------------

    @property
    def phase(self) -> Phase:
        return self._phase

    @property
    def paused(self) -> bool:
        return self._paused

    @property
    def speed_scale(self) -> float:
        return self._speed_scale

    @property
    def time_scale(self) -> float:
        """σ of the last cycle: reference seconds per real second (1 = as planned)."""
        return self._sigma

    def request_stop(self, reason: str = "stop requested") -> Ack:
        """A controlled jerk-limited stop from the current state (ends ``done``, at rest)."""
        if self._phase == Phase.DONE:
            return Ack(False, "already done")
        if self._phase != Phase.STOPPING:
            self._stop_reason = reason
            self._configure_stop()
        return Ack(True)

    def pause(self) -> Ack:
        """Slow to rest along the path (jerk-limited), hold there until :meth:`resume`."""
        if self._phase in (Phase.STOPPING, Phase.DONE):
            return Ack(False, f"cannot pause while {self._phase.value}")
        self._paused = True
        if self._phase == Phase.APPROACH:
            self._configure_hold()
        else:
            self._sigma_inp.target_position = [0.0]
        return Ack(True)

    def resume(self) -> Ack:
        """Continue after :meth:`pause` at the current speed scale."""
        if not self._paused:
            return Ack(False, "not paused")
        if self._phase in (Phase.STOPPING, Phase.DONE):
            return Ack(False, f"cannot resume while {self._phase.value}")
        self._paused = False
        if self._phase == Phase.APPROACH:
            self._configure_approach()
        else:
            self._sigma_inp.target_position = [self._speed_scale]
        return Ack(True)

    def set_speed_scale(self, scale: float) -> Ack:
        """Run the rest of the skill at ``scale`` × the planned speed, 0 < scale ≤ 1.

        Faster than planned is refused: the plan was verified against the limits at its speed.
        """
        if not (isinstance(scale, int | float) and math.isfinite(scale) and 0.0 < scale <= 1.0):
            return Ack(False, f"speed scale must be in (0, 1] of the planned speed, got {scale!r}")
        self._speed_scale = float(scale)
        if not self._paused:
            self._sigma_inp.target_position = [self._speed_scale]
        return Ack(True)

    # --- the cycle ----------------------------------------------------------------------------

    def update(self) -> Setpoint:
        """Compute the next setpoint (one control cycle later)."""
        if self._phase == Phase.DONE:
            return self._setpoint(done=True)
        if self._phase == Phase.SKILL:
            self._advance_reference()
        try:
            result = self._otg.update(self._inp, self._out)
        except RuckigError as error:  # invalid input: a value, then a stop
            return self._fault(f"ruckig rejected the input: {str(error).strip()}")
        if result not in (Result.Working, Result.Finished):
            return self._fault(f"ruckig failed: {result.name}")
        out = self._out
        q = np.array(out.new_position)
        joint = _first_outside(q, self._hard_lower, self._hard_upper)
        if joint >= 0:
            return self._fault(f"setpoint would leave the position limits of joint {joint}")
        self._q, self._qd, self._qdd = q, np.array(out.new_velocity), np.array(out.new_acceleration)
        out.pass_to_input(self._inp)
        self._cycle += 1
        if self._phase == Phase.APPROACH and result == Result.Finished and not self._paused:
            self._phase = Phase.SKILL
            self._configure_tracking()
        elif self._phase == Phase.SKILL and self._tau >= self._duration:
            if result == Result.Finished or float(np.max(np.abs(self._qd))) < 1e-9:
                self._phase = Phase.DONE
        elif self._phase == Phase.STOPPING and result == Result.Finished:
            self._phase = Phase.DONE
        # The arrays were made fresh this cycle and are never written in place: no copies.
        return self._setpoint(done=self._phase == Phase.DONE, copy=False)

    # --- internals ----------------------------------------------------------------------------

    def _advance_reference(self) -> None:
        """Move σ and the reference time one cycle, target the reference state there."""
        so = self._sigma_out
        self._sigma_otg.update(self._sigma_inp, so)
        so.pass_to_input(self._sigma_inp)
        sigma = max(0.0, so.new_position[0])
        self._sigma = sigma
        self._tau = min(self._duration, self._tau + sigma * self.dt)
        ref = self.reference
        q, qd, qdd = self._target_q, self._target_qd, self._target_qdd
        _reference_target(
            ref.q,
            ref.qd,
            ref.qdd,
            ref.rate_hz,
            min(self._duration, self._tau + sigma * (self._horizon - self.dt)),
            sigma,
            so.new_velocity[0],
            self._lower,
            self._upper,
            q,
            qd,
            qdd,
        )
        inp = self._inp
        inp.target_position = q.tolist()
        inp.target_velocity = qd.tolist()
        inp.target_acceleration = qdd.tolist()

    def _set_limits(self, limits: tuple[list[float], list[float], list[float]]) -> None:
        inp = self._inp
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = limits

    def _configure_approach(self) -> None:
        inp = self._inp
        inp.control_interface = ControlInterface.Position
        inp.minimum_duration = None
        self._set_limits(self._approach_limits)
        inp.target_position = np.clip(self.reference.q[0], self._lower, self._upper).tolist()
        inp.target_velocity = [0.0] * self._n
        inp.target_acceleration = [0.0] * self._n

    def _configure_tracking(self) -> None:
        inp = self._inp
        inp.control_interface = ControlInterface.Position
        # Reach the reference state a short horizon ahead (2 ms: one cycle at 500 Hz, two at
        # 1 kHz) in exactly that time: on a smooth, feasible reference this reproduces it. One
        # cycle at 1 kHz is too short: numeric mismatches of 1e-12 rad then need jerk ∝ error/dt³,
        # saturate it, and the setpoints drift off the path (measured: 0.05 rad).
        inp.minimum_duration = self._horizon
        self._set_limits(self._full)
        si = self._sigma_inp
        si.current_position, si.current_velocity, si.current_acceleration = (
            [self._speed_scale],
            [0.0],
            [0.0],
        )
        si.target_position = [self._speed_scale]

    def _configure_hold(self) -> None:
        configure_stop(self._inp, self.limits)

    def _configure_stop(self) -> None:
        self._phase = Phase.STOPPING
        self._paused = False
        configure_stop(self._inp, self.limits)

    def _fault(self, reason: str) -> Setpoint:
        """Report this cycle's failure and start a stop from the last good state."""
        self._last_error = reason
        if self._phase not in (Phase.STOPPING, Phase.DONE):
            self._inp.current_position = self._q.tolist()
            self._inp.current_velocity = self._qd.tolist()
            self._inp.current_acceleration = self._qdd.tolist()
            self._stop_reason = reason
            self._configure_stop()
        else:
            self._phase = Phase.DONE  # a stop that itself fails: nothing safe left to compute
        return self._setpoint(done=self._phase == Phase.DONE, error=reason)

    def _fail_now(self, reason: str) -> None:
        self._phase = Phase.DONE
        self._last_error = reason

    @property
    def error(self) -> str:
        """The first error that ended or stopped the stream, if any."""
        return self._last_error

    @property
    def stop_reason(self) -> str:
        return self._stop_reason

    def _setpoint(self, done: bool, error: str = "", copy: bool = True) -> Setpoint:
        duration = self._duration
        progress = min(1.0, self._tau / duration) if duration > 0 else 1.0
        if done and not error:
            error = self._last_error  # a stream that ended on a failure says so to the end
        q, qd, qdd = self._q, self._qd, self._qdd
        if copy:
            q, qd, qdd = q.copy(), qd.copy(), qdd.copy()
        return Setpoint(
            self._cycle * self.dt,
            q,
            qd,
            qdd,
            self._phase,
            progress,
            done,
            self._paused and self._phase != Phase.STOPPING,
            self._tau,
            error,
        )


def warm_up() -> None:
    """Compile (or load from numba's cache) the per-cycle kernels now.

    A control process calls this at start-up: otherwise the first cycle of the approach and the
    first cycle of the skill each stall while numba loads them (measured 3–6 ms idle, hundreds
    of ms in a freshly spawned process on a loaded machine: hundreds of missed cycles at 1 kHz).
    """
    table = np.zeros((2, 1))
    bound = np.array([-1.0]), np.array([1.0])
    out = np.zeros(1), np.zeros(1), np.zeros(1)
    _first_outside(np.zeros(1), *bound)
    _reference_target(table, table, table, 1.0, 0.5, 1.0, 0.0, *bound, *out)


@numba.njit(cache=True)
def _first_outside(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> int:
    """Index of the first joint outside [lower, upper], or -1."""
    for j in range(q.shape[0]):
        if q[j] < lower[j] or q[j] > upper[j]:
            return j
    return -1


@numba.njit(cache=True)
def _reference_target(
    table_q: np.ndarray,
    table_qd: np.ndarray,
    table_qdd: np.ndarray,
    rate: float,
    tau: float,
    sigma: float,
    sigma_rate: float,
    lower: np.ndarray,
    upper: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    qdd: np.ndarray,
) -> None:
    """The reference state at reference time ``tau`` under time scale σ, into q, qd, qdd.

    Quintic Hermite interpolation between the control-rate samples (exact on them), then the
    chain rule for σ: qd·σ, qdd·σ² + qd·σ̇. Positions are clamped inside the limits' margin
    (ruckig's Community Version does not enforce position limits).
    """
    n_samples = table_q.shape[0]
    x = tau * rate
    k = min(int(x), n_samples - 2)
    u = min(1.0, max(0.0, x - k))
    h = 1.0 / rate
    u2 = u * u
    u3 = u2 * u
    u4 = u3 * u
    u5 = u4 * u
    h0 = 1 - 10 * u3 + 15 * u4 - 6 * u5
    h1 = u - 6 * u3 + 8 * u4 - 3 * u5
    h2 = 0.5 * u2 - 1.5 * u3 + 1.5 * u4 - 0.5 * u5
    h3 = 0.5 * u3 - u4 + 0.5 * u5
    h4 = -4 * u3 + 7 * u4 - 3 * u5
    h5 = 10 * u3 - 15 * u4 + 6 * u5
    dh0 = -30 * u2 + 60 * u3 - 30 * u4
    dh1 = 1 - 18 * u2 + 32 * u3 - 15 * u4
    dh2 = u - 4.5 * u2 + 6 * u3 - 2.5 * u4
    dh3 = 1.5 * u2 - 4 * u3 + 2.5 * u4
    dh4 = -12 * u2 + 28 * u3 - 15 * u4
    ddh0 = -60 * u + 180 * u2 - 120 * u3
    ddh1 = -36 * u + 96 * u2 - 60 * u3
    ddh2 = 1 - 9 * u + 18 * u2 - 10 * u3
    ddh3 = 3 * u - 12 * u2 + 10 * u3
    ddh4 = -24 * u + 84 * u2 - 60 * u3
    for j in range(table_q.shape[1]):
        p0, p1 = table_q[k, j], table_q[k + 1, j]
        v0, v1 = table_qd[k, j] * h, table_qd[k + 1, j] * h
        a0, a1 = table_qdd[k, j] * h * h, table_qdd[k + 1, j] * h * h
        pos = h0 * p0 + h1 * v0 + h2 * a0 + h3 * a1 + h4 * v1 + h5 * p1
        vel = (dh0 * (p0 - p1) + dh1 * v0 + dh2 * a0 + dh3 * a1 + dh4 * v1) / h
        acc = (ddh0 * (p0 - p1) + ddh1 * v0 + ddh2 * a0 + ddh3 * a1 + ddh4 * v1) / (h * h)
        if pos < lower[j]:
            pos, vel, acc = lower[j], 0.0, 0.0
        elif pos > upper[j]:
            pos, vel, acc = upper[j], 0.0, 0.0
        q[j] = pos
        qd[j] = vel * sigma
        qdd[j] = acc * sigma * sigma + vel * sigma_rate
