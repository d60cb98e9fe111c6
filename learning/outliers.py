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

DTW barely sees a demonstration that stops early (the part it never drew is matched to its last
sample: in the shipped corpus one stopped after 60 % of its strokes sits at 1.0–2.7 times the
median distance). The ends are screened on their own: a demonstration also is an outlier when
its first or last sample lies more than ``END_GAP`` (a fifth) of the set's size from the
others' (their coordinate-wise median) and far out of their spread (modified z-score > 3.5).
On the shipped corpus a person's starts and ends stay within 0.13 of the size, a demonstration
stopped after 60 % of its strokes ends 0.23–0.95 away, and one that skips or repeats a stroke
ends where the others do. The size is the median over the demonstrations of their largest
extent along an axis, in the positions' own units.

DTW runs on every demonstration decimated to at most ``MAX_SCREEN_SAMPLES`` samples: the cost
per aligned pair barely moves with the rate, and screening stays a small part of learning.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from skillcell.learning.dtw import pairwise_mean_costs
from skillcell.learning.skill import ExcludedDemo

MAX_SCREEN_SAMPLES = 400
Z_THRESHOLD = 3.5
MIN_RATIO = 3.0
END_GAP = 0.2
MIN_SCREENED = 4  # below it no median of the others is robust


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
    return pairwise_mean_costs(short, band=band)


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
    size = float(np.median([np.ptp(p, axis=0).max() for p in positions]))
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
    features: Sequence[np.ndarray],
    names: Sequence[str],
    *,
    positions: Sequence[np.ndarray] | None = None,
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
    positions : list of array, shape (n_steps, n_dims), optional
        The demos' positions, for the screening of their ends (none without them).
    band : float or None
    min_kept : int

    Returns
    -------
    Screening
    """
    n = len(features)
    distances = pairwise_distances(features, band)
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
            f"DTW distance to the medoid demonstration {label[medoid]} is {d[k]:.3g}, "
            f"{d[k] / median:.1f}x the median {median:.3g} of the others (modified z-score "
            f"{z[k]:.1f} > {Z_THRESHOLD})"
        )
    if positions is not None:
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
            reason="; ".join(reasons[i]) + ": another task or a botched demonstration",
        )
        for i in sorted(flagged)
    )
    dropped = {e.index for e in excluded}
    return Screening(distances, medoid, tuple(i for i in range(n) if i not in dropped), excluded)
