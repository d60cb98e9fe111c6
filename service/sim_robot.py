"""A robot-driver stand-in: consumes joint setpoints, reports joint states, flags limit violations.

``SetpointLimitChecker`` is the part a real cell would also want on its side of the wire: it
differentiates the received positions numerically (Newton divided differences on the setpoints'
own time stamps, so the bounds hold for any spacing: ``k! * q[t0..tk]`` equals the k-th
derivative somewhere in the interval) and compares position, velocity, acceleration and jerk
with the robot's limits.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

QUANTITIES = ("position", "velocity", "acceleration", "jerk")


@dataclass(frozen=True, eq=False)
class JointLimitSet:
    """Per-joint limits, shape (n_joints,) each; positions in rad (or m), rates per second."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    @property
    def n_joints(self) -> int:
        return int(self.lower.shape[0])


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
    limits : JointLimitSet
    rel_tol : float
        Relative slack on the rate limits, for floating-point rounding of the differences.
    abs_tol : float
        Absolute slack (rad, rad/s, ... ) for the same reason.
    """

    def __init__(self, limits: JointLimitSet, *, rel_tol: float = 1e-6, abs_tol: float = 1e-6):
        self.limits = limits
        self.rel_tol = rel_tol
        self.abs_tol = abs_tol
        self._bounds = [
            np.abs(np.asarray(b, dtype=float)) * (1.0 + rel_tol) + abs_tol
            for b in (limits.velocity, limits.acceleration, limits.jerk)
        ]
        self._history: deque[tuple[float, np.ndarray]] = deque(maxlen=4)
        self.checked = 0
        self.violations = 0
        self.max_ratio = {name: 0.0 for name in QUANTITIES}

    def reset(self) -> None:
        """Forget the history (a new, unrelated stream starts)."""
        self._history.clear()

    def check(self, sequence: int, time_s: float, q: np.ndarray) -> list[LimitViolation]:
        """Take the next setpoint; returns the limits it violates (usually none)."""
        q = np.asarray(q, dtype=float)
        limits = self.limits
        found: list[LimitViolation] = []
        if q.shape != limits.lower.shape or not np.isfinite(q).all():
            found.append(LimitViolation(sequence, 0, "position", float("nan"), float("nan")))
            self.violations += 1
            return found
        if self._history and time_s <= self._history[-1][0]:
            # Time went back: a new stream (e.g. the next execution); differences would lie.
            self._history.clear()
        self._history.append((float(time_s), q))
        self.checked += 1
        below = q < limits.lower - self.abs_tol
        above = q > limits.upper + self.abs_tol
        for joint in np.flatnonzero(below | above):
            bound = limits.lower[joint] if below[joint] else limits.upper[joint]
            found.append(LimitViolation(sequence, int(joint), "position", q[joint], bound))
        span = np.maximum(limits.upper - limits.lower, 1e-12)
        self._note_ratio(
            "position", float(np.max(np.abs(2 * q - limits.upper - limits.lower) / span))
        )
        times = [t for t, _ in self._history]
        values = [v for _, v in self._history]
        # Newton divided differences over the last 2, 3, 4 samples, times k!.
        table = values[:]
        factorial = 1.0
        for order in range(1, len(values)):
            table = [
                (table[i + 1] - table[i]) / (times[i + order] - times[i])
                for i in range(len(table) - 1)
            ]
            factorial *= order
            derivative = table[-1] * factorial
            name = QUANTITIES[order]
            bound = self._bounds[order - 1]
            raw_limit = np.abs(self._limit_array(order))
            self._note_ratio(name, float(np.max(np.abs(derivative) / np.maximum(raw_limit, 1e-12))))
            for joint in np.flatnonzero(np.abs(derivative) > bound):
                found.append(
                    LimitViolation(
                        sequence,
                        int(joint),
                        name,
                        float(derivative[joint]),
                        float(raw_limit[joint]),
                    )
                )
        self.violations += len(found)
        return found

    def _limit_array(self, order: int) -> np.ndarray:
        return (self.limits.velocity, self.limits.acceleration, self.limits.jerk)[order - 1]

    def _note_ratio(self, name: str, ratio: float) -> None:
        if ratio > self.max_ratio[name]:
            self.max_ratio[name] = ratio
