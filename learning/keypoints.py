"""Initial key points and labels ``S_init`` (paper section 4).

1. LBG-cluster the normalized [x, y, z, vx, vy, vz] samples of all demos together.
2. Per demo, debounce the cluster-label sequence: a run shorter than ``min_dwell`` samples is
   given the label of the run before it. Tracker noise makes the label flicker A-B-A-B where the
   path grazes a cluster border; without this each graze would be a burst of spurious events.
   It moves a genuine transition by less than ``min_dwell`` samples.
3. Per demo, the transition events: (label before, label after) at the sample where it changes,
   with its normalized time t / (T - 1).
4. The events common to all demos in the same temporal order: a common subsequence of the N
   event sequences. Exact multi-sequence LCS is NP-hard in N, so it is built progressively: a
   consensus starts as one demo's events and is aligned by an LCS dynamic programme with each
   other demo in turn; only the consensus events matched in that demo survive. Each survivor
   therefore has one matched event in every demo, so the result is a common subsequence of all
   demos by construction, with its embedding in each (no second matching step to get wrong).
   Two events may only match when their normalized times differ by at most ``time_band`` (the
   same border crossed at the other end of the task is not the same event), and among equally
   long alignments the DP prefers closer times. The progression is run from every demo as the
   starting consensus; the longest result wins (ties: the one with closer matched times).
5. Key points = first sample, the common events, last sample; state k lies between key point k
   and k + 1 (states 0..K-2, left to right).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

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


class InitialKeyPoints:
    """Automatic initial key points from LBG clusters of position and velocity.

    Parameters
    ----------
    n_clusters : int
        LBG clusters (paper: 32 painting, 4 peening).
    min_dwell : int
        Debounce: shortest accepted run of one cluster label, in samples.
    time_band : float
        Largest difference of normalized time between two matched events.

    Attributes
    ----------
    quantizer_ : LBGQuantizer
    cluster_labels_ : list of array of int, shape (n_steps,)
        Debounced cluster label per sample, per demo.
    common_tokens_ : array of int, shape (n_common,)
        The common transitions, ``before * n_clusters + after``.
    keypoint_indices_ : list of array of int, shape (n_keypoints,)
        Per demo, the key points' sample indices (first, common events, last).
    labels_ : list of array of int, shape (n_steps,)
        ``S_init`` per demo.
    """

    def __init__(self, n_clusters: int = 32, *, min_dwell: int = 10, time_band: float = 0.15):
        self.n_clusters = n_clusters
        self.min_dwell = min_dwell
        self.time_band = time_band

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
            Normalized [x, y, z, vx, vy, vz] (any dims) per demo, at least 2 demos.
        """
        if len(sequences) < 2:
            raise ValueError("key points need at least 2 demonstrations")
        self.quantizer_ = LBGQuantizer(self.n_clusters).fit(np.concatenate(sequences))
        self.cluster_labels_ = [
            debounce(self.quantizer_.predict(s), self.min_dwell) for s in sequences
        ]
        events = [transition_events(c, self.quantizer_.n_symbols_) for c in self.cluster_labels_]
        members = common_events(events, self.time_band)
        self.common_tokens_ = events[0].tokens[members[0]] if members.shape[1] else np.zeros(0, int)
        self.keypoint_indices_ = [
            np.concatenate([[0], e.samples[m], [len(c) - 1]]).astype(np.intp)
            for e, m, c in zip(events, members, self.cluster_labels_, strict=True)
        ]
        self.labels_ = [
            labels_from_keypoints(k, len(c))
            for k, c in zip(self.keypoint_indices_, self.cluster_labels_, strict=True)
        ]
        return self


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


def common_events(events: Sequence[TransitionEvents], time_band: float) -> np.ndarray:
    """Events common to all sequences in the same order (progressive LCS, see module doc).

    Returns
    -------
    array of int, shape (n_sequences, n_common)
        Row n: indices into ``events[n]`` of the common events, increasing.
    """
    n = len(events)
    best: np.ndarray | None = None
    best_key = (-1, -np.inf)
    for start in range(n):
        order = [start] + [i for i in range(n) if i != start]
        members = np.arange(events[start].tokens.shape[0])[None, :]
        tokens = events[start].tokens
        times = events[start].times
        gain = 0.0
        for step, other in enumerate(order[1:], start=1):
            pairs_a, pairs_b, gain = _align(
                tokens, times, events[other].tokens, events[other].times, time_band
            )
            members = np.vstack([members[:, pairs_a], pairs_b[None, :]])
            tokens = tokens[pairs_a]
            # Consensus time: mean over the members so far.
            times = (times[pairs_a] * step + events[other].times[pairs_b]) / (step + 1)
            if tokens.shape[0] < best_key[0] or tokens.shape[0] == 0:
                break  # cannot beat the best already found (nothing common is the fallback)
        else:
            key = (int(tokens.shape[0]), gain)
            if key > best_key:
                best_key = key
                inverse = np.argsort(order)
                best = members[inverse]
    if best is None:
        best = np.zeros((n, 0), dtype=np.intp)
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
