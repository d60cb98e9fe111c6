"""Checking a setpoint stream against joint limits by differencing its positions.

What a robot driver (or a safety layer in front of it) checks on its side of the wire, whoever
planned the setpoints: :class:`SetpointLimitChecker` differentiates the received positions
numerically (Newton divided differences on the setpoints' own time stamps, so the bounds hold
for any spacing: ``k! * q[t0..tk]`` equals the k-th derivative somewhere in the interval) and
compares position, velocity, acceleration and jerk with the robot's limits. Preallocated: it
runs at the control rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from skillcell.robot.limits import JointLimits

QUANTITIES = ("position", "velocity", "acceleration", "jerk")


@dataclass(frozen=True)
class LimitViolation:
    """One joint exceeding one limit at one setpoint."""

    sequence: int
    joint: int
    quantity: str
    value: float
    limit: float

    def describe(self, joint_names: tuple[str, ...] = ()) -> str:
        name = joint_names[self.joint] if self.joint < len(joint_names) else f"joint {self.joint}"
        return (
            f"setpoint {self.sequence}: {name} {self.quantity} {self.value:.6g} "
            f"exceeds limit {self.limit:.6g}"
        )


class SetpointLimitChecker:
    """Check a setpoint stream against joint limits by differencing its positions.

    Parameters
    ----------
    limits : JointLimits
    rel_tol : float
        Relative slack on the rate limits, for floating-point rounding of the differences.
    abs_tol : float
        Absolute slack (rad, rad/s, ... ) for the same reason.
    """

    def __init__(self, limits: JointLimits, *, rel_tol: float = 1e-6, abs_tol: float = 1e-6):
        self.limits = limits
        self.rel_tol = rel_tol
        self.abs_tol = abs_tol
        rates = [
            np.abs(np.asarray(b, dtype=float))
            for b in (limits.velocity, limits.acceleration, limits.jerk)
        ]
        self._rate_limits = rates
        self._bounds = [rate * (1.0 + rel_tol) + abs_tol for rate in rates]
        self._inverse_limits = [1.0 / np.maximum(rate, 1e-12) for rate in rates]
        self._lower = limits.lower - abs_tol
        self._upper = limits.upper + abs_tol
        self._middle = 0.5 * (limits.upper + limits.lower)
        self._inverse_half_span = 2.0 / np.maximum(limits.upper - limits.lower, 1e-12)
        # The last 4 setpoints, oldest first (preallocated: this runs at the control rate).
        self._times = np.zeros(4)
        self._values = np.zeros((4, limits.lower.shape[0]))
        self._count = 0
        self.checked = 0
        self.violations = 0
        self.max_ratio = {name: 0.0 for name in QUANTITIES}

    def reset(self) -> None:
        """Forget the history (a new, unrelated stream starts)."""
        self._count = 0

    def check(self, sequence: int, time_s: float, q: np.ndarray) -> list[LimitViolation]:
        """Take the next setpoint; returns the limits it violates (usually none)."""
        q = np.asarray(q, dtype=float)
        found: list[LimitViolation] = []
        if q.shape != self._lower.shape or not np.isfinite(q).all():
            found.append(LimitViolation(sequence, 0, "position", float("nan"), float("nan")))
            self.violations += 1
            return found
        times, values = self._times, self._values
        if self._count and time_s <= times[-1]:
            # Time went back: a new stream (e.g. the next execution); differences would lie.
            self._count = 0
        times[:-1] = times[1:]
        values[:-1] = values[1:]
        times[-1] = time_s
        values[-1] = q
        self._count = min(self._count + 1, 4)
        self.checked += 1
        outside = (q < self._lower) | (q > self._upper)
        if outside.any():
            for joint in np.flatnonzero(outside):
                below = q[joint] < self._lower[joint]
                bound = self.limits.lower[joint] if below else self.limits.upper[joint]
                found.append(LimitViolation(sequence, int(joint), "position", q[joint], bound))
        self._note_ratio(
            "position", float(np.max(np.abs(q - self._middle) * self._inverse_half_span))
        )
        # Newton divided differences over the last 2, 3, 4 samples, times k!.
        n = self._count
        recent_times = times[4 - n :]
        table = values[4 - n :]
        factorial = 1.0
        for order in range(1, n):
            steps = recent_times[order:] - recent_times[:-order]
            table = (table[1:] - table[:-1]) / steps[:, None]
            factorial *= order
            magnitude = np.abs(table[-1]) * factorial
            name = QUANTITIES[order]
            self._note_ratio(name, float(np.max(magnitude * self._inverse_limits[order - 1])))
            exceeded = magnitude > self._bounds[order - 1]
            if exceeded.any():
                derivative = table[-1] * factorial
                for joint in np.flatnonzero(exceeded):
                    found.append(
                        LimitViolation(
                            sequence,
                            int(joint),
                            name,
                            float(derivative[joint]),
                            float(self._rate_limits[order - 1][joint]),
                        )
                    )
        self.violations += len(found)
        return found

    def _note_ratio(self, name: str, ratio: float) -> None:
        if ratio > self.max_ratio[name]:
            self.max_ratio[name] = ratio
