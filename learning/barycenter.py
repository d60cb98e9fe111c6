"""Key-point-anchored DTW barycenter averaging: every demo's samples on one average time line.

DBA (Petitjean, Ketterlin & Gançarski 2011) refines an average sequence by aligning every
sequence to it and replacing each average sample by the mean of the samples matched to it. Here
each alignment is forced through the demos' corresponding CRF key points
(:func:`skillcell.learning.dtw.anchored_dtw`): the key points are what a plain average lacks,
and anchoring on them removes the singular warps plain DTW makes where one demo hesitates or
pauses (a whole pause matched to one sample of the others, or one sample of the pause matched
to a whole stroke).

1. The average starts as the reference demo (the DTW medoid: the least biased start).
2. Each round, every demo is aligned to the average, anchored on key points; per average sample
   and demo, the matched samples' features, values and times are averaged. The new average is
   the mean of those over the demos, each demo alike. (Weighting the demos by their
   consistency, the inverse of their residual to the average, was tried: with the two rounds
   the values come from the second round's alignment to the first, unweighted average, so the
   weights changed nothing the caller uses; a third round moved nothing measurable.)
3. The time line accumulates the median over the demos of their time steps between
   consecutive average samples (:func:`median_timeline`): a pause or hesitation in one demo
   advances only that demo's time, so it does not appear in the average, which keeps a human
   speed profile.

The average keeps the reference's sample count and key-point indices; the caller fits the
smoothing spline to the per-demo matched values (:mod:`skillcell.learning.generalization`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from skillcell.learning.dtw import anchored_dtw, smooth_increments, smooth_warp

# Rounds of DBA: the second round moved the corpus figures by under 1 %, a third by nothing
# measurable; each round is one DTW per demo.
N_ROUNDS = 2
# A demo's matched sample is pulled to within this many robust standard deviations (1.4826 x
# the median distance of the demos to their per-sample median) of that median
# (:func:`winsorized_values`). On the corpus sets where one demo skips or repeats a stroke
# (four folds each) 2 took the DTW measure from 1.022-1.152 of the DTW-aligned mean to
# 0.970-1.027 (3: 0.986-1.073) and left the clean sets within 0.5 %.
CLIP_SCALES = 2.0
# The robust scale at a sample is at least this fraction of its median along the path: where
# every demo agrees (a common rest) it would otherwise clip ordinary differences.
SCALE_FLOOR_FRACTION = 0.2


@dataclass(frozen=True, eq=False)
class Barycenter:
    """The average of the demos and every demo's samples matched to it.

    Attributes
    ----------
    times : array, shape (m,)
        The average time line (s from the start), strictly increasing.
    features : array, shape (m, n_features)
        The average of the alignment features.
    values : array, shape (n_demos, m, n_values)
        Per demo, the mean of its values matched to each average sample.
    keypoints : array of int, shape (n_keypoints,)
        The average's key points (the reference's).
    """

    times: np.ndarray
    features: np.ndarray
    values: np.ndarray
    keypoints: np.ndarray

    def mean(self) -> np.ndarray:
        """The mean of ``values`` over the demos, shape (m, n_values)."""
        return self.values.mean(axis=0)


def anchored_barycenter(
    features: Sequence[np.ndarray],
    values: Sequence[np.ndarray],
    times: Sequence[np.ndarray],
    keypoints: Sequence[np.ndarray],
    reference: int,
    *,
    band: float | None = 0.2,
    n_rounds: int = N_ROUNDS,
    time_smoothing: float = 0.0,
) -> Barycenter:
    """The key-point-anchored DBA of the demos (module docstring).

    Parameters
    ----------
    features : sequence of array, shape (n_steps, n_features)
        What DTW aligns, per demo (normalized position and velocity).
    values : sequence of array, shape (n_steps, n_values)
        What is averaged, per demo (positions, orientation tangents).
    times : sequence of array, shape (n_steps,)
        Sample times per demo (s, from its start).
    keypoints : sequence of array of int, shape (n_keypoints,)
        Corresponding key points per demo, the same count in every demo.
    reference : int
        The demo the average starts from.
    band : float or None
        Sakoe–Chiba band within each key-point segment.
    n_rounds : int
    time_smoothing : float
        Gaussian smoothing of the time line, in average samples.

    Returns
    -------
    Barycenter
    """
    n_demos = len(features)
    if not n_demos == len(values) == len(times) == len(keypoints):
        raise ValueError("features, values, times and keypoints need one entry per demo")
    if len({len(k) for k in keypoints}) != 1:
        raise ValueError("every demo needs the same number of key points")
    if n_rounds < 1:
        raise ValueError(f"n_rounds must be at least 1, got {n_rounds}")
    average = np.asarray(features[reference], dtype=float)
    anchors = np.asarray(keypoints[reference])
    m = average.shape[0]
    for _ in range(n_rounds):
        matched = [
            _matched_means(
                anchored_dtw(f, average, k, anchors, band=band).path,
                m,
                np.column_stack([f, v, t]),
            )
            for f, v, t, k in zip(features, values, times, keypoints, strict=True)
        ]
        stacked = np.stack(matched)  # (n_demos, m, n_features + n_values + 1)
        n_features = average.shape[1]
        demo_features = stacked[:, :, :n_features]
        average = demo_features.mean(axis=0)
    return Barycenter(
        times=median_timeline(
            stacked[:, :, -1], float(np.median([t[-1] - t[0] for t in times])), time_smoothing
        ),
        features=average,
        values=stacked[:, :, n_features:-1],
        keypoints=anchors,
    )


def winsorized_values(values: np.ndarray, clip: float = CLIP_SCALES) -> np.ndarray:
    """The demos' matched values with each demo's outlying stretches pulled in.

    Per average sample, each demo's deviation from the per-sample median over the demos
    (a vector: a position, a rotation vector) is shortened to at most ``clip`` robust standard
    deviations (1.4826 × the median deviation length there; at least
    ``SCALE_FLOOR_FRACTION`` of its median along the path), its direction kept. Where one demo
    skips or repeats a stroke, DTW matches its chord or its retrace to the others' stroke; the
    mean of the demos would bend towards it by 1/n of the gap, the winsorized values barely.
    Elsewhere the demos lie within the clip and nothing changes.

    Parameters
    ----------
    values : array, shape (n_demos, m, n_dims)
    clip : float

    Returns
    -------
    array, shape (n_demos, m, n_dims)
    """
    values = np.asarray(values, dtype=float)
    if values.shape[0] < 3:  # no median distinguishes a deviating demo among two
        return values
    median = np.median(values, axis=0)
    deviation = values - median
    length = np.linalg.norm(deviation, axis=2)  # (n_demos, m)
    scale = 1.4826 * np.median(length, axis=0)
    scale = np.maximum(scale, SCALE_FLOOR_FRACTION * float(np.median(scale)))
    limit = clip * scale
    factor = np.minimum(1.0, limit / np.maximum(length, np.finfo(float).tiny))
    return median + deviation * factor[:, :, None]


def median_timeline(times: np.ndarray, duration: float, smoothing: float) -> np.ndarray:
    """The demos' typical timing on the average's samples, where a pause in one is ignored.

    Each demo's matched times are smoothed (Gaussian, ``smoothing`` samples), their steps
    from one average sample to the next are taken, and the median step over the demos is
    accumulated, scaled to ``duration`` (the demos' median). Where one demo pauses it alone
    advances in time and the median step is the others' (the median of the times themselves
    would follow the pausing demo through the middle ranks: with 4 demos it stopped the tool
    for 0.3 s).

    Parameters
    ----------
    times : array, shape (n_demos, m)
        Per demo, the mean time of its samples matched to each average sample.
    duration : float
    smoothing : float

    Returns
    -------
    array, shape (m,)
        From 0, strictly increasing.
    """
    smooth = smooth_increments(times, smoothing, axis=1) if smoothing > 0 else times
    steps = np.median(np.diff(smooth, axis=1), axis=0)
    cumulative = np.concatenate([[0.0], np.cumsum(np.maximum(steps, 0.0))])
    # smooth_warp to [0, 1]: the median switches between demos, which leaves kinks; then
    # strictly increasing, ends pinned.
    return duration * smooth_warp(cumulative, 2, sigma=smoothing)


def _matched_means(path: np.ndarray, m: int, rows: np.ndarray) -> np.ndarray:
    """Per reference index 0..m-1, the mean of the query rows matched to it, shape (m, k)."""
    counts = np.bincount(path[:, 1], minlength=m)
    sums = np.zeros((m, rows.shape[1]))
    np.add.at(sums, path[:, 1], rows[path[:, 0]])
    return sums / counts[:, None]
