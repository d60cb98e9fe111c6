"""What the CRF and the HMM share: a chain of log-potentials over a topology.

:class:`~skillcell.learning.crf.LinearChainCRF` and
:class:`~skillcell.learning.hmm.MultidimensionalHMM` are the same chain to the compiled kernels
(``learning._kernels``): the CRF's log-potentials are its weights, the HMM's its
log-probabilities. :class:`ChainModel` does, once, what follows from that alone (validating and
batching sequences, forward–backward, posterior marginals, Viterbi paths, the log partition
function), as hmmlearn's ``BaseHMM`` does for its models; each model writes only its hooks:

* ``_chain_weights()``: the fitted log-potentials, as :class:`ChainWeights`;
* ``_fitted_attribute`` and ``_unfitted_message``: what a fit sets, and the error without it;
* ``_infeasible_error``, ``_infeasible_batch`` and ``_infeasible_sequence``: the exception
  type, and its messages, for a sequence with no feasible state path (in forward–backward over
  a batch; in Viterbi, sequence ``{n}``).

A subclass also sets ``n_symbols`` (its parameter) and ``topology_`` (the topology inference
uses) and keeps its own parameter checks and training: the CRF's L-BFGS on the regularized
conditional likelihood, the HMM's Baum–Welch.

:class:`ChainLayout` lays a chain's weight blocks out in one flat vector: the CRF's parameter
vector, and the expected counts of both models.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from skillcell.learning._chain import ChainData, Topology, check_labels, prepare_chain_data
from skillcell.learning._kernels import ChainBatch, ChainWeights, chain_expectations, chain_viterbi

__all__ = ["ChainLayout", "ChainModel"]


@dataclass(frozen=True)
class ChainLayout:
    """Where each weight block lives in a flat vector: state, trans, obs_trans, continuous."""

    n_rows: int
    n_states: int
    n_succ: int
    n_continuous: int
    observation_transitions: bool

    @classmethod
    def of(cls, weights: ChainWeights) -> ChainLayout:
        """The layout of blocks shaped as ``weights``."""
        return cls(
            n_rows=weights.state.shape[0],
            n_states=weights.state.shape[1],
            n_succ=weights.trans.shape[1],
            n_continuous=weights.continuous.shape[0],
            observation_transitions=weights.obs_trans.shape[0] > 0,
        )

    @property
    def sizes(self) -> tuple[int, int, int, int]:
        s, k = self.n_states, self.n_succ
        obs = self.n_rows * s * k if self.observation_transitions else 0
        return self.n_rows * s, s * k, obs, self.n_continuous * s

    @property
    def size(self) -> int:
        return sum(self.sizes)

    def unpack(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Views (state, trans, obs_trans, cont) into ``flat``; empty blocks keep their rank."""
        s, k = self.n_states, self.n_succ
        a, b, c, _ = np.cumsum(self.sizes)
        state = flat[:a].reshape(self.n_rows, s)
        trans = flat[a:b].reshape(s, k)
        obs_rows = self.n_rows if self.observation_transitions else 0
        obs = flat[b:c].reshape(obs_rows, s, k)
        cont = flat[c:].reshape(self.n_continuous, s)
        return state, trans, obs, cont

    def weights(self, flat: np.ndarray) -> ChainWeights:
        """The views of :meth:`unpack` as the kernels take them."""
        state, trans, obs, cont = self.unpack(flat)
        return ChainWeights(state, cont, trans, obs)


