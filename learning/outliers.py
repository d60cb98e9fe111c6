"""Demonstrations that disagree with the others: another task, a botched attempt.

Each demonstration's distance to each other is the multidimensional DTW cost per aligned pair
of their normalized position and velocity (scale-free: the features are normalized over all
demos, so 2 cm and 2 m motions are screened alike). The medoid is the demonstration with the
smallest summed distance to the others. A demonstration is an outlier when its distance to the
medoid is far out of the others' spread, by the modified z-score of Iglewicz and Hoaglin,

    0.6745 · (d - median(d)) / MAD(d) > 3.5,

and at least 3 times the median distance: a set of near-identical demonstrations, whose MAD
is tiny, must not lose one for an ordinary difference, nor a set where one demonstration
skips or repeats a stroke (in the tests, a zig-zag of six strokes with one skipped sits at
2.0 times the median; a square loop among zig-zags at 16.5 times). At most a third of the
demonstrations (rounded down) are excluded and at least ``min_kept`` are kept, the farthest
going first; with fewer than 4 demonstrations no median is robust, and nothing is excluded.

DTW runs on every demonstration decimated to at most ``MAX_SCREEN_SAMPLES`` samples: the cost
per aligned pair barely moves with the rate, and screening stays a small part of learning.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from skillcell.learning.dtw import dtw
from skillcell.learning.skill import ExcludedDemo

MAX_SCREEN_SAMPLES = 400
Z_THRESHOLD = 3.5
MIN_RATIO = 3.0


@dataclass(frozen=True, eq=False)
class Screening:
    """The outcome of :func:`screen_demos`.

    Attributes
    ----------
    distances : array, shape (n_demos, n_demos)
        DTW cost per aligned pair between every two demos (normalized feature units).
    medoid : int
    kept : tuple of int
        Indices of the consistent demonstrations, increasing.
    excluded : tuple of ExcludedDemo
    """

    distances: np.ndarray
    medoid: int
    kept: tuple[int, ...]
    excluded: tuple[ExcludedDemo, ...]


def pairwise_distances(features: Sequence[np.ndarray], band: float | None = 0.2) -> np.ndarray:
    """DTW cost per aligned pair between every two sequences.

    Parameters
    ----------
    features : list of array, shape (n_steps, n_dims)
    band : float or None
        Sakoe–Chiba band (fraction of the longer sequence).

    Returns
    -------
    array, shape (n_sequences, n_sequences)
        Symmetric, zero diagonal.
    """
    short = [f[:: max(1, -(-f.shape[0] // MAX_SCREEN_SAMPLES))] for f in features]
    n = len(short)
    out = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            alignment = dtw(short[i], short[j], band=band)
            out[i, j] = out[j, i] = alignment.cost / alignment.path.shape[0]
    return out


def screen_demos(
    features: Sequence[np.ndarray],
    names: Sequence[str],
    *,
    band: float | None = 0.2,
    min_kept: int = 3,
) -> Screening:
    """Find the demonstrations that disagree with the rest (see the module docstring).

    Parameters
    ----------
    features : list of array, shape (n_steps, n_dims)
        Normalized position and velocity per demo.
    names : list of str
        For the reasons (empty: ``#index``).
    band : float or None
    min_kept : int

    Returns
    -------
    Screening
    """
    n = len(features)
    distances = pairwise_distances(features, band)
    medoid = int(np.argmin(distances.sum(axis=1)))
    if n < 4:
        return Screening(distances, medoid, tuple(range(n)), ())
    others = np.array([i for i in range(n) if i != medoid])
    d = distances[others, medoid]
    median = float(np.median(d))
    mad = float(np.median(np.abs(d - median)))
    z = 0.6745 * (d - median) / max(mad, 1e-12 * max(median, 1e-300))
    flagged = others[(z > Z_THRESHOLD) & (d > MIN_RATIO * median)]
    limit = max(0, min(n // 3, n - min_kept))
    flagged = sorted(flagged, key=lambda i: -distances[i, medoid])[:limit]
    excluded = tuple(
        ExcludedDemo(
            index=int(i),
            name=names[i] or f"#{i}",
            distance=float(distances[i, medoid]),
            reason=(
                f"DTW distance to the medoid demonstration {names[medoid] or f'#{medoid}'} "
                f"is {distances[i, medoid]:.3g}, {distances[i, medoid] / median:.1f}x the "
                f"median {median:.3g} of the others (modified z-score "
                f"{float(z[others == i][0]):.1f} > {Z_THRESHOLD}): another task or a botched "
                "demonstration"
            ),
        )
        for i in sorted(flagged)
    )
    dropped = {e.index for e in excluded}
    return Screening(distances, medoid, tuple(i for i in range(n) if i not in dropped), excluded)
