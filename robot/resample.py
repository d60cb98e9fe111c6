"""Cartesian densification of a taught path before IK.

The learned trajectory is given at the tracker rate (100 Hz); where the tool moves fast, samples
can be centimetres apart, and how the path runs between them is then decided by interpolation.
Joint-space interpolation between far-apart IK solutions does not follow the Cartesian curve, so
extra samples are inserted (positions from a cubic spline over time, orientations by slerp) until
consecutive points are at most ``max_step`` apart. Every original sample is kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, Slerp


@dataclass(frozen=True, eq=False)
class DensePath:
    """A densified path.

    Attributes
    ----------
    times : array, shape (n,)
    positions : array, shape (n, 3)
    orientations : array, shape (n, 4) or None
    source_index : array of int, shape (n,)
        Index of the original sample at or before each point.
    """

    times: np.ndarray
    positions: np.ndarray
    orientations: np.ndarray | None
    source_index: np.ndarray


def densify(
    times: np.ndarray,
    positions: np.ndarray,
    orientations: np.ndarray | None,
    max_step: float = 0.002,
) -> DensePath:
    """Insert samples so consecutive positions are at most ``max_step`` (m) apart."""
    times = np.asarray(times, dtype=float)
    positions = np.asarray(positions, dtype=float)
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    pieces = np.maximum(1, np.ceil(steps / max_step).astype(int))
    if np.all(pieces == 1):
        return DensePath(times, positions, orientations, np.arange(len(times)))
    fractions = [np.arange(k) / k for k in pieces]
    new_times = np.concatenate(
        [times[i] + f * (times[i + 1] - times[i]) for i, f in enumerate(fractions)] + [times[-1:]]
    )
    source = np.concatenate([np.full(k, i) for i, k in enumerate(pieces)] + [[len(times) - 1]])
    new_positions = CubicSpline(times, positions)(new_times)
    new_positions[np.r_[0, np.cumsum(pieces)]] = positions  # originals exactly
    new_orientations = None
    if orientations is not None:
        rotations = Rotation.from_quat(np.asarray(orientations, dtype=float))
        new_orientations = Slerp(times, rotations)(new_times).as_quat()
    return DensePath(new_times, new_positions, new_orientations, source.astype(int))
