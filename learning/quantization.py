"""Vector quantization by the Linde–Buzo–Gray splitting algorithm.

LBG grows a codebook from the data mean by splitting every centroid in two (±ε along the
cluster's spread) and refining with Lloyd (k-means) iterations, until the requested size is
reached. When the requested size is not a power of two the last round splits only the clusters
with the largest distortion. No random initialization: the result is a function of the data.
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np


class LBGQuantizer:
    """Linde–Buzo–Gray codebook.

    Parameters
    ----------
    n_symbols : int
        Codebook size requested.
    epsilon : float
        Split offset, as a fraction of the cluster's per-dimension standard deviation.
    max_iter : int
        Lloyd iterations per splitting round.
    tol : float
        Lloyd stops when the relative decrease of the mean distortion is below ``tol``.

    Attributes
    ----------
    cluster_centers_ : array, shape (n_symbols_, n_dims)
        For 1-D data sorted ascending, so symbols are ordered like the values.
    n_symbols_ : int
        Codebook size reached: smaller than requested only when the data has fewer distinct
        points than symbols.
    distortion_ : float
        Mean squared distance of the data to its nearest centroid.
    """

    def __init__(
        self, n_symbols: int, *, epsilon: float = 0.01, max_iter: int = 50, tol: float = 1e-4
    ) -> None:
        if int(n_symbols) < 1:
            raise ValueError(f"n_symbols must be at least 1, got {n_symbols}")
        self.n_symbols = int(n_symbols)
        self.epsilon = epsilon
        self.max_iter = max_iter
        self.tol = tol

    def fit(self, X: np.ndarray) -> LBGQuantizer:
        """Build the codebook.

        Parameters
        ----------
        X : array, shape (n_samples,) or (n_samples, n_dims)
        """
        data = _as_2d(X)
        if data.shape[0] == 0:
            raise ValueError("cannot quantize an empty array")
        if not np.isfinite(data).all():
            raise ValueError("data to quantize contains NaN or infinity")
        centers = data.mean(axis=0, keepdims=True)
        labels = np.zeros(data.shape[0], dtype=np.intp)
        # Spreads below this are rounding noise of identical points, not something to split.
        resolution = 1e-9 * max(float(data.std(axis=0).max()), 1e-300)
        while centers.shape[0] < self.n_symbols:
            spread, distortion = _cluster_spread(data, labels, centers.shape[0])
            splittable = np.flatnonzero(spread.max(axis=1) > resolution)
            if splittable.size == 0:
                break  # every cluster is a single distinct point
            n_split = min(self.n_symbols - centers.shape[0], splittable.size)
            chosen = splittable[np.argsort(-distortion[splittable], kind="stable")[:n_split]]
            offset = self.epsilon * spread[chosen]
            centers = np.concatenate([centers, centers[chosen] + offset])
            centers[chosen] -= offset
            centers, labels = self._lloyd(data, centers)
        if data.shape[1] == 1:
            order = np.argsort(centers[:, 0], kind="stable")
            centers = centers[order]
            labels = np.argsort(order)[labels]
        self.cluster_centers_ = centers
        self.n_symbols_ = int(centers.shape[0])
        self.distortion_ = float(np.mean(np.sum((data - centers[labels]) ** 2, axis=1)))
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Index of the nearest centroid, array of int, shape (n_samples,)."""
        return _nearest(_as_2d(X), self.cluster_centers_)

    def fit_predict(self, X: np.ndarray) -> np.ndarray:
        return self.fit(X).predict(X)

    def _lloyd(self, data: np.ndarray, centers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        previous = np.inf
        labels, sums, counts, distortion = _assign(data, centers)
        for _ in range(self.max_iter):
            centers = _recenter(data, labels, centers, sums, counts)
            labels, sums, counts, distortion = _assign(data, centers)
            if previous - distortion <= self.tol * max(distortion, 1e-300):
                break
            previous = distortion
        return centers, labels


class FeatureQuantizer:
    """One :class:`LBGQuantizer` per feature column, fitted on all sequences concatenated.

    Parameters
    ----------
    n_symbols : int
        Symbols per feature.

    Attributes
    ----------
    quantizers_ : list of LBGQuantizer
    n_symbols_ : list of int
        Symbols reached per feature (the CRF's per-feature symbol counts).
    """

    def __init__(self, n_symbols: int, **lbg_options: float) -> None:
        self.n_symbols = n_symbols
        self.lbg_options = lbg_options

    def fit(self, sequences: Sequence[np.ndarray]) -> FeatureQuantizer:
        """Fit on sequences of shape (n_steps, n_features)."""
        stacked = np.concatenate([_as_2d(s) for s in sequences])
        self.quantizers_ = [
            LBGQuantizer(self.n_symbols, **self.lbg_options).fit(stacked[:, f])
            for f in range(stacked.shape[1])
        ]
        self.n_symbols_ = [q.n_symbols_ for q in self.quantizers_]
        return self

    def transform(self, sequences: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Symbols per sample and feature, list of int arrays shape (n_steps, n_features)."""
        out = []
        for s in sequences:
            s = _as_2d(s)
            out.append(
                np.column_stack([q.predict(s[:, f]) for f, q in enumerate(self.quantizers_)])
            )
        return out

    def fit_transform(self, sequences: Sequence[np.ndarray]) -> list[np.ndarray]:
        return self.fit(sequences).transform(sequences)


def _as_2d(X: np.ndarray) -> np.ndarray:
    data = np.asarray(X, dtype=float)
    if data.ndim == 1:
        return data[:, None]
    if data.ndim != 2:
        raise ValueError(f"expected a 1-D or 2-D array, got shape {data.shape}")
    return data


def _nearest(data: np.ndarray, centers: np.ndarray) -> np.ndarray:
    return _assign(np.ascontiguousarray(data), np.ascontiguousarray(centers))[0]


def _recenter(
    data: np.ndarray,
    labels: np.ndarray,
    centers: np.ndarray,
    sums: np.ndarray,
    counts: np.ndarray,
) -> np.ndarray:
    new = centers.copy()
    filled = counts > 0
    new[filled] = sums[filled] / counts[filled, None]
    empty = np.flatnonzero(~filled)
    if empty.size:
        # An empty cell takes over the point worst served by the current codebook.
        errors = np.sum((data - new[labels]) ** 2, axis=1)
        for index, point in zip(empty, np.argsort(-errors, kind="stable"), strict=False):
            new[index] = data[point]
    return new


@numba.njit(cache=True, nogil=True)
def _assign(data, centers):  # pragma: no cover - compiled
    """Nearest centroid of every point, with the per-cluster sums and counts, in one pass.

    Compiled: numpy would materialize the (n_samples, n_symbols) distance matrix every Lloyd
    iteration, which made LBG the slowest step of the data preparation.
    """
    n, d = data.shape
    k = centers.shape[0]
    labels = np.empty(n, dtype=np.intp)
    sums = np.zeros((k, d))
    counts = np.zeros(k)
    total = 0.0
    for i in range(n):
        best = np.inf
        arg = 0
        for c in range(k):
            dist = 0.0
            for j in range(d):
                diff = data[i, j] - centers[c, j]
                dist += diff * diff
            if dist < best:
                best = dist
                arg = c
        labels[i] = arg
        counts[arg] += 1.0
        for j in range(d):
            sums[arg, j] += data[i, j]
        total += best
    return labels, sums, counts, total / n


def _cluster_spread(data: np.ndarray, labels: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-cluster standard deviation per dimension (k, n_dims) and total distortion (k,)."""
    counts = np.maximum(np.bincount(labels, minlength=k), 1).astype(float)
    sums = _cluster_sums(data, labels, k)
    squares = _cluster_sums(data * data, labels, k)
    mean = sums / counts[:, None]
    var = np.maximum(squares / counts[:, None] - mean * mean, 0.0)
    return np.sqrt(var), var.sum(axis=1) * counts


def _cluster_sums(data: np.ndarray, labels: np.ndarray, k: int) -> np.ndarray:
    return np.column_stack(
        [np.bincount(labels, weights=data[:, d], minlength=k) for d in range(data.shape[1])]
    )
