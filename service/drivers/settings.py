"""Each driver kind's settings: the config file's ``[driver.physics]`` and ``[driver.ur]`` tables.

The node's config keeps unknown top-level sections in :attr:`Config.extra
<skillcell.service.node.config.Config>`; a driver reads its own table from there, over these
defaults, and refuses a key it does not know (a typo must not pass silently). Command-line flags
of ``skillcell driver KIND`` override the file. docs/drivers.md lists every key.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypeVar

from skillcell.service.node.config import build_section


@dataclass
class PhysicsSettings:
    """``[driver.physics]``: the MuJoCo robot and its joint position servo."""

    # Physics step (s): 0.5 ms, 2 kHz; the servo runs every step.
    timestep_s: float = 0.0005
    # Servo bandwidth per joint (Hz) and damping ratio: Kp = M_ii (2π f)², Kd = 2 ζ M_ii 2π f with
    # M_ii the joint-space inertia at home (a stiff industrial servo, within effort limits).
    bandwidth_hz: float = 25.0
    damping_ratio: float = 1.0
    # Velocity and acceleration feed-forward from the setpoint (inverse dynamics).
    feedforward: bool = True
    # Joint damping (N m s/rad) and Coulomb friction (N m) where the URDF gives none (UR5's
    # example-robot-data URDF says 0 for both): order-of-magnitude figures of a harmonic drive.
    damping: float = 0.5
    friction: float = 0.3
    # Rotor inertia reflected through the gearbox (kg m²), MuJoCo's "armature"; UR's published
    # figures are not public, 0.05 is the order of a 100:1 harmonic drive's motor.
    armature: float = 0.05


@dataclass
class URSettings:
    """``[driver.ur]``: Universal Robots over ur_rtde."""

    host: str = ""
    # servoJ's look-ahead time (s, 0.03..0.2) and gain (100..2000), as UR documents them.
    lookahead_time_s: float = 0.1
    gain: float = 300.0
    # servoJ's velocity and acceleration arguments (UR: "not used in the current version").
    servo_velocity: float = 0.5
    servo_acceleration: float = 0.5
    # The process signal: "digital" (a standard digital output) or "analog" (a voltage/current
    # output scaled 0..1 by the level), and its index.
    process_output: str = "digital"
    process_output_index: int = 0
    # moveJ speed (rad/s) and acceleration (rad/s²) for moves to the configured home.
    move_speed: float = 0.5
    move_acceleration: float = 0.5
    # RTDE frequency (Hz); 500 for e-Series, 125 for CB3. The control rate should be the same.
    rtde_frequency: float = 500.0


S = TypeVar("S")


def settings_from(extra: dict[str, Any], kind: str, cls: type[S]) -> S:
    """The ``[driver.<kind>]`` table of a config's extra sections over ``cls``'s defaults.

    Raises ValueError (ConfigError) for an unknown key or a value of the wrong type.
    """
    table = (extra.get("driver") or {}).get(kind) or {}
    if not isinstance(table, dict):
        raise ValueError(f"[driver.{kind}] must be a table")
    return build_section(f"driver.{kind}", cls, table)
