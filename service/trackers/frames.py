"""A tracking system's axes and units, mapped onto the tracker frame the samples are in.

The service's tracker frame is right-handed, Z up, in metres (the frame ``base_T_tracker`` of
the cell calibration refers to). A system that streams another convention is described by
:class:`FrameConvention`: which of its axes, signed, becomes each of the tracker frame's axes,
and its length unit. OptiTrack's Motive streams Y up by default: ``axes = "x,-z,y"`` (the
tracker frame's x is the system's x, its y the system's -z, its z the system's up y), a
rotation of +90° about x. Only rotations are accepted: a mapping with a mirror (determinant
-1) would turn a right-handed system left-handed and no quaternion could carry it, so it is
refused rather than half applied.

A body's pose ``system_T_body`` becomes ``tracker_T_body = tracker_R_system · system_T_body``:
positions are rotated and scaled, orientations rotated on the left; the body's own frame is
the body's, untouched. Pure numpy: the bridge (:mod:`skillcell.service.trackers.bridge`) and
the C3D import (:mod:`skillcell.service.files.c3d_import`) share it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial.transform import Rotation

from skillcell.learning.orientation import quaternion_multiply

#: Length units a system may stream in, as metres per unit.
UNITS_M: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
_AXES = "xyz"


class FrameError(ValueError):
    """An axis mapping or unit that cannot describe a tracking system (message for people)."""


def parse_axes(spec: str) -> np.ndarray:
    """``"x,-z,y"`` → the rotation ``tracker_R_system``, shape (3, 3).

    Row i is the system axis (signed) that becomes the tracker frame's axis i.
    """
    parts = [p.strip().lower() for p in spec.split(",")]
    if len(parts) != 3:
        raise FrameError(f"axes {spec!r}: give three signed axes such as 'x,-z,y'")
    rotation = np.zeros((3, 3))
    for row, part in enumerate(parts):
        sign = -1.0 if part.startswith("-") else 1.0
        name = part.lstrip("+-")
        if name not in _AXES or len(name) != 1:
            raise FrameError(f"axes {spec!r}: {part!r} is not one of x, y, z with a sign")
        rotation[row, _AXES.index(name)] = sign
    if sorted(np.flatnonzero(rotation.any(axis=0))) != [0, 1, 2]:
        raise FrameError(f"axes {spec!r}: each of x, y, z must appear once")
    if np.linalg.det(rotation) < 0:
        raise FrameError(
            f"axes {spec!r} mirror the frame (a left-handed result): flip the sign of one axis"
        )
    return rotation


def axes_from_screen(x_screen: str, y_screen: str) -> str:
    """The mapping onto Z up from a C3D file's ``POINT:X_SCREEN`` / ``POINT:Y_SCREEN``.

    ``Y_SCREEN`` is the file's vertical axis (``+Z`` in Vicon and Qualisys exports, ``+Y`` in
    Motive's): it becomes the tracker frame's z; ``X_SCREEN`` stays the x axis.
    """
    x, up = _signed_axis(x_screen), _signed_axis(y_screen)
    if x[1] == up[1]:
        raise FrameError(f"X_SCREEN {x_screen!r} and Y_SCREEN {y_screen!r} name the same axis")
    ex, ez = np.zeros(3), np.zeros(3)
    ex["xyz".index(x[1])] = x[0]
    ez["xyz".index(up[1])] = up[0]
    ey = np.cross(ez, ex)  # right-handed: y = z × x
    rows = [ex, ey, ez]
    return ",".join(
        ("-" if row[int(np.flatnonzero(row)[0])] < 0 else "") + _AXES[int(np.flatnonzero(row)[0])]
        for row in rows
    )


def _signed_axis(text: str) -> tuple[float, str]:
    value = text.strip().lower()
    sign = -1.0 if value.startswith("-") else 1.0
    name = value.lstrip("+-")
    if name not in ("x", "y", "z"):
        raise FrameError(f"screen axis {text!r} is not one of +X, -X, +Y, -Y, +Z, -Z")
    return sign, name


def rotation_quaternion(rotation: np.ndarray) -> np.ndarray:
    """A proper rotation matrix (3, 3) as a unit quaternion (x, y, z, w), shape (4,)."""
    return Rotation.from_matrix(rotation).as_quat()


@dataclass(frozen=True)
class FrameConvention:
    """How a system's poses map onto the tracker frame (Z up, metres).

    Parameters
    ----------
    axes : str
        Signed system axes that become the tracker frame's x, y, z (``"x,y,z"``: the same).
    units : str
        The system's length unit: ``m``, ``cm`` or ``mm``.
    """

    axes: str = "x,y,z"
    units: str = "m"

    def __post_init__(self) -> None:
        parse_axes(self.axes)
        if self.units not in UNITS_M:
            raise FrameError(f"units {self.units!r}: one of {', '.join(UNITS_M)}")

    @cached_property
    def rotation(self) -> np.ndarray:
        """``tracker_R_system``, shape (3, 3)."""
        return parse_axes(self.axes)

    @cached_property
    def _plain(self) -> tuple[tuple[tuple[float, float, float], ...], tuple[float, ...]]:
        rows = tuple(tuple(float(v) * self.scale for v in row) for row in self.rotation)
        return rows, tuple(float(v) for v in rotation_quaternion(self.rotation))

    @property
    def scale(self) -> float:
        """Metres per system unit."""
        return UNITS_M[self.units]

    def positions(self, positions: np.ndarray) -> np.ndarray:
        """System positions (n, 3) or (3,) in its unit → tracker frame, metres (same shape)."""
        return np.asarray(positions, dtype=float) @ self.rotation.T * self.scale

    def orientations(self, quaternions: np.ndarray) -> np.ndarray:
        """``system_R_body`` quaternions (x, y, z, w), shape (n, 4) or (4,) → ``tracker_R_body``."""
        return quaternion_multiply(rotation_quaternion(self.rotation), quaternions)

    def pose(
        self, position: tuple[float, float, float], quaternion: tuple[float, float, float, float]
    ) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        """One pose, in plain floats (the bridge's per-frame path: numpy costs more on 3 and 4
        numbers than the arithmetic). Same results as :meth:`positions` / :meth:`orientations`.
        """
        rows, (ax, ay, az, aw) = self._plain
        x, y, z = position
        p = tuple(r[0] * x + r[1] * y + r[2] * z for r in rows)
        bx, by, bz, bw = quaternion
        q = (
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        )
        return p, q  # type: ignore[return-value]
