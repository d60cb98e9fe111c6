"""Cell calibration: where the tracker, the tool and the taught path are, as plain data.

Frames (``a_T_b`` is the pose of frame b expressed in frame a):

* ``base_T_tracker`` — the optical tracker's frame in the robot base frame;
* ``flange_T_tcp`` — the tool centre point (nozzle) on the robot flange; the TCP's z axis is the
  tool axis (spray / shot direction);
* ``tool_T_tcp`` — the robot TCP in the frame of the hand-held tool the tracker follows (identity
  when the tracked tool's z axis is its nozzle axis, as in the synthetic demonstrations);
* ``placement`` — a rigid move of the taught trajectory inside the tracker frame (e.g. the
  workpiece is clamped 5 cm further left than during the demonstration).

A taught tool pose ``tracker_T_tool`` becomes the TCP target
``base_T_tcp = base_T_tracker · placement · tracker_T_tool · tool_T_tcp``.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from skillcell.learning.skill import GeneralizedTrajectory


class CalibrationError(ValueError):
    """A calibration record is malformed."""


@dataclass(frozen=True)
class Frame:
    """A rigid transform: translation (m) and unit quaternion (x, y, z, w)."""

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quaternion: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        position = tuple(float(v) for v in self.position)
        quaternion = np.asarray(self.quaternion, dtype=float)
        if len(position) != 3 or quaternion.shape != (4,):
            raise CalibrationError("a frame needs 3 position and 4 quaternion values")
        norm = float(np.linalg.norm(quaternion))
        if not (np.all(np.isfinite(position)) and np.isfinite(norm)) or norm < 1e-9:
            raise CalibrationError(
                f"frame values must be finite with a non-zero quaternion: {self}"
            )
        object.__setattr__(self, "position", position)
        object.__setattr__(self, "quaternion", tuple((quaternion / norm).tolist()))

    @classmethod
    def from_se3(cls, placement: pin.SE3) -> Frame:
        q = pin.Quaternion(placement.rotation).coeffs()  # x, y, z, w
        return cls(tuple(placement.translation.tolist()), tuple(q.tolist()))

    @classmethod
    def from_rpy(
        cls, position: tuple[float, float, float], rpy: tuple[float, float, float]
    ) -> Frame:
        """From roll, pitch, yaw (rad, fixed axes x, y, z)."""
        return cls.from_se3(pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.asarray(position, dtype=float)))

    def to_se3(self) -> pin.SE3:
        x, y, z, w = self.quaternion
        return pin.SE3(pin.Quaternion(w, x, y, z).toRotationMatrix(), np.array(self.position))

    def to_dict(self) -> dict[str, list[float]]:
        return {"position": list(self.position), "quaternion": list(self.quaternion)}

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> Frame:
        unknown = set(values) - {"position", "quaternion"}
        if unknown:
            raise CalibrationError(f"unknown frame keys: {sorted(unknown)}")
        return cls(
            tuple(values.get("position", (0.0, 0.0, 0.0))),
            tuple(values.get("quaternion", (0.0, 0.0, 0.0, 1.0))),
        )


# Tracker frame in the base frame, per robot: the synthetic painting panel (plane z = 0, tool 0.2 m
# above it, pointing down) lies on a table in front of the robot, its long side (tracker x) across
# the robot (base y); the peening cylinder (axis tracker y, apex z = 0.5 m) sits on the same table.
# Heights chosen so that both tasks keep the wrist well inside the workspace (see docs/robot.md).
_QUARTER_TURN_Z = (0.0, 0.0, float(np.sin(np.pi / 4)), float(np.cos(np.pi / 4)))
DEFAULT_TRACKER: dict[str, Frame] = {
    "ur5": Frame((0.45, 0.0, -0.25), _QUARTER_TURN_Z),
    "ur10": Frame((0.65, 0.0, -0.30), _QUARTER_TURN_Z),
    "panda": Frame((0.50, 0.0, -0.25), _QUARTER_TURN_Z),
    "kinova": Frame((0.45, 0.0, -0.30), _QUARTER_TURN_Z),
}
#: A spray nozzle 10 cm out along the flange axis.
DEFAULT_FLANGE_T_TCP = Frame((0.0, 0.0, 0.10))


@dataclass(frozen=True)
class CellCalibration:
    """The cell's frames (see the module docstring); ``to_dict``/``from_dict`` for TOML."""

    base_T_tracker: Frame = field(default_factory=lambda: DEFAULT_TRACKER["ur5"])
    flange_T_tcp: Frame = DEFAULT_FLANGE_T_TCP
    tool_T_tcp: Frame = Frame()
    placement: Frame = Frame()

    @classmethod
    def default(cls, robot_name: str = "ur5") -> CellCalibration:
        """Defaults for a robot of example-robot-data (ur5 layout for unknown robots)."""
        return cls(base_T_tracker=DEFAULT_TRACKER.get(robot_name, DEFAULT_TRACKER["ur5"]))

    @classmethod
    def load(cls, path: str | Path | None, robot_name: str = "ur5") -> CellCalibration:
        """The calibration in a TOML file (:meth:`to_dict` tables), or the robot's default
        layout when ``path`` is empty or None.

        Raises
        ------
        OSError
            The file cannot be read.
        tomllib.TOMLDecodeError, CalibrationError
            It is not TOML, or not a calibration.
        """
        if not path:
            return cls.default(robot_name)
        with Path(path).expanduser().open("rb") as handle:
            return cls.from_dict(tomllib.load(handle), robot_name)

    def to_dict(self) -> dict[str, dict[str, list[float]]]:
        return {name: getattr(self, name).to_dict() for name in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, values: dict[str, Any], robot_name: str = "ur5") -> CellCalibration:
        """From :meth:`to_dict` output; missing frames take the robot's defaults."""
        unknown = set(values) - set(cls.__dataclass_fields__)
        if unknown:
            raise CalibrationError(f"unknown calibration keys: {sorted(unknown)}")
        base = cls.default(robot_name)
        frames = {name: Frame.from_dict(frame) for name, frame in values.items()}
        return cls(**{**{n: getattr(base, n) for n in cls.__dataclass_fields__}, **frames})

    def tcp_targets(self, positions: np.ndarray, orientations: np.ndarray | None) -> list[pin.SE3]:
        """TCP targets in the base frame for tool poses in the tracker frame.

        Parameters
        ----------
        positions : array, shape (n, 3)
        orientations : array, shape (n, 4) or None
            Quaternions (x, y, z, w); None means the tool axis points along the tracker's -z
            (straight at a panel in the plane z = 0), the natural pose for the synthetic tasks.
        """
        positions = np.asarray(positions, dtype=float)
        left = self.base_T_tracker.to_se3() * self.placement.to_se3()
        right = self.tool_T_tcp.to_se3()
        if orientations is None:
            down = pin.SE3(np.diag([1.0, -1.0, -1.0]), np.zeros(3))
            rotations = [down.rotation] * len(positions)
        else:
            quats = np.asarray(orientations, dtype=float)
            quats = quats / np.linalg.norm(quats, axis=1, keepdims=True)
            rotations = [pin.Quaternion(w, x, y, z).toRotationMatrix() for x, y, z, w in quats]
        return [left * pin.SE3(r, p) * right for r, p in zip(rotations, positions, strict=True)]

    def trajectory_targets(self, trajectory: GeneralizedTrajectory) -> list[pin.SE3]:
        """TCP targets in the base frame for every sample of a learned trajectory."""
        return self.tcp_targets(trajectory.positions, trajectory.orientations)

    def tracker_to_base(self, points: np.ndarray) -> np.ndarray:
        """Points (n, 3) from the tracker frame (after placement) to the base frame."""
        placement = self.base_T_tracker.to_se3() * self.placement.to_se3()
        return np.asarray(points, dtype=float) @ placement.rotation.T + placement.translation
