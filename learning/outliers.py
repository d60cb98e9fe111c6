"""Demonstrations that disagree with the others: another task, a botched attempt.

Each demonstration's *path shape* is compared with every other's, independently of when, how
fast, where and how large it was drawn: its positions smoothed
(:func:`~skillcell.learning.features.smoothed_positions`, the tremor out), resampled at
``PATH_POINTS`` points evenly spaced along the path, centred on their centroid and divided by
the path's own size, and beside each point ``TANGENT_WEIGHT`` times the path's unit direction
there (:func:`path_shape`). The distance of two demonstrations is the multidimensional DTW cost
per aligned pair of their path shapes. The direction matters as much as the place: a zig-zag
drawn through a row of small loops stays inside them, but never turns the way they do. The
size is left out because people draw one shape larger or smaller from one time to the next (in
the LASA handwriting data one C of seven is a quarter smaller than the rest).

The medoid is the demonstration with the smallest summed distance to the others. A
demonstration is an outlier when its distance to the medoid is far out of the others' spread,
by the modified z-score of Iglewicz and Hoaglin,

    0.6745 · (d - median(d)) / MAD(d) > 3.5,

and at least ``MIN_RATIO`` (2.7) times the median distance, so that a set of near-identical
demonstrations, whose MAD is tiny, does not lose one for an ordinary difference. Measured
(``benchmarks/generalization_corpus.py``): on real people's handwriting (the LASA data set, 26
shapes of 7 demonstrations, each set whole and every 6 of 7) no demonstration lies beyond 2.43
times the median; on the generated corpus (84 sets, each whole) the ordinary ones stay within
2.0 times, another task's shape lies 3.1-21 times away, a botched demonstration (stopped early,
deformed) 3.0-11 times, and one that leaves out a stroke or draws one twice 2.2-13 times: 22 of
those 28 are excluded, their path not the task's even if the person meant it to be (with
``screen_outliers`` off they are kept, the key points they miss placed by DTW).
``TANGENT_WEIGHT`` and ``MIN_RATIO`` were chosen on those two data sets (the previous screen, on
normalized position and velocity in time, saw a zig-zag among loops at 1.4 times the median; a
screen on the path in units of the set's size saw a person's smaller C at 2.8 times).
At most a third of the demonstrations (rounded down) are excluded and at least ``min_kept`` are
kept, the farthest going first; with fewer than 4 demonstrations no median is robust, and
nothing is excluded.

A demonstration that stops early is screened by its ends as well: it is an outlier when its
first or last sample lies more than ``END_GAP`` (0.35) of the set's size from the others'
(their coordinate-wise median) and far out of their spread (modified z-score > 3.5). People's
starts and ends stay within 0.13 of the size on the corpus and within 0.27 in the LASA data; a
corpus demonstration stopped after 60 % of its strokes ends 0.23-0.95 away (its path names it
too). The size is the median over the demonstrations of their largest extent along an axis, in
the positions' own units.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from skillcell.learning.dtw import pairwise_mean_costs
from skillcell.learning.features import smoothed_positions
from skillcell.learning.skill import ExcludedDemo

PATH_POINTS = 200
TANGENT_WEIGHT = 0.4
Z_THRESHOLD = 3.5
MIN_RATIO = 2.7
END_GAP = 0.35
MIN_SCREENED = 4  # below it no median of the others is robust


@dataclass(frozen=True, eq=False)
class Screening:
    """The outcome of :func:`screen_demos`.

    Attributes
    ----------
    distances : array, shape (n_demos, n_demos)
        DTW cost per aligned pair between every two demos' :func:`path_shape`.
    medoid : int
    kept : tuple of int
        Indices of the consistent demonstrations, increasing.
    excluded : tuple of ExcludedDemo
    """

    distances: np.ndarray
    medoid: int
    kept: tuple[int, ...]
    excluded: tuple[ExcludedDemo, ...]


def set_size(positions: Sequence[np.ndarray]) -> float:
    """The median over the demos of their largest extent along an axis (positions' units)."""
    return float(np.median([np.ptp(p, axis=0).max() for p in positions]))


def path_shape(times: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """A demonstration's drawn path, free of its timing, place and size: smoothed, resampled
    evenly along its length, centred on its centroid, in units of its own size, with its
    direction beside it.

    Parameters
    ----------
    times : array, shape (n_steps,)
    positions : array, shape (n_steps, n_dims)

    Returns
    -------
    array, shape (PATH_POINTS, 2 * n_dims)
        Columns: the centred position over the path's largest extent along an axis, then
        ``TANGENT_WEIGHT`` times the unit direction of the path (zero where it does not move).
    """
    path = smoothed_positions(times, positions)
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    at = np.linspace(0.0, along[-1], PATH_POINTS)
    resampled = np.column_stack([np.interp(at, along, column) for column in path.T])
    resampled -= resampled.mean(axis=0)
    extent = float(np.ptp(resampled, axis=0).max())
    if extent > 0.0:
        resampled /= extent
    step = np.gradient(resampled, axis=0)
    norm = np.linalg.norm(step, axis=1, keepdims=True)
    direction = np.divide(step, norm, out=np.zeros_like(step), where=norm > 0)
    return np.hstack([resampled, TANGENT_WEIGHT * direction])


def end_gaps(positions: Sequence[np.ndarray]) -> np.ndarray:
    """How far each demonstration starts or ends from where the others do.

    Parameters
    ----------
    positions : list of array, shape (n_steps, n_dims)

    Returns
    -------
    array, shape (n_demos,)
        The larger of the distances of a demo's first and last samples to the coordinate-wise
        median of all demos' first and last samples, in units of the set's size.
    """
    size = set_size(positions)
    gaps = np.zeros(len(positions))
    for at in (0, -1):
        ends = np.array([p[at] for p in positions])
        gap = np.linalg.norm(ends - np.median(ends, axis=0), axis=1) / max(size, 1e-300)
        gaps = np.maximum(gaps, gap)
    return gaps


def modified_z(values: np.ndarray) -> np.ndarray:
    """Iglewicz and Hoaglin's modified z-score, 0.6745 (x - median) / MAD."""
    median = float(np.median(values))
    mad = float(np.median(np.abs(values - median)))
    return 0.6745 * (values - median) / max(mad, 1e-12 * max(abs(median), 1e-300))


def screen_demos(
    times: Sequence[np.ndarray],
    positions: Sequence[np.ndarray],
    names: Sequence[str],
    *,
    band: float | None = 0.2,
    min_kept: int = 3,
) -> Screening:
    """Find the demonstrations that disagree with the rest (see the module docstring).

    Parameters
    ----------
    times : list of array, shape (n_steps,)
        Seconds per demo, strictly increasing.
    positions : list of array, shape (n_steps, n_dims)
    names : list of str
        For the reasons (empty: ``#index``).
    band : float or None
        Sakoe–Chiba band of the DTW between path shapes (fraction of ``PATH_POINTS``).
    min_kept : int

    Returns
    -------
    Screening
    """
    n = len(positions)
    size = set_size(positions)
    if not size > 0.0:  # nothing moves: no shape to compare (learning refuses it, naming why)
        return Screening(np.zeros((n, n)), 0, tuple(range(n)), ())
    shapes = [path_shape(t, p) for t, p in zip(times, positions, strict=True)]
    distances = pairwise_mean_costs(shapes, band=band)
    medoid = int(np.argmin(distances.sum(axis=1)))
    if n < MIN_SCREENED:
        return Screening(distances, medoid, tuple(range(n)), ())
    label = [name or f"#{i}" for i, name in enumerate(names)]
    others = np.array([i for i in range(n) if i != medoid])
    d = distances[others, medoid]
    median = float(np.median(d))
    z = modified_z(d)
    reasons: dict[int, list[str]] = {}
    for k in np.flatnonzero((z > Z_THRESHOLD) & (d > MIN_RATIO * median)):
        reasons.setdefault(int(others[k]), []).append(
            f"its path's DTW distance to the medoid demonstration {label[medoid]}'s is "
            f"{d[k]:.3g}, {d[k] / median:.1f}x the median {median:.3g} of the others (modified "
            f"z-score {z[k]:.1f} > {Z_THRESHOLD})"
        )
    gaps = end_gaps(positions)
    gap_z = modified_z(gaps)
    for i in np.flatnonzero((gap_z > Z_THRESHOLD) & (gaps > END_GAP)):
        reasons.setdefault(int(i), []).append(
            f"it starts or ends {gaps[i]:.2f} of the set's size from where the others do "
            f"(median {np.median(gaps):.2f}, modified z-score {gap_z[i]:.1f} > {Z_THRESHOLD})"
        )
    limit = max(0, min(n // 3, n - min_kept))
    flagged = sorted(reasons, key=lambda i: -distances[i, medoid])[:limit]
    excluded = tuple(
        ExcludedDemo(
            index=i,
            name=label[i],
            distance=float(distances[i, medoid]),
            reason="; ".join(reasons[i])
            + ": another task, a botched attempt, or strokes left out or drawn twice",
        )
        for i in sorted(flagged)
    )
    dropped = {e.index for e in excluded}
    return Screening(distances, medoid, tuple(i for i in range(n) if i not in dropped), excluded)
