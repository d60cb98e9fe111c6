"""Initial key points and labels ``S_init`` (paper section 4).

1. LBG-cluster the normalized [x, y, z, vx, vy, vz] samples of all demos together.
2. Per demo, debounce the cluster-label sequence: a run shorter than ``min_dwell`` samples is
   given the label of the run before it. Tracker noise makes the label flicker A-B-A-B where the
   path grazes a cluster border; without this each graze would be a burst of spurious events.
   It moves a genuine transition by less than ``min_dwell`` samples.
3. Per demo, the transition events: (label before, label after) at the sample where it changes,
   with its normalized time t / (T - 1).
4. The events most demos share in the same temporal order. Each demo in turn is the seed: its
   events are aligned with every other demo's by an LCS dynamic programme (two events match
   when their tokens are equal and their normalized times differ by at most ``time_band``;
   among equally long alignments the closer times win). A seed event is kept when it is
   matched in all but at most ``max_missing`` demos (real people skip or blur a transition now
   and then); the seed keeping the most events wins (ties: more matches, then the lower
   index). Within one demo the matched events of the kept ones are in the seed's order, since
   each pairwise alignment is monotone.
5. A kept event a demo lacks is placed there by DTW: the event's sample in every demo that has
   it is carried onto the demo's own time line through the DTW alignment of the two demos'
   features, and the median is taken; placements are kept strictly between their neighbours
   (an event that finds no room is dropped in every demo).
6. Key points = first sample, the events, last sample; state k lies between key point k and
   k + 1 (states 0..K-2, left to right). When no event survives (a motion without reproducible
   cluster transitions), the seed's path is cut at equal fractions of its arc length in the
   features and the cuts are placed in the other demos as in step 5: learning never fails for
   want of transitions.

The number of clusters can be chosen from the data (``n_clusters=None``): each of
``CLUSTER_CANDIDATES`` is tried and the count with the most consensus events per cluster wins
(ties: more events). Every extra cluster adds borders a path can cross; the rule keeps adding
clusters only while the demonstrations agree on the crossings they add at least as often as
before. On the synthetic tasks it picks 4 clusters for peening (the paper's count, 40 events)
and 4 for painting (13 events, against the paper's 32 clusters and 35 events), so the task
presets keep the paper's counts and the rule decides where no count is given.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from skillcell.learning.dtw import Alignment, dtw
from skillcell.learning.quantization import LBGQuantizer


@dataclass(frozen=True, eq=False)
class TransitionEvents:
    """The debounced cluster-label transitions of one demo.

    Attributes
    ----------
    tokens : array of int, shape (n_events,)
        ``before * n_clusters + after``.
    samples : array of int, shape (n_events,)
        Index of the first sample with the new label.
    times : array, shape (n_events,)
        ``samples / (n_steps - 1)``.
    """

    tokens: np.ndarray
    samples: np.ndarray
    times: np.ndarray


CLUSTER_CANDIDATES = (4, 8, 16, 32)


class InitialKeyPoints:
    """Automatic initial key points from LBG clusters of position and velocity.

    Parameters
    ----------
    n_clusters : int or None
        LBG clusters (paper: 32 painting, 4 peening); None chooses among
        ``CLUSTER_CANDIDATES`` the count with the most consensus events per cluster (module
        docstring).
    min_dwell : int
        Debounce: shortest accepted run of one cluster label, in samples.
    time_band : float
        Largest difference of normalized time between two matched events.
    max_missing : int or None
        A consensus event may be missing in at most this many demos (placed there by DTW);
        None: a quarter of the demos, at least one.
    fallback_segments : int
        Segments of equal arc length when no event is shared (module docstring, step 6).
    dtw_band : float or None
        Sakoe–Chiba band of the placement DTW (fraction of the longer demo).

    Attributes
    ----------
    n_clusters_ : int
        The cluster count used.
    quantizer_ : LBGQuantizer
    cluster_labels_ : list of array of int, shape (n_steps,)
        Debounced cluster label per sample, per demo.
    common_tokens_ : array of int, shape (n_common,)
        The consensus transitions, ``before * n_clusters + after`` (empty for the fallback).
    placed_ : array of bool, shape (n_demos, n_common)
        Which events were placed by DTW rather than observed in that demo.
    fallback_ : bool
        Whether the key points are the equal-arc-length fallback.
    keypoint_indices_ : list of array of int, shape (n_keypoints,)
        Per demo, the key points' sample indices (first, events, last), strictly increasing.
    labels_ : list of array of int, shape (n_steps,)
        ``S_init`` per demo.
    """

    def __init__(
        self,
        n_clusters: int | None = 32,
        *,
        min_dwell: int = 10,
        time_band: float = 0.15,
        max_missing: int | None = None,
        fallback_segments: int = 8,
        dtw_band: float | None = 0.2,
    ):
        self.n_clusters = n_clusters
        self.min_dwell = min_dwell
        self.time_band = time_band
        self.max_missing = max_missing
        self.fallback_segments = fallback_segments
        self.dtw_band = dtw_band

    @property
    def n_keypoints(self) -> int:
        return int(self.keypoint_indices_[0].shape[0])

    @property
    def n_states(self) -> int:
        return self.n_keypoints - 1

    def fit(self, sequences: Sequence[np.ndarray]) -> InitialKeyPoints:
        """Find the key points.

        Parameters
        ----------
        sequences : list of array, shape (n_steps, n_dims)
            Normalized [x, y, z, vx, vy, vz] (any dims) per demo, at least 2 demos, each at
            least 3 samples.
        """
        if len(sequences) < 2:
            raise ValueError("key points need at least 2 demonstrations")
        if min(len(s) for s in sequences) < 3:
            raise ValueError("key points need at least 3 samples per demonstration")
        n = len(sequences)
        max_missing = max(1, n // 4) if self.max_missing is None else int(self.max_missing)
        stacked = np.concatenate(sequences)
        candidates = CLUSTER_CANDIDATES if self.n_clusters is None else (int(self.n_clusters),)
        best = None
        for k in candidates:
            quantizer = LBGQuantizer(k).fit(stacked)
            labels = [debounce(quantizer.predict(s), self.min_dwell) for s in sequences]
            events = [transition_events(c, quantizer.n_symbols_) for c in labels]
            members = common_events(events, self.time_band, max_missing)
            score = (members.shape[1] / quantizer.n_symbols_, members.shape[1])
            if best is None or score > best[0]:
                best = (score, k, quantizer, labels, members, events)
        _, k, self.quantizer_, self.cluster_labels_, members, events = best
        self.n_clusters_ = k
        present = members >= 0
        samples = np.where(present, _take(events, members, "samples"), -1)
        self.fallback_ = members.shape[1] == 0
        if self.fallback_:
            seed = int(np.argsort([len(s) for s in sequences])[n // 2])
            samples = np.full((n, self.fallback_segments - 1), -1)
            samples[seed] = _arc_length_cuts(sequences[seed], self.fallback_segments)
            present = samples >= 0
            self.common_tokens_ = np.zeros(0, dtype=np.int64)
        else:
            seed = int(np.argmax(present.all(axis=0).sum() * 0 + present.sum(axis=1)))
            first = np.flatnonzero(members[:, 0] >= 0)[0]
            self.common_tokens_ = events[first].tokens[members[first]]
        samples, keep = place_missing(sequences, samples, self.dtw_band)
        self.common_tokens_ = (
            self.common_tokens_[keep] if not self.fallback_ else self.common_tokens_
        )
        self.placed_ = ~present[:, keep]
        self.keypoint_indices_ = [
            np.concatenate([[0], row, [len(c) - 1]]).astype(np.intp)
            for row, c in zip(samples, self.cluster_labels_, strict=True)
        ]
        self.labels_ = [
            labels_from_keypoints(kp, len(c))
            for kp, c in zip(self.keypoint_indices_, self.cluster_labels_, strict=True)
        ]
        return self


def _take(events: Sequence[TransitionEvents], members: np.ndarray, what: str) -> np.ndarray:
    """``getattr(events[n], what)[members[n, c]]``, 0 where ``members`` is -1."""
    out = np.zeros(members.shape, dtype=np.int64)
    for n, (e, row) in enumerate(zip(events, members, strict=True)):
        ok = row >= 0
        out[n, ok] = getattr(e, what)[row[ok]]
    return out


def _arc_length_cuts(features: np.ndarray, n_segments: int) -> np.ndarray:
    """Sample indices cutting a path into ``n_segments`` of equal arc length (in features)."""
    steps = np.linalg.norm(np.diff(features, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(steps)])
    if arc[-1] <= 0:
        arc = np.arange(features.shape[0], dtype=float)
    targets = arc[-1] * np.arange(1, n_segments) / n_segments
    cuts = np.searchsorted(arc, targets).astype(np.int64)
    return np.clip(cuts, 1, features.shape[0] - 2)


def place_missing(
    sequences: Sequence[np.ndarray], samples: np.ndarray, band: float | None = 0.2
) -> tuple[np.ndarray, np.ndarray]:
    """Place the events a demo lacks by DTW to the demos that have them (module doc, step 5).

    Parameters
    ----------
    sequences : list of array, shape (n_steps, n_dims)
    samples : int array, shape (n_demos, n_events)
        Each event's sample per demo, -1 where missing; every event present in one demo at
        least, the present ones increasing along each row.
    band : float or None
        Sakoe–Chiba band of the DTW.

    Returns
    -------
    samples : int array, shape (n_demos, n_kept)
        Strictly increasing per row, within ``1 .. n_steps - 1``.
    keep : bool array, shape (n_events,)
        The events kept (an event that finds no room between its neighbours in some demo is
        dropped everywhere).
    """
    samples = np.array(samples, dtype=np.int64)
    n_demos, n_events = samples.shape
    present = samples >= 0
    warps: dict[tuple[int, int], np.ndarray] = {}
    placed = samples.astype(float)
    for n in range(n_demos):
        for c in np.flatnonzero(~present[n]):
            estimates = []
            for m in np.flatnonzero(present[:, c]):
                if (n, m) not in warps:
                    path = dtw(sequences[m], sequences[n], band=band).path
                    warps[n, m] = Alignment(path, 0.0).reference_index(len(sequences[m]))
                estimates.append(warps[n, m][samples[m, c]])
            placed[n, c] = np.median(estimates)
    keep = np.ones(n_events, dtype=bool)
    while True:
        out = np.zeros((n_demos, int(keep.sum())), dtype=np.int64)
        conflict = -1
        for n in range(n_demos):
            row, fixed = placed[n, keep], present[n, keep]
            ok, values = _fit_between(row, fixed, len(sequences[n]))
            if not ok:
                conflict = int(np.flatnonzero(keep)[values])
                break
            out[n] = values
        if conflict < 0:
            return out, keep
        keep[conflict] = False


def _fit_between(row: np.ndarray, fixed: np.ndarray, n_steps: int) -> tuple[bool, object]:
    """Round the placed values of one demo and fit each run of them strictly between the
    observed (``fixed``) events around it, keeping their order; observed events stay.

    Returns (True, values) or (False, index of a placed event that finds no room).
    """
    values = np.rint(row).astype(np.int64)
    c = 0
    n = values.shape[0]
    while c < n:
        if fixed[c]:
            c += 1
            continue
        end = c
        while end < n and not fixed[end]:
            end += 1
        low = values[c - 1] if c > 0 else 0
        high = values[end] if end < n else n_steps - 1
        run = np.sort(values[c:end])
        r = run.shape[0]
        if high - low - 1 < r:
            return False, c
        run = np.clip(run, low + 1 + np.arange(r), high - r + np.arange(r))
        values[c:end] = np.maximum.accumulate(run - np.arange(r)) + np.arange(r)
        c = end
    return True, values


def debounce(labels: np.ndarray, min_dwell: int) -> np.ndarray:
    """Give every run shorter than ``min_dwell`` the label of the accepted run before it.

    Parameters
    ----------
    labels : array of int, shape (n_steps,)
    min_dwell : int

    Returns
    -------
    array of int, shape (n_steps,)
    """
    labels = np.asarray(labels)
    if labels.shape[0] == 0 or min_dwell <= 1:
        return labels.copy()
    starts = np.flatnonzero(np.diff(labels)) + 1
    bounds = np.concatenate([[0], starts, [labels.shape[0]]])
    out = labels.copy()
    accepted = labels[0]
    for begin, end in itertools.pairwise(bounds[1:]):
        if end - begin < min_dwell:
            out[begin:end] = accepted
        else:
            accepted = labels[begin]
    return out


def transition_events(labels: np.ndarray, n_clusters: int) -> TransitionEvents:
    """Label changes of one sequence, see :class:`TransitionEvents`."""
    samples = np.flatnonzero(np.diff(labels)) + 1
    tokens = labels[samples - 1].astype(np.int64) * n_clusters + labels[samples]
    times = samples / max(labels.shape[0] - 1, 1)
    return TransitionEvents(tokens=tokens, samples=samples, times=times)


def common_events(
    events: Sequence[TransitionEvents], time_band: float, max_missing: int = 0
) -> np.ndarray:
    """Events shared in the same order by all but at most ``max_missing`` sequences (see the
    module docstring, step 4).

    Returns
    -------
    array of int, shape (n_sequences, n_common)
        Row n: indices into ``events[n]`` of the consensus events, increasing, -1 where
        sequence n lacks the event.
    """
    n = len(events)
    best = np.zeros((n, 0), dtype=np.intp)
    best_key = (0, 0)
    for seed in range(n):
        count = events[seed].tokens.shape[0]
        matched = np.full((n, count), -1, dtype=np.intp)
        matched[seed] = np.arange(count)
        for other in range(n):
            if other == seed:
                continue
            pairs_a, pairs_b, _ = _align(
                events[seed].tokens,
                events[seed].times,
                events[other].tokens,
                events[other].times,
                time_band,
            )
            matched[other, pairs_a] = pairs_b
        support = (matched >= 0).sum(axis=0)
        kept = matched[:, support >= n - max_missing]
        key = (kept.shape[1], int((kept >= 0).sum()))
        if key > best_key:
            best_key, best = key, kept
    return best


@numba.njit(cache=True, nogil=True)
def _align(tok_a, time_a, tok_b, time_b, band):  # pragma: no cover - compiled
    """LCS of two event sequences; a match needs equal tokens and |Δtime| <= band.

    Each match gains 1 plus up to 1e-3 for closeness in time, so the longest alignment wins
    and the time-closest one among the longest.
    """
    na, nb = tok_a.shape[0], tok_b.shape[0]
    score = np.zeros((na + 1, nb + 1))
    move = np.zeros((na + 1, nb + 1), dtype=np.int8)  # 0 up, 1 left, 2 diagonal match
    for i in range(1, na + 1):
        for j in range(1, nb + 1):
            best = score[i - 1, j]
            m = 0
            if score[i, j - 1] > best:
                best = score[i, j - 1]
                m = 1
            if tok_a[i - 1] == tok_b[j - 1]:
                gap = abs(time_a[i - 1] - time_b[j - 1])
                if gap <= band:
                    candidate = score[i - 1, j - 1] + 1.0 + 1e-3 * (1.0 - gap / band)
                    if candidate > best:
                        best = candidate
                        m = 2
            score[i, j] = best
            move[i, j] = m
    pairs_a = np.empty(min(na, nb), dtype=np.intp)
    pairs_b = np.empty(min(na, nb), dtype=np.intp)
    count = 0
    i, j = na, nb
    while i > 0 and j > 0:
        m = move[i, j]
        if m == 2:
            pairs_a[count] = i - 1
            pairs_b[count] = j - 1
            count += 1
            i -= 1
            j -= 1
        elif m == 1:
            j -= 1
        else:
            i -= 1
    return pairs_a[:count][::-1].copy(), pairs_b[:count][::-1].copy(), score[na, nb]


def labels_from_keypoints(keypoints: np.ndarray, n_steps: int) -> np.ndarray:
    """State per sample: k for keypoints[k] <= t < keypoints[k+1], the last sample in K-2.

    Parameters
    ----------
    keypoints : array of int, shape (n_keypoints,)
        Non-decreasing sample indices, first 0 and last n_steps - 1.
    n_steps : int

    Returns
    -------
    array of int, shape (n_steps,)
    """
    inner = np.asarray(keypoints)[1:-1]
    return np.searchsorted(inner, np.arange(n_steps), side="right").astype(np.intp)


def keypoints_from_labels(labels: np.ndarray, n_states: int) -> np.ndarray:
    """Key points of a state sequence: where each state k = 1..n_states-1 is first reached.

    A skipped state puts two key points on the same sample; a state never reached puts its key
    point on the last sample. Works for any labels (it follows the running maximum state).

    Parameters
    ----------
    labels : array of int, shape (n_steps,)
    n_states : int

    Returns
    -------
    array of int, shape (n_states + 1,)
        First 0, last n_steps - 1, non-decreasing.
    """
    labels = np.asarray(labels)
    n_steps = labels.shape[0]
    reached = np.maximum.accumulate(labels)
    inner = np.searchsorted(reached, np.arange(1, n_states), side="left")
    return np.concatenate([[0], np.minimum(inner, n_steps - 1), [n_steps - 1]]).astype(np.intp)
