"""A point-to-point joint move: at rest to at rest, jerk-limited, inside the limits.

What the calibration procedure drives the robot with (and what an integrator jogs with). No new
streaming machinery: the move is a :class:`~skillcell.robot.otg.JointReference` that holds the
target (two samples at rest), so :class:`~skillcell.robot.otg.SetpointStream`'s time-optimal
*approach* phase — ruckig state to state at ``fraction`` of the velocity, acceleration and jerk
limits — is the move, and stop, pause and stale-feedback handling are the executor's as for a skill.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from skillcell.robot.limits import JointLimits
from skillcell.robot.otg import JointReference
from skillcell.robot.plan import PlanError, _approach


@dataclass(frozen=True, eq=False)
class JointMove:
    """A planned move.

    Attributes
    ----------
    reference : JointReference
        Two samples at rest at the target, shape (2, n_joints) each.
    duration : float
        Seconds of the move from the start configuration.
    fraction : float
        Share of the limits used.
    """

    reference: JointReference
    duration: float
    fraction: float


def plan_joint_move(
    q_start: np.ndarray,
    q_target: np.ndarray,
    limits: JointLimits,
    fraction: float = 0.3,
    rate_hz: float = 500.0,
) -> JointMove | PlanError:
    """Plan a move from ``q_start`` to ``q_target`` (shape (n_joints,) each, rad).

    Returns a :class:`PlanError` (``"invalid_request"``, ``"limits"``) when the target is not
    finite, has the wrong length, lies outside the position limits less their margin, or the
    fraction is not in (0, 1].
    """
    n = limits.n_joints
    q0 = np.asarray(q_start, dtype=float)
    q1 = np.asarray(q_target, dtype=float)
    if q1.shape != (n,) or not np.all(np.isfinite(q1)) or q0.shape != (n,):
        return PlanError("invalid_request", f"a joint move needs {n} finite joint values")
    if not 0.0 < fraction <= 1.0:
        return PlanError("invalid_request", f"speed fraction must be in (0, 1], got {fraction}")
    outside = np.flatnonzero((q1 < limits.safe_lower) | (q1 > limits.safe_upper))
    if outside.size:
        j = int(outside[0])
        return PlanError(
            "limits",
            f"joint {j} target {q1[j]:.4f} rad is outside [{limits.safe_lower[j]:.4f}, "
            f"{limits.safe_upper[j]:.4f}] (limits less the margin)",
        )
    zeros = np.zeros((2, n))
    reference = JointReference(np.tile(q1, (2, 1)), zeros, zeros.copy(), float(rate_hz))
    duration = _approach(q0, q1, limits, fraction, rate_hz)
    if isinstance(duration, PlanError):
        return duration
    return JointMove(reference, duration, float(fraction))
