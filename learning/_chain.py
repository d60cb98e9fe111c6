"""Input validation, batching and topology bookkeeping shared by the CRF and the HMM.

Sequences are validated once and concatenated into one batch (``ChainData``) so the compiled
kernels walk all of them in one call; leave-one-out folds select sequences by index instead of
copying arrays.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from skillcell.learning._kernels import ChainFlags


@dataclass(frozen=True)
class Topology:
    """Which state moves are allowed, and how they map to the successor axis of the weights.

    Left-right (``banded``): successor ``k`` of state ``i`` is ``i + k``, ``k = 0 .. max_jump``;
    the chain starts in state 0 and, with ``force_end``, ends in the last state.
    Full: successor ``k`` is state ``k``; no start or end constraint.
    """

    n_states: int
    banded: bool
    max_jump: int
    force_start: bool
    force_end: bool

    @classmethod
    def create(cls, n_states: int, topology: str, max_jump: int, force_end: bool) -> Topology:
        if int(n_states) != n_states or n_states < 1:
            raise ValueError(f"n_states must be a positive integer, got {n_states!r}")
        if topology == "left-right":
            if int(max_jump) != max_jump or max_jump < 1:
                raise ValueError(f"max_jump must be an integer >= 1, got {max_jump!r}")
            return cls(int(n_states), True, int(max_jump), True, bool(force_end))
        if topology == "full":
            return cls(int(n_states), False, int(n_states) - 1, False, False)
        raise ValueError(f"topology must be 'left-right' or 'full', got {topology!r}")

    @property
    def flags(self) -> ChainFlags:
        """The topology as the compiled kernels take it."""
        return ChainFlags(self.banded, self.force_start, self.force_end)

    @property
    def n_succ(self) -> int:
        return self.max_jump + 1 if self.banded else self.n_states

    def successor_index(self, prev: np.ndarray, nxt: np.ndarray) -> np.ndarray:
        return nxt - prev if self.banded else nxt

    def valid_mask(self) -> np.ndarray:
        """Boolean (n_states, n_succ): which successor slots are real states."""
        if not self.banded:
            return np.ones((self.n_states, self.n_states), dtype=bool)
        i = np.arange(self.n_states)[:, None]
        k = np.arange(self.n_succ)[None, :]
        return i + k < self.n_states

    def masked(self, band: np.ndarray) -> np.ndarray:
        """``band`` with ``-inf`` in slots past the last state."""
        return np.where(self.valid_mask(), band, -np.inf)

    def to_square(self, band: np.ndarray) -> np.ndarray:
        """(n_states, n_succ) successor weights → (n_states, n_states), ``-inf`` if forbidden."""
        if not self.banded:
            return band.copy()
        square = np.full((self.n_states, self.n_states), -np.inf)
        rows, ks = np.nonzero(self.valid_mask())
        square[rows, rows + ks] = band[rows, ks]
        return square

    def from_square(self, square: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_square` (forbidden entries are dropped)."""
        if not self.banded:
            return square.copy()
        band = np.full((self.n_states, self.n_succ), -np.inf)
        rows, ks = np.nonzero(self.valid_mask())
        band[rows, ks] = square[rows, rows + ks]
        return band

    def min_length(self) -> int:
        """Shortest sequence that has an admissible path."""
        if self.banded and self.force_end:
            return 1 + -(-(self.n_states - 1) // self.max_jump)
        return 1

    def check_lengths(self, data: ChainData) -> None:
        need = self.min_length()
        lengths = np.diff(data.starts)
        if lengths.min() < need:
            n = int(np.argmin(lengths))
            raise ValueError(
                f"sequence {n} has {lengths[n]} steps; a left-right chain of {self.n_states} "
                f"states with jumps of at most {self.max_jump} needs at least {need} to reach "
                "the last state"
            )


@dataclass(frozen=True)
class ChainData:
    """A validated batch of sequences, concatenated.

    Attributes
    ----------
    symbols : int32 array, shape (n_total, n_features)
        Row of each step's symbol in the stacked per-feature table (feature offsets added).
    continuous : array, shape (n_total, n_continuous)
    starts : int64 array, shape (n_sequences + 1,)
    n_symbols : tuple of int
        Symbols per feature.
    labels : int64 array, shape (n_total,) or None
    """

    symbols: np.ndarray
    continuous: np.ndarray
    starts: np.ndarray
    n_symbols: tuple[int, ...]
    labels: np.ndarray | None = None

    @property
    def n_sequences(self) -> int:
        return len(self.starts) - 1

    @property
    def n_total(self) -> int:
        return int(self.starts[-1])

    @property
    def n_rows(self) -> int:
        return int(sum(self.n_symbols))

    @property
    def n_continuous(self) -> int:
        return int(self.continuous.shape[1])

    @property
    def lengths(self) -> np.ndarray:
        return np.diff(self.starts)

    def split(self, rows: np.ndarray) -> list[np.ndarray]:
        """Cut a per-step array (n_total, ...) back into per-sequence arrays."""
        return np.split(rows, self.starts[1:-1])

    def select(self, seq_ids: Sequence[int]) -> ChainData:
        """A batch of only the given sequences (copied), in the given order."""
        pieces = [slice(self.starts[n], self.starts[n + 1]) for n in seq_ids]
        lengths = [p.stop - p.start for p in pieces]
        return ChainData(
            symbols=np.ascontiguousarray(np.concatenate([self.symbols[p] for p in pieces])),
            continuous=np.ascontiguousarray(np.concatenate([self.continuous[p] for p in pieces])),
            starts=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
            n_symbols=self.n_symbols,
            labels=None
            if self.labels is None
            else np.concatenate([self.labels[p] for p in pieces]),
        )

    def with_labels(self, labels: np.ndarray) -> ChainData:
        return replace(self, labels=labels)


def feature_bounds(n_symbols: Sequence[int]) -> list[tuple[int, int]]:
    """Row range of each feature's block in the stacked per-feature tables."""
    return list(itertools.pairwise(np.cumsum([0, *n_symbols]).tolist()))


def _as_list(name: str, values: object) -> list:
    if isinstance(values, np.ndarray) and values.dtype != object:
        raise ValueError(f"{name} must be a list of arrays (one per sequence), got one array")
    try:
        items = list(values)  # type: ignore[call-overload]
    except TypeError as exc:
        raise ValueError(f"{name} must be a list of arrays, got {type(values).__name__}") from exc
    if not items:
        raise ValueError(f"{name}: need at least one sequence, got an empty list")
    return items


def _integer_array(name: str, value: object, ndim: int) -> np.ndarray:
    array = np.asarray(value)
    if array.ndim != ndim:
        want = "(n_steps, n_features)" if ndim == 2 else "(n_steps,)"
        raise ValueError(f"{name} must have shape {want}, got shape {array.shape}")
    if array.dtype.kind not in "iu":
        raise ValueError(f"{name} must hold integers, got dtype {array.dtype}")
    if array.shape[0] < 1:
        raise ValueError(f"{name} is empty (0 steps)")
    return array


def prepare_chain_data(
    symbols: Sequence[np.ndarray],
    n_symbols: int | Sequence[int],
    *,
    continuous: Sequence[np.ndarray] | None = None,
    n_continuous: int | None = None,
    n_symbols_fitted: tuple[int, ...] | None = None,
) -> ChainData:
    """Validate symbol (and continuous) sequences and concatenate them.

    Raises
    ------
    ValueError
        Empty list, wrong shapes or dtypes, symbol out of range, non-finite continuous values.
    """
    seqs = [
        _integer_array(f"symbols[{n}]", s, 2) for n, s in enumerate(_as_list("symbols", symbols))
    ]
    n_features = seqs[0].shape[1]
    if n_symbols_fitted is not None:
        counts = n_symbols_fitted
    elif np.ndim(n_symbols) == 0:
        counts = (int(n_symbols),) * n_features  # type: ignore[arg-type]
    else:
        counts = tuple(int(c) for c in n_symbols)  # type: ignore[union-attr]
    if not counts or min(counts) < 1:
        raise ValueError(f"n_symbols must be positive, got {n_symbols!r}")
    for n, s in enumerate(seqs):
        if s.shape[1] != len(counts):
            raise ValueError(
                f"symbols[{n}] has {s.shape[1]} features, expected {len(counts)} "
                f"(n_symbols={list(counts)})"
            )
        low, high = s.min(axis=0), s.max(axis=0)
        for f, (lo, hi, c) in enumerate(zip(low, high, counts, strict=True)):
            if lo < 0 or hi >= c:
                bad = int(np.argmax((s[:, f] < 0) | (s[:, f] >= c)))
                raise ValueError(
                    f"symbols[{n}][{bad}, {f}] = {s[bad, f]} is out of range: feature {f} "
                    f"has {c} symbols (0..{c - 1})"
                )
    offsets = np.cumsum([0, *counts[:-1]]).astype(np.int32)
    stacked = np.ascontiguousarray(np.concatenate(seqs).astype(np.int32) + offsets)
    starts = np.concatenate([[0], np.cumsum([len(s) for s in seqs])]).astype(np.int64)

    if continuous is None:
        cont = np.zeros((len(stacked), 0))
    else:
        items = _as_list("continuous", continuous)
        if len(items) != len(seqs):
            raise ValueError(f"continuous has {len(items)} sequences but symbols has {len(seqs)}")
        arrays = []
        for n, (c, s) in enumerate(zip(items, seqs, strict=True)):
            array = np.asarray(c, dtype=float)
            if array.ndim != 2 or array.shape[0] != s.shape[0]:
                raise ValueError(
                    f"continuous[{n}] must have shape ({s.shape[0]}, n_continuous), "
                    f"got {array.shape}"
                )
            if not np.isfinite(array).all():
                raise ValueError(f"continuous[{n}] has non-finite values")
            arrays.append(array)
        widths = {a.shape[1] for a in arrays}
        if len(widths) != 1 or 0 in widths:
            raise ValueError(f"continuous arrays need one common, non-zero width, got {widths}")
        if n_continuous is not None and widths != {n_continuous}:
            raise ValueError(f"continuous arrays must have {n_continuous} columns, got {widths}")
        cont = np.ascontiguousarray(np.concatenate(arrays))
    return ChainData(stacked, cont, starts, tuple(counts))


def check_labels(labels: Sequence[np.ndarray], data: ChainData, topo: Topology) -> np.ndarray:
    """Validate label sequences against the data and the topology; return them concatenated."""
    items = _as_list("labels", labels)
    if len(items) != data.n_sequences:
        raise ValueError(f"labels has {len(items)} sequences but symbols has {data.n_sequences}")
    out = []
    for n, (lab, length) in enumerate(zip(items, data.lengths, strict=True)):
        y = _integer_array(f"labels[{n}]", lab, 1)
        if y.shape[0] != length:
            raise ValueError(f"labels[{n}] has {y.shape[0]} steps, symbols[{n}] has {length}")
        bad = (y < 0) | (y >= topo.n_states)
        if bad.any():
            t = int(np.argmax(bad))
            raise ValueError(f"labels[{n}][{t}] = {y[t]} is out of range 0..{topo.n_states - 1}")
        if topo.banded:
            if y[0] != 0:
                raise ValueError(f"labels[{n}] must start in state 0 (left-right), got {y[0]}")
            if topo.force_end and y[-1] != topo.n_states - 1:
                raise ValueError(
                    f"labels[{n}] must end in the last state {topo.n_states - 1} "
                    f"(left-right, force_end=True), got {y[-1]}"
                )
            step = np.diff(y)
            wrong = (step < 0) | (step > topo.max_jump)
            if wrong.any():
                t = int(np.argmax(wrong)) + 1
                raise ValueError(
                    f"labels[{n}] moves from state {y[t - 1]} to {y[t]} at step {t}; the "
                    f"left-right topology allows only 0..{topo.max_jump} steps forward"
                )
        out.append(y.astype(np.int64))
    return np.concatenate(out)


def split_balanced(seq_ids: np.ndarray, lengths: np.ndarray, n_groups: int) -> list[np.ndarray]:
    """Partition sequences into at most ``n_groups`` groups of similar total length."""
    n_groups = max(1, min(int(n_groups), len(seq_ids)))
    loads = np.zeros(n_groups)
    members: list[list[int]] = [[] for _ in range(n_groups)]
    for idx in np.argsort(-lengths, kind="stable"):
        g = int(np.argmin(loads))
        loads[g] += lengths[idx]
        members[g].append(int(seq_ids[idx]))
    return [np.array(sorted(m), dtype=np.int64) for m in members if m]
