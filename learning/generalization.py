"""The generalized trajectory: a weighted smoothing spline through the warped key points.

Paper section 4 / DESIGN.md step 11. Every demo contributes its key points (and, optionally,
points at fixed fractions between consecutive key points), each mapped onto the reference
demo's time line by DTW. Each pooled point is weighted by the inverse of the variance across
the demos at its time stamp (every demo warped onto the reference time line), per coordinate,
so the spline follows what the demonstrator did consistently and smooths over what varied.
One smoothing cubic spline per coordinate (``scipy.interpolate.UnivariateSpline`` with FITPACK's
smoothing condition Σ w·r² = n, see :func:`weighted_smoothing_spline`) is fitted to all pooled
points and sampled at the reference demo's sample times.

Orientation is splined in a tangent space: each quaternion q becomes log(q̄⁻¹ ⊗ q), a
rotation vector relative to the Markley mean q̄ of all of them, and back by the exponential.
That is sound while the orientations stay well within a half-turn of their mean (a hand-held
tool's do); raw quaternion components are never averaged or splined.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.interpolate import UnivariateSpline

from learning.demonstration import Demonstration
from learning.orientation import (
    align_signs,
    mean_quaternion,
    quaternion_multiply,
    relative_rotvec,
    rotvec_to_quaternion,
)
from learning.skill import GeneralizedTrajectory

# Smallest variance a group is credited with: the tracker's noise (0.5 mm, ~0.1°). Without it
# a group where demos agree to the micrometre would pin the spline with an unbounded weight.
POSITION_VARIANCE_FLOOR = (0.5e-3) ** 2
ANGLE_VARIANCE_FLOOR = np.deg2rad(0.1) ** 2


def anchor_points(keypoints: np.ndarray, points_per_segment: int) -> np.ndarray:
    """Fractional sample indices of the pooled points of one demo.

    Parameters
    ----------
    keypoints : array of int, shape (n_keypoints,)
    points_per_segment : int

    Returns
    -------
    array, shape ((n_keypoints - 1) · (points_per_segment + 1) + 1,)
        Key point k sits at entry k · (points_per_segment + 1); between them the segment's
        points at fractions 1/(M+1) .. M/(M+1).
    """
    keypoints = np.asarray(keypoints, dtype=float)
    fractions = np.arange(points_per_segment + 1) / (points_per_segment + 1)
    inner = keypoints[:-1, None] + fractions[None, :] * np.diff(keypoints)[:, None]
    return np.concatenate([inner.ravel(), keypoints[-1:]])


def weighted_smoothing_spline(
    times: np.ndarray, values: np.ndarray, weights: np.ndarray
) -> list[UnivariateSpline]:
    """One smoothing cubic spline per column, weighted by inverse variance.

    With weights 1/σ² the residuals are expected to sum to about one per point
    (Σ w·r² ≈ n, a χ² with n degrees of freedom), which is FITPACK's smoothing condition
    ``s = n`` with its weights 1/σ: the spline bends no more than the demos' spread requires.

    Parameters
    ----------
    times : array, shape (n_points,)
    values : array, shape (n_points, n_dims)
    weights : array, shape (n_points, n_dims)
        Weights of the squared residuals (inverse variances).

    Returns
    -------
    list of scipy.interpolate.UnivariateSpline, one per column
    """
    # The spline needs distinct abscissae: pool points within the same millisecond into their
    # weighted mean with the summed weight (the same least-squares problem up to a
    # sub-millisecond shift).
    unique, inverse = np.unique(np.round(times, 3), return_inverse=True)
    splines = []
    for d in range(values.shape[1]):
        w = np.bincount(inverse, weights=weights[:, d])
        y = np.bincount(inverse, weights=weights[:, d] * values[:, d]) / w
        k = min(3, unique.shape[0] - 1)
        splines.append(UnivariateSpline(unique, y, w=np.sqrt(w), k=k, s=float(unique.shape[0])))
    return splines


def _evaluate(splines: Sequence[UnivariateSpline], at: np.ndarray) -> np.ndarray:
    return np.column_stack([spline(at) for spline in splines])


def generalize(
    demos: Sequence[Demonstration],
    keypoints: Sequence[np.ndarray],
    reference_times: Sequence[np.ndarray],
    reference: int,
    *,
    points_per_segment: int = 8,
) -> GeneralizedTrajectory:
    """Generalize demonstrations into one trajectory on the reference time line.

    Parameters
    ----------
    demos : sequence of Demonstration
    keypoints : sequence of array of int, shape (n_keypoints,)
        Key points' sample indices per demo; the same count in every demo (first and last
        sample included).
    reference_times : sequence of array, shape (n_steps,)
        Per demo, the reference-time (s from the reference's start) of each of its samples,
        from DTW; the identity for the reference itself.
    reference : int
        Index of the reference demo.
    points_per_segment : int
        Pooled points between consecutive key points (0 = key points only).

    Returns
    -------
    GeneralizedTrajectory
    """
    counts = {len(k) for k in keypoints}
    if len(counts) != 1:
        raise ValueError(f"every demo needs the same number of key points, got {sorted(counts)}")
    n_keypoints = counts.pop()
    if n_keypoints < 2:
        raise ValueError("generalization needs at least 2 key points per demo")
    stride = points_per_segment + 1
    anchors = [anchor_points(k, points_per_segment) for k in keypoints]
    samples = [np.arange(d.n_steps) for d in demos]
    times = np.stack(
        [np.interp(a, s, r) for a, s, r in zip(anchors, samples, reference_times, strict=True)]
    )
    positions = np.stack(
        [
            np.column_stack([np.interp(a, s, d.positions[:, c]) for c in range(3)])
            for a, s, d in zip(anchors, samples, demos, strict=True)
        ]
    )  # (n_demos, n_groups, 3)
    ref = demos[reference]
    out_times = ref.times - ref.times[0]
    variance = _variance_at_same_time(
        [d.positions for d in demos], reference_times, out_times, POSITION_VARIANCE_FLOOR
    )
    weights = 1.0 / _interp_rows(times, out_times, variance)
    splines = weighted_smoothing_spline(
        times.ravel(), positions.reshape(-1, 3), weights.reshape(-1, 3)
    )
    out_positions = _evaluate(splines, out_times)
    out_orientations = None
    if all(d.orientations is not None for d in demos):
        out_orientations = _generalize_orientation(
            demos, anchors, times, reference_times, out_times
        )
    keypoint_times = times[:, ::stride].mean(axis=0)
    keypoint_positions = _evaluate(splines, keypoint_times)
    return GeneralizedTrajectory(
        times=out_times,
        positions=out_positions,
        orientations=out_orientations,
        keypoint_times=keypoint_times,
        keypoint_positions=keypoint_positions,
    )


def _generalize_orientation(
    demos: Sequence[Demonstration],
    anchors: Sequence[np.ndarray],
    times: np.ndarray,
    reference_times: Sequence[np.ndarray],
    out_times: np.ndarray,
) -> np.ndarray:
    signed = [align_signs(d.orientations) for d in demos]
    mean = mean_quaternion(np.concatenate(signed))
    tangents = [relative_rotvec(q, mean) for q in signed]  # (n_steps, 3) per demo
    pooled = np.stack(
        [
            np.column_stack([np.interp(a, np.arange(t.shape[0]), t[:, c]) for c in range(3)])
            for a, t in zip(anchors, tangents, strict=True)
        ]
    )  # (n_demos, n_groups, 3)
    variance = _variance_at_same_time(tangents, reference_times, out_times, ANGLE_VARIANCE_FLOOR)
    weights = 1.0 / _interp_rows(times, out_times, variance)
    splines = weighted_smoothing_spline(
        times.ravel(), pooled.reshape(-1, 3), weights.reshape(-1, 3)
    )
    q = quaternion_multiply(mean, rotvec_to_quaternion(_evaluate(splines, out_times)))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _variance_at_same_time(
    values: Sequence[np.ndarray],
    reference_times: Sequence[np.ndarray],
    out_times: np.ndarray,
    floor: float,
) -> np.ndarray:
    """Variance across demos of their values warped onto the reference time line.

    This is the paper's "variance relative to the other trajectories with the same time stamps":
    every demo is evaluated at each reference time, so a demo that is merely faster or slower
    somewhere does not count as variability. Returns shape (n_out, n_dims), at least ``floor``.
    """
    warped = np.stack(
        [
            np.column_stack([np.interp(out_times, r, v[:, c]) for c in range(v.shape[1])])
            for v, r in zip(values, reference_times, strict=True)
        ]
    )
    return warped.var(axis=0) + floor


def _interp_rows(times: np.ndarray, grid: np.ndarray, table: np.ndarray) -> np.ndarray:
    """``table`` (n_grid, n_dims) interpolated at ``times`` (any shape) → (*times.shape, n_dims)."""
    flat = times.ravel()
    out = np.column_stack([np.interp(flat, grid, table[:, c]) for c in range(table.shape[1])])
    return out.reshape(*times.shape, table.shape[1])