class ChainModel:
    """Base of the chain estimators: data, forward–backward and decoding over their hooks.

    Not public: :class:`~skillcell.learning.crf.LinearChainCRF` and
    :class:`~skillcell.learning.hmm.MultidimensionalHMM` are. See the module docstring for the
    hooks a subclass writes.
    """

    n_symbols: int | Sequence[int]
    topology_: Topology
    _fitted_attribute: ClassVar[str]
    _unfitted_message: ClassVar[str]
    _infeasible_error: ClassVar[type[Exception]]
    _infeasible_batch: ClassVar[str]
    _infeasible_sequence: ClassVar[str]

    # ------------------------------------------------------------------ hooks
    def _chain_weights(self) -> ChainWeights:
        """The fitted log-potentials (shapes as :class:`ChainWeights` documents)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ state
    def _is_fitted(self) -> bool:
        return hasattr(self, self._fitted_attribute)

    def _check_fitted(self) -> None:
        if not self._is_fitted():
            raise ValueError(self._unfitted_message)

    def _infeasible(self, sequence: int | None) -> Exception:
        """The error for a sequence with no feasible state path (``None``: one of a batch)."""
        if sequence is None:
            return self._infeasible_error(self._infeasible_batch)
        return self._infeasible_error(self._infeasible_sequence.format(n=sequence))

    # ------------------------------------------------------------------ data
    def _prepare(
        self,
        topology: Topology,
        symbols: Sequence[np.ndarray],
        labels: Sequence[np.ndarray] | None = None,
        continuous: Sequence[np.ndarray] | None = None,
        *,
        n_symbols_fitted: tuple[int, ...] | None = None,
        n_continuous: int | None = None,
    ) -> ChainData:
        """Validate sequences against ``topology`` and batch them.

        Parameters
        ----------
        topology : Topology
        symbols : list of int array, shape (n_steps, n_features)
        labels : list of int array, shape (n_steps,), optional
            Checked against the topology (which implies the sequences are long enough).
        continuous : list of float array, shape (n_steps, n_continuous), optional
        n_symbols_fitted : tuple of int, optional
            Symbols per feature to check against instead of the ``n_symbols`` parameter.
        n_continuous : int, optional
            Required width of the continuous arrays.

        Raises
        ------
        ValueError
            Shapes, dtypes, symbols or labels out of range, sequences too short.
        """
        data = prepare_chain_data(
            symbols,
            self.n_symbols,
            continuous=continuous,
            n_continuous=n_continuous,
            n_symbols_fitted=n_symbols_fitted,
        )
        if labels is not None:
            return data.with_labels(check_labels(labels, data, topology))
        topology.check_lengths(data)
        return data

    # ------------------------------------------------------------------ forward–backward
    def _expectations(
        self,
        weights: ChainWeights,
        topology: Topology,
        data: ChainData,
        seq_ids: np.ndarray | None = None,
        *,
        want_counts: bool = False,
        marginals: np.ndarray | None = None,
        pool: ThreadPoolExecutor | None = None,
        groups: list[np.ndarray] | None = None,
    ) -> tuple[float, np.ndarray]:
        """Forward–backward over some sequences of a batch.

        Parameters
        ----------
        weights : ChainWeights
            Log-potentials (not necessarily the fitted ones: the CRF's trial points).
        topology : Topology
        data : ChainData
        seq_ids : int array, shape (n_selected,), optional
            The sequences (default: all).
        want_counts : bool
            Accumulate the expected feature counts.
        marginals : array, shape (data.n_total, n_states), optional
            Receives p(s_t = j | O) in the selected sequences' rows.
        pool, groups : optional
            Run each group of ``seq_ids`` on the pool; the parts are summed in group order.

        Returns
        -------
        log_z : float
            Sum of the log partition functions.
        counts : array, shape (n_weights,)
            Expected counts, flat in :meth:`ChainLayout.of` ``(weights)``'s layout (zeros
            unless ``want_counts``).

        Raises
        ------
        Exception
            ``self._infeasible(None)`` when a sequence has no feasible state path.
        """
        layout = ChainLayout.of(weights)
        batch = ChainBatch(data.symbols, data.continuous, data.starts)
        if seq_ids is None:
            seq_ids = np.arange(data.n_sequences, dtype=np.int64)
        if marginals is None:
            marginals = np.zeros((0, topology.n_states))

        def run(ids: np.ndarray) -> tuple[float, np.ndarray]:
            expected = np.zeros(layout.size)
            log_z = chain_expectations(
                weights,
                batch,
                ids,
                topology.flags,
                layout.weights(expected),
                marginals,
                want_counts,
            )
            return log_z, expected

        if pool is None or groups is None or len(groups) < 2:
            log_z, expected = run(seq_ids)
        else:
            parts = list(pool.map(run, groups))
            log_z = sum(p[0] for p in parts)
            expected = parts[0][1]
            for p in parts[1:]:
                expected += p[1]
        if not np.isfinite(log_z):
            raise self._infeasible(None)
        return float(log_z), expected

    # ------------------------------------------------------------------ inference
    def _log_partition(self, data: ChainData) -> float:
        """Summed log Z of a batch under the fitted log-potentials."""
        return self._expectations(self._chain_weights(), self.topology_, data)[0]

    def _marginals(self, data: ChainData) -> np.ndarray:
        """Posterior marginals p(s_t = j | O) of a batch, shape (n_total, n_states)."""
        marginals = np.zeros((data.n_total, self.topology_.n_states))
        self._expectations(self._chain_weights(), self.topology_, data, marginals=marginals)
        return marginals

    def _viterbi(self, data: ChainData) -> list[np.ndarray]:
        """Most probable state path of every sequence, list of int array, shape (n_steps,)."""
        topo = self.topology_
        weights = self._chain_weights()
        trans = topo.masked(weights.trans)
        paths = []
        for n in range(data.n_sequences):
            lo, hi = data.starts[n], data.starts[n + 1]
            symbols = data.symbols[lo:hi]
            emission = weights.state[symbols].sum(axis=1)
            if weights.continuous.shape[0]:
                emission += data.continuous[lo:hi] @ weights.continuous
            path, score = chain_viterbi(emission, trans, weights.obs_trans, symbols, topo.flags)
            if not np.isfinite(score):
                raise self._infeasible(n)
            paths.append(path)
        return paths
