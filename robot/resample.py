"""Cartesian densification of a taught path before IK.

The learned trajectory is given at the tracker rate (100 Hz); where the tool moves fast, samples
can be centimetres apart, and how the path runs between them is then decided by interpolation.
Joint-space interpolation between far-apart IK solutions does not follow the Cartesian curve, so
extra samples are inserted (positions and orientations from quintic splines over time),
the same number in every interval, until consecutive points are at most ``max_step`` apart (or
the subdivision factor reaches its cap). Every original sample is kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import make_interp_spline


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
    max_step: float = 0.005,
    max_factor: int = 8,
) -> DensePath:
    """Subdivide every interval by the same factor (≤ ``max_factor``) so consecutive positions
    are at most ``max_step`` (m) apart."""
    times = np.asarray(times, dtype=float)
    positions = np.asarray(positions, dtype=float)
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    # One subdivision for every interval: a uniform time grid keeps the joint path's derivative
    # estimates (and with them the time parametrization) smooth; mixed spacing makes them ring.
    factor = int(min(max_factor, max(1, np.ceil(steps.max() / max_step))))
    pieces = np.full(len(steps), factor)
    if factor == 1:
        return DensePath(times, positions, orientations, np.arange(len(times)))
    fractions = [np.arange(k) / k for k in pieces]
    new_times = np.concatenate(
        [times[i] + f * (times[i + 1] - times[i]) for i, f in enumerate(fractions)] + [times[-1:]]
    )
    source = np.concatenate([np.full(k, i) for i, k in enumerate(pieces)] + [[len(times) - 1]])
    # Quintic, like the joint reference built from these points: inserted points from a cubic
    # would carry its third-derivative steps, which a quintic through them turns into ringing.
    new_positions = make_interp_spline(times, positions, k=5)(new_times)
    new_positions[np.r_[0, np.cumsum(pieces)]] = positions  # originals exactly
    new_orientations = None
    if orientations is not None:
        # Smooth, not slerp: slerp's angular velocity steps at every original sample, and the
        # IK turns such steps into joint jerk. Quintic on sign-aligned components, normalized.
        quats = np.array(orientations, dtype=float)
        flips = np.cumsum(np.r_[0, np.sum(quats[1:] * quats[:-1], axis=1) < 0]) % 2 == 1
        quats[flips] *= -1.0
        new_orientations = make_interp_spline(times, quats, k=5)(new_times)
        new_orientations /= np.linalg.norm(new_orientations, axis=1, keepdims=True)
    return DensePath(new_times, new_positions, new_orientations, source.astype(int))
