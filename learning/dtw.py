"""Multidimensional dynamic time warping, and mapping times onto a reference time line.

The O(n·m) dynamic programme is compiled with numba: its cell-to-cell dependency leaves no
vectorizable axis in numpy (an anti-diagonal sweep would be O(n + m) Python steps of unequal
length). An optional Sakoe–Chiba band restricts the search to |j - i·(m-1)/(n-1)| <= w cells,
which makes it O(n·w) and keeps the alignment from wandering far off the diagonal. One kernel
takes a column window per row, so the band and the key-point-anchored alignment
(:func:`anchored_dtw`, each segment between corresponding key points in its own band) share it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numba
import numpy as np
from scipy.ndimage import gaussian_filter1d


@dataclass(frozen=True, eq=False)
class Alignment:
    """A DTW alignment of a query sequence to a reference sequence.

    Attributes
    ----------
    path : array of int, shape (n_pairs, 2)
        Matched (query index, reference index) pairs from (0, 0) to (n - 1, m - 1), each index
        non-decreasing, steps of (1, 0), (0, 1) or (1, 1).
    cost : float
        Sum of the Euclidean distances along the path.
    """

    path: np.ndarray
    cost: float

    def reference_index(self, n_query: int) -> np.ndarray:
        """For each query sample, the mean reference index it is matched to.

        Returns
        -------
        array, shape (n_query,)
            Fractional reference indices, non-decreasing.
        """
        sums = np.bincount(self.path[:, 0], weights=self.path[:, 1], minlength=n_query)
        counts = np.bincount(self.path[:, 0], minlength=n_query)
        return sums / counts

    def map_times(
        self, query_times: np.ndarray, reference_times: np.ndarray, times: np.ndarray
    ) -> np.ndarray:
        """Map times of the query's time line onto the reference time line.

        Parameters
        ----------
        query_times : array, shape (n,)
            The query's sample times.
        reference_times : array, shape (m,)
            The reference's sample times.
        times : array, shape (k,)
            Times on the query's time line (e.g. its key points).

        Returns
        -------
        array, shape (k,)
        """
        index = np.interp(times, query_times, self.reference_index(query_times.shape[0]))
        return np.interp(index, np.arange(reference_times.shape[0]), reference_times)


def dtw(query: np.ndarray, reference: np.ndarray, *, band: float | None = None) -> Alignment:
    """Align ``query`` to ``reference`` by DTW with Euclidean local cost.

    Parameters
    ----------
    query : array, shape (n, n_dims) or (n,)
    reference : array, shape (m, n_dims) or (m,)
    band : float, optional
        Sakoe–Chiba half-width as a fraction of max(n, m); None searches the whole matrix.

    Returns
    -------
    Alignment
    """
    a, b = _checked(query, reference)
    lo, hi = _band_window(0, a.shape[0], 0, b.shape[0] - 1, band)
    path, cost = _dtw_kernel(a, b, lo, hi)
    return Alignment(path=path, cost=float(cost))


def pairwise_mean_costs(sequences: list[np.ndarray], *, band: float | None = None) -> np.ndarray:
    """The DTW cost per aligned pair (:func:`dtw`'s ``cost / len(path)``) between every two
    sequences, each checked once (not once per pair: for 500 short demonstrations the checks
    cost more than the DTWs).

    Parameters
    ----------
    sequences : list of array, shape (n_k, n_dims)
    band : float, optional

    Returns
    -------
    array, shape (n_sequences, n_sequences)
        Symmetric, zero diagonal.
    """
    checked = [_checked_one(x) for x in sequences]
    n = len(checked)
    out = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            a, b = checked[i], checked[j]
            if a.shape[1] != b.shape[1]:
                raise ValueError(f"dimension mismatch: {a.shape[1]} and {b.shape[1]}")
            lo, hi = _band_window(0, a.shape[0], 0, b.shape[0] - 1, band)
            path, cost = _dtw_kernel(a, b, lo, hi)
            out[i, j] = out[j, i] = cost / path.shape[0]
    return out


def anchored_dtw(
    query: np.ndarray,
    reference: np.ndarray,
    query_anchors: np.ndarray,
    reference_anchors: np.ndarray,
    *,
    band: float | None = None,
) -> Alignment:
    """DTW forced through corresponding anchors (key points), each segment in its own band.

    The path passes through every anchor pair (query_anchors[k], reference_anchors[k]), and the
    query samples between anchors k and k + 1 are only matched to reference samples between
    the same anchors: a key point is never mapped across another. Within a segment the
    Sakoe–Chiba band follows the segment's own diagonal. Anchor pairs that do not increase
    strictly on both sides (a skipped state puts two key points on one sample) are dropped;
    the first and last samples are always anchors.

    Parameters
    ----------
    query : array, shape (n, n_dims) or (n,)
    reference : array, shape (m, n_dims) or (m,)
    query_anchors, reference_anchors : array of int, shape (n_anchors,)
        Corresponding sample indices, non-decreasing.
    band : float, optional
        Half-width per segment as a fraction of the segment's longer side; None = the whole
        segment.

    Returns
    -------
    Alignment
    """
    a, b = _checked(query, reference)
    n, m = a.shape[0], b.shape[0]
    qa = np.asarray(query_anchors, dtype=np.intp)
    ra = np.asarray(reference_anchors, dtype=np.intp)
    if qa.shape != ra.shape or qa.ndim != 1:
        raise ValueError(f"anchor counts differ: query {qa.shape}, reference {ra.shape}")
    if qa.size and (qa.min() < 0 or qa.max() >= n or ra.min() < 0 or ra.max() >= m):
        raise ValueError("anchors must be sample indices of their sequences")
    q, r = [0], [0]
    for i, j in zip(qa, ra, strict=True):
        if q[-1] < i < n - 1 and r[-1] < j < m - 1:
            q.append(int(i))
            r.append(int(j))
    q.append(n - 1)
    r.append(m - 1)
    lo = np.empty(n, dtype=np.intp)
    hi = np.empty(n, dtype=np.intp)
    for k in range(len(q) - 1):
        # Rows q[k] .. q[k+1]-1 (the last segment also its last row), columns r[k] .. r[k+1].
        end = q[k + 1] + int(k == len(q) - 2)
        window = _band_window(q[k], q[k + 1] + 1, r[k], r[k + 1], band)
        lo[q[k] : end], hi[q[k] : end] = window[:, : end - q[k]]
    # An anchor row matches its anchor column only: entered diagonally from the row before,
    # the path could otherwise step past the anchor to the next column.
    lo[q[1:-1]] = hi[q[1:-1]] = r[1:-1]
    path, cost = _dtw_kernel(a, b, lo, hi)
    return Alignment(path=path, cost=float(cost))


def _checked(query: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b = _checked_one(query), _checked_one(reference)
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"dimension mismatch: query {a.shape[1]}, reference {b.shape[1]}")
    return a, b


def _checked_one(sequence: np.ndarray) -> np.ndarray:
    """The sequence as a contiguous float array, shape (n, n_dims); ValueError when empty or
    not finite."""
    a = _as_2d(sequence)
    if a.shape[0] == 0:
        raise ValueError("DTW needs non-empty sequences")
    if not np.isfinite(a).all():
        # NaN costs compare false: the kernel would return an arbitrary path, not an error.
        raise ValueError("DTW needs finite values (NaN or inf in a sequence)")
    return a


@functools.lru_cache(maxsize=4096)
def _band_window(
    row_start: int, row_end: int, col_start: int, col_end: int, band: float | None
) -> np.ndarray:
    """Column window [lo, hi] per row of rows row_start..row_end-1 (shape (2, n_rows)): a
    Sakoe–Chiba band about the line from (row_start, col_start) to (row_end-1, col_end),
    clipped to [col_start, col_end].

    Cached (callers never write to it): the pairwise DTWs of a set of demonstrations of equal
    lengths ask for the same window every time, and building it cost more than the DTW of two
    30-sample demonstrations (16 of 41 s learning 500 of them)."""
    n, m = row_end - row_start, col_end - col_start + 1
    slope = (m - 1) / (n - 1) if n > 1 else 0.0
    if band is None:
        width = max(n, m)
    else:
        # Wide enough that neighbouring rows' windows connect, whatever the length ratio.
        width = max(
            int(np.ceil(band * max(n, m))),
            int(np.ceil(max(n, m) / min(n, m))) + 1,
            int(np.ceil(slope)) + 1,
        )
    centre = np.arange(n) * slope
    lo = np.clip(np.floor(centre - width), 0, m - 1).astype(np.intp) + col_start
    hi = np.clip(np.ceil(centre + width), 0, m - 1).astype(np.intp) + col_start
    if n == 1:
        lo[:], hi[:] = col_start, col_end
    return np.stack([lo, hi])


def _as_2d(x: np.ndarray) -> np.ndarray:
    x = np.ascontiguousarray(x, dtype=float)
    return x[:, None] if x.ndim == 1 else x


@numba.njit(cache=True, nogil=True)
def _dtw_kernel(a, b, lo, hi):  # pragma: no cover - compiled
    n, m = a.shape[0], b.shape[0]
    acc = np.full((n, m), np.inf)
    for i in range(n):
        for j in range(lo[i], hi[i] + 1):
            d = 0.0
            for k in range(a.shape[1]):
                diff = a[i, k] - b[j, k]
                d += diff * diff
            d = np.sqrt(d)
            if i == 0 and j == 0:
                acc[i, j] = d
                continue
            best = np.inf
            if i > 0 and acc[i - 1, j] < best:
                best = acc[i - 1, j]
            if j > 0 and acc[i, j - 1] < best:
                best = acc[i, j - 1]
            if i > 0 and j > 0 and acc[i - 1, j - 1] < best:
                best = acc[i - 1, j - 1]
            acc[i, j] = d + best
    # Trace back from the end, preferring the diagonal on ties.
    path = np.empty((n + m, 2), dtype=np.intp)
    i, j = n - 1, m - 1
    count = 0
    while True:
        path[count, 0] = i
        path[count, 1] = j
        count += 1
        if i == 0 and j == 0:
            break
        if i == 0:
            j -= 1
        elif j == 0:
            i -= 1
        else:
            diag = acc[i - 1, j - 1]
            up = acc[i - 1, j]
            left = acc[i, j - 1]
            if diag <= up and diag <= left:
                i -= 1
                j -= 1
            elif up <= left:
                i -= 1
            else:
                j -= 1
    return path[:count][::-1].copy(), acc[n - 1, m - 1]


def aligned_rms(query: np.ndarray, reference: np.ndarray, *, band: float | None = 0.2) -> float:
    """Root-mean-square distance between two paths after aligning them by DTW.

    The mean runs over the matched pairs of the DTW path, so every sample of both sequences
    counts; it measures the shape difference, not timing.

    Parameters
    ----------
    query, reference : array, shape (n, n_dims) and (m, n_dims)
    band : float, optional

    Returns
    -------
    float
        In the units of the inputs.
    """
    a, b = _as_2d(query), _as_2d(reference)
    path = dtw(a, b, band=band).path
    difference = a[path[:, 0]] - b[path[:, 1]]
    return float(np.sqrt(np.mean(np.sum(difference * difference, axis=1))))


def smooth_warp(index: np.ndarray, n_reference: int, sigma: float) -> np.ndarray:
    """A smooth, strictly increasing version of a DTW warp, ends pinned to the ends.

    DTW's warp is a staircase: runs of query samples matched to one reference sample and jumps
    over several. Samples placed on the reference time line through it bunch up and skip, and
    the times of neighbouring pooled points jitter by a sample or more — at the tool's cruising
    speed that is millimetres. A Gaussian of a non-decreasing sequence is non-decreasing, so the
    smoothing keeps the warp monotone; a 0.1 % share of the straight line makes it strictly
    increasing (invertible), and an affine map puts its ends back on 0 and ``n_reference - 1``.

    Parameters
    ----------
    index : array, shape (n_query,)
        Reference index per query sample, non-decreasing (``Alignment.reference_index``).
    n_reference : int
    sigma : float
        Gaussian standard deviation in query samples (0 = only the strictness and the ends).

    Returns
    -------
    array, shape (n_query,)
        Strictly increasing, from 0 to ``n_reference - 1``.
    """
    index = np.asarray(index, dtype=float)
    if index.shape[0] < 2:
        return np.zeros_like(index)
    smooth = smooth_increments(index, sigma) if sigma > 0 else index.copy()
    span = smooth[-1] - smooth[0]
    unit = (smooth - smooth[0]) / span if span > 0 else np.zeros_like(smooth)
    line = np.linspace(0.0, 1.0, index.shape[0])
    return ((1.0 - _STRICTNESS) * unit + _STRICTNESS * line) * (n_reference - 1)


_STRICTNESS = 1e-3


def smooth_increments(values: np.ndarray, sigma: float, axis: int = -1) -> np.ndarray:
    """A Gaussian smoothing of a sequence's steps, accumulated from its first value.

    Smoothing the values themselves with edge padding (``mode="nearest"``) bends a steady
    ramp flat at both ends: on a time line it halved the time steps over the first and last
    ~3σ samples, so a generalized trajectory ran out of its rest at the start three times as
    fast as the demos (jerk p99 7× the intended path's on the peening demos). Smoothing the
    steps keeps a ramp a ramp, and non-negative steps stay non-negative (monotone stays
    monotone). The steps are padded by reflection: a DTW staircase's steps are mostly 0 with
    a jump now and then, and edge padding would repeat whichever of the two comes last.

    Parameters
    ----------
    values : array, shape (..., n, ...)
    sigma : float
        Gaussian standard deviation in samples, > 0.
    axis : int

    Returns
    -------
    array, the shape of ``values``
    """
    values = np.moveaxis(np.asarray(values, dtype=float), axis, -1)
    steps = gaussian_filter1d(np.diff(values, axis=-1), sigma, axis=-1, mode="reflect")
    smooth = values[..., :1] + np.concatenate(
        [np.zeros((*values.shape[:-1], 1)), np.cumsum(steps, axis=-1)], axis=-1
    )
    return np.moveaxis(smooth, -1, axis)
