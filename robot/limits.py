"""Joint limits: position and velocity from the model, acceleration and jerk from configuration.

Planning keeps a margin inside every limit (``planning_fraction``, ``position_margin``) so that the
reference fed to ruckig is feasible with room to spare; ruckig itself enforces the full velocity,
acceleration and jerk limits, and the setpoint stream checks positions against the hard limits.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from skillcell.robot.model import RobotModel

#: Safe default (acceleration rad/s², jerk rad/s³) per joint, per robot. Conservative fractions of
#: what the arms can do: a painting or peening tool does not need the robot's full dynamics.
DEFAULT_ACCELERATION_JERK: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "ur5": ((6.0,) * 6, (60.0,) * 6),
    "ur10": ((4.0,) * 6, (40.0,) * 6),
    # Franka's datasheet gives 15/7.5/10/12.5/15/20/20 rad/s² and 7500..10000 rad/s³; half and 2 %.
    "panda": (
        (7.5, 3.75, 5.0, 6.25, 7.5, 10.0, 10.0),
        (150.0, 75.0, 100.0, 125.0, 150.0, 200.0, 200.0),
    ),
    "kinova": ((2.0,) * 6, (20.0,) * 6),
}
#: For a robot without a preset: per joint.
FALLBACK_ACCELERATION = 2.0
FALLBACK_JERK = 20.0


class LimitsError(ValueError):
    """Limits are malformed (wrong length, non-positive, lower above upper)."""


@dataclass(frozen=True, eq=False)
class JointLimits:
    """Per-joint limits of an arm.

    Parameters
    ----------
    lower, upper : array, shape (n_joints,)
        Position limits (rad).
    velocity, acceleration, jerk : array, shape (n_joints,)
        Magnitude limits (rad/s, rad/s², rad/s³), all positive.
    position_margin : float
        Distance (rad) kept from the position limits by IK and the reference.
    planning_fraction : float
        Fraction of the velocity, acceleration and jerk limits the time-parametrized reference may
        use (0..1]; the rest is headroom for ruckig.
    """

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    position_margin: float = 0.02
    planning_fraction: float = 0.8

    def __post_init__(self) -> None:
        arrays = {}
        for name in ("lower", "upper", "velocity", "acceleration", "jerk"):
            value = np.array(getattr(self, name), dtype=float).reshape(-1)
            if not np.all(np.isfinite(value)):
                raise LimitsError(f"{name} limits must be finite, got {value}")
            value.setflags(write=False)
            arrays[name] = value
        n = arrays["lower"].shape[0]
        for name, value in arrays.items():
            if value.shape != (n,):
                raise LimitsError(f"{name} limits must have {n} values, got {value.shape[0]}")
        for name in ("velocity", "acceleration", "jerk"):
            if np.any(arrays[name] <= 0.0):
                raise LimitsError(f"{name} limits must be positive, got {arrays[name]}")
        if np.any(arrays["upper"] - arrays["lower"] <= 2.0 * self.position_margin):
            raise LimitsError("every upper position limit must exceed lower by twice the margin")
        if not 0.0 < self.planning_fraction <= 1.0:
            raise LimitsError(f"planning_fraction must be in (0, 1], got {self.planning_fraction}")
        if self.position_margin < 0.0:
            raise LimitsError(f"position_margin must be >= 0, got {self.position_margin}")
        for name, value in arrays.items():
            object.__setattr__(self, name, value)

    @property
    def n_joints(self) -> int:
        return int(self.lower.shape[0])

    @property
    def safe_lower(self) -> np.ndarray:
        """Lower position limits with the margin."""
        return self.lower + self.position_margin

    @property
    def safe_upper(self) -> np.ndarray:
        """Upper position limits with the margin."""
        return self.upper - self.position_margin

    @classmethod
    def for_robot(cls, robot: RobotModel, **overrides: Any) -> JointLimits:
        """The robot's model limits with the default acceleration and jerk; keywords override."""
        acc, jerk = DEFAULT_ACCELERATION_JERK.get(
            robot.name,
            ((FALLBACK_ACCELERATION,) * robot.n_joints, (FALLBACK_JERK,) * robot.n_joints),
        )
        values: dict[str, Any] = {
            "lower": robot.lower,
            "upper": robot.upper,
            "velocity": robot.velocity_limit,
            "acceleration": acc,
            "jerk": jerk,
        }
        values.update(overrides)
        for key in ("velocity", "acceleration", "jerk"):
            values[key] = np.broadcast_to(np.asarray(values[key], dtype=float), (robot.n_joints,))
        return cls(**values)

    def scaled(self, fraction: float) -> JointLimits:
        """Velocity, acceleration and jerk limits scaled by ``fraction`` (positions unchanged)."""
        return JointLimits(
            self.lower,
            self.upper,
            self.velocity * fraction,
            self.acceleration * fraction,
            self.jerk * fraction,
            self.position_margin,
            self.planning_fraction,
        )

    def derated(
        self,
        *,
        velocity_scale: float = 1.0,
        acceleration_scale: float = 1.0,
        max_acceleration: float = np.inf,
        max_jerk: float = np.inf,
        position_margin: float = 0.0,
    ) -> JointLimits:
        """Limits for setpoints, never above these: what a cell streams while a driver checks
        the robot's own limits (``[limits]`` of the service's configuration).

        Parameters
        ----------
        velocity_scale, acceleration_scale : float
            Fractions (0, 1] of the velocity limits and of the (capped) acceleration limits.
        max_acceleration, max_jerk : float
            Caps (rad/s², rad/s³) applied to every joint before scaling.
        position_margin : float
            Distance (rad) kept from the position limits, at least this limits' margin.

        Returns
        -------
        JointLimits
            Same position limits and planning fraction.
        """
        for name, value in (
            ("velocity_scale", velocity_scale),
            ("acceleration_scale", acceleration_scale),
        ):
            if not 0.0 < value <= 1.0:
                raise LimitsError(f"{name} must be in (0, 1], got {value!r}")
        return JointLimits(
            self.lower,
            self.upper,
            self.velocity * velocity_scale,
            np.minimum(self.acceleration, max_acceleration) * acceleration_scale,
            np.minimum(self.jerk, max_jerk),
            position_margin=max(self.position_margin, position_margin),
            planning_fraction=self.planning_fraction,
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain lists and floats (TOML / JSON friendly)."""
        return {
            "lower": self.lower.tolist(),
            "upper": self.upper.tolist(),
            "velocity": self.velocity.tolist(),
            "acceleration": self.acceleration.tolist(),
            "jerk": self.jerk.tolist(),
            "position_margin": self.position_margin,
            "planning_fraction": self.planning_fraction,
        }

    @classmethod
    def from_dict(cls, values: dict[str, Any], robot: RobotModel | None = None) -> JointLimits:
        """From :meth:`to_dict` output; with ``robot``, missing keys take the robot's defaults
        and a scalar applies to every joint."""
        unknown = set(values) - set(cls.__dataclass_fields__)
        if unknown:
            raise LimitsError(f"unknown limit keys: {sorted(unknown)}")
        if robot is not None:
            return cls.for_robot(robot, **values)
        missing = {"lower", "upper", "velocity", "acceleration", "jerk"} - set(values)
        if missing:
            raise LimitsError(f"missing limit keys: {sorted(missing)}")
        return cls(**values)
