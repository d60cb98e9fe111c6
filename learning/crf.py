"""Linear-chain conditional random field over quantized trajectory features (paper eq. 4–13).

Features (all indicator products, weights learned jointly):

* state features ``I(s_t = i) I(o_t^f = v_r)`` for every feature ``f`` and symbol ``r``;
* transition features ``I(s_{t-1} = i) I(s_t = j)``;
* optional observation-dependent transitions ``I(s_{t-1} = i) I(s_t = j) I(o_t^f = v_r)``;
* optional continuous state features ``I(s_t = i) o_t(u)`` (Vail et al.; normalize them).

Training maximizes the L2-regularized conditional log-likelihood

    sum_n log p(S^(n) | O^(n)) - l2 / 2 * ||w||²

with L-BFGS (``learning._lbfgs``); the gradient is empirical minus expected feature counts from
a scaled forward–backward pass (``learning._kernels``). Data checks, forward–backward, marginals
and Viterbi are ``learning._base.ChainModel``'s, shared with the HMM; this module writes the
CRF's hooks, its weight layout, objective and fit.

Topology. ``"left-right"`` is the paper's constraint made exact: from state ``i`` only
``i .. i + max_jump`` are reachable (backward moves and longer jumps have probability 0, not
just a low weight), every sequence starts in state 0, and, with ``force_end=True`` (default),
ends in the last state — initial key-point labels always do, since the first and last samples
are key points. Inference then costs O(T·S·(max_jump+1)). ``"full"`` is the unconstrained chain
(any start, any end, any move; O(T·S²)).
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from skillcell.learning._base import ChainLayout, ChainModel
from skillcell.learning._chain import ChainData, Topology, feature_bounds, split_balanced
from skillcell.learning._kernels import ChainWeights, chain_viterbi
from skillcell.learning._lbfgs import CurvatureMemory, minimize_lbfgs

__all__ = ["ChainData", "CurvatureMemory", "LinearChainCRF"]


@dataclass(frozen=True)
class _Settings:
    """The estimator's parameters, validated (what one fit runs with)."""

    topology: Topology
    l2: float
    max_iter: int
    tol: float
    continuous: bool
    observation_transitions: bool
    n_jobs: int
    n_corrections: int


class LinearChainCRF(ChainModel):
    """Linear-chain CRF labeling quantized trajectories with left-right states.

    scikit-learn conventions: the constructor only stores its parameters; they are checked,
    and the derived ``topology_`` built, when a fit starts, so a parameter changed after
    construction takes effect at the next fit. Inference uses what the last fit saw.

    Parameters
    ----------
    n_states : int
        Number of hidden states (labels ``0 .. n_states - 1``).
    n_symbols : int or sequence of int
        Symbols per observed feature (one int: every feature has that many; the number of
        features is then taken from the data).
    topology : {"left-right", "full"}
        See the module docstring.
    max_jump : int
        Left-right only: the largest forward move per step (paper: 2).
    force_end : bool
        Left-right only: sequences end in the last state.
    l2 : float
        L2 strength; the objective is ``-loglik + l2 / 2 * ||w||²`` summed over sequences
        (CRFsuite's ``c2`` equals ``l2 / 2``). The default 30 was picked by leave-one-out on
        the synthetic demonstrations (plain pos+vel symbols, mean CR %, l2 = 1 / 3 / 10 / 30 /
        100): painting 94.3 / 95.3 / 95.6 / 95.8 / 95.4, peening 74.0 / 78.3 / 95.3 / 96.9 /
        96.7. Weak L2 lets the left-right chain lock one waving stroke behind on peening.
    max_iter : int
        L-BFGS iteration limit.
    tol : float
        L-BFGS relative objective decrease below which training stops (scipy's ``ftol``).
    continuous : bool
        Use continuous state features (``fit`` then needs ``continuous`` arrays).
    observation_transitions : bool
        Add observation-dependent transition features.
    warm_start : bool
        Start ``fit`` from the previous solution when the model shape is unchanged.
    n_jobs : int
        Threads that evaluate the objective on disjoint groups of sequences.
    n_corrections : int
        L-BFGS memory.

    Attributes
    ----------
    topology_ : Topology
        The allowed moves of the last fit.
    coef_ : array, shape (n_weights,)
        All weights, flat.
    state_weights_ : list of array, shape (n_symbols[f], n_states)
    transition_weights_ : array, shape (n_states, n_states)
        ``[i, j]`` weights the move i → j; ``-inf`` where the topology forbids it.
    observation_transition_weights_ : list of array, shape (n_symbols[f], n_states, n_states)
        or None
    continuous_weights_ : array, shape (n_continuous, n_states) or None
    n_symbols_ : tuple of int
        Symbols per feature seen in the fit.
    n_continuous_ : int
        Continuous features seen in the fit (0: none).
    n_iter_ : int
        L-BFGS iterations of the last fit.
    n_evaluations_ : int
        Objective/gradient evaluations of the last fit.
    converged_ : bool
    objective_ : float
        Final regularized negative log-likelihood.
    curvature_ : CurvatureMemory
        The last L-BFGS curvature pairs (a warm start continues from them).

    Notes
    -----
    The prepared-data path serves drivers that fit many models on subsets of one data set
    (leave-one-out): :meth:`prepare` validates and batches the sequences once into a
    :class:`~skillcell.learning._chain.ChainData`, :meth:`empirical_counts` counts each
    sequence's features once, and :meth:`fit_prepared`, :meth:`predict_prepared` and
    :meth:`predict_marginals_prepared` take that batch (and sequence indices) instead of lists.
    """

    def __init__(
        self,
        n_states: int,
        n_symbols: int | Sequence[int],
        *,
        topology: str = "left-right",
        max_jump: int = 2,
        force_end: bool = True,
        l2: float = 30.0,
        max_iter: int = 300,
        tol: float = 1e-5,
        continuous: bool = False,
        observation_transitions: bool = False,
        warm_start: bool = False,
        n_jobs: int = 1,
        n_corrections: int = 10,
    ) -> None:
        self.n_states = n_states
        self.n_symbols = n_symbols
        self.topology = topology
        self.max_jump = max_jump
        self.force_end = force_end
        self.l2 = l2
        self.max_iter = max_iter
        self.tol = tol
        self.continuous = continuous
        self.observation_transitions = observation_transitions
        self.warm_start = warm_start
        self.n_jobs = n_jobs
        self.n_corrections = n_corrections

    # ------------------------------------------------------------------ parameters
    def _check_params(self) -> _Settings:
        """Validate the parameters (raises ValueError naming the bad one)."""
        topology = Topology.create(self.n_states, self.topology, self.max_jump, self.force_end)
        if not (np.isfinite(self.l2) and self.l2 >= 0):
            raise ValueError(f"l2 must be a finite number >= 0, got {self.l2!r}")
        for name in ("max_iter", "n_jobs", "n_corrections"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if not (np.isfinite(self.tol) and self.tol >= 0):
            raise ValueError(f"tol must be a finite number >= 0, got {self.tol!r}")
        return _Settings(
            topology=topology,
            l2=float(self.l2),
            max_iter=int(self.max_iter),
            tol=float(self.tol),
            continuous=bool(self.continuous),
            observation_transitions=bool(self.observation_transitions),
            n_jobs=int(self.n_jobs),
            n_corrections=int(self.n_corrections),
        )

    # ------------------------------------------------------------------ ChainModel hooks
    _fitted_attribute = "coef_"
    _unfitted_message = "this LinearChainCRF is not fitted yet: call fit first"
    _infeasible_error = FloatingPointError
    _infeasible_batch = (
        "forward-backward failed: a sequence has no feasible state path under the "
        "current weights (potentials underflowed)"
    )
    _infeasible_sequence = "sequence {n}: no feasible state path"

    def _chain_weights(self) -> ChainWeights:
        return self.layout_.weights(self.coef_)

    # ------------------------------------------------------------------ data
    def prepare(
        self,
        symbols: Sequence[np.ndarray],
        labels: Sequence[np.ndarray] | None = None,
        continuous: Sequence[np.ndarray] | None = None,
    ) -> ChainData:
        """Validate sequences once and batch them for the ``*_prepared`` methods.

        Before a fit the data is checked against the parameters (symbol counts, topology,
        continuous or not); after one, against what the fit saw.

        Parameters
        ----------
        symbols : list of int array, shape (n_steps, n_features)
        labels : list of int array, shape (n_steps,), optional
            Needed for :meth:`fit_prepared` and :meth:`empirical_counts`.
        continuous : list of float array, shape (n_steps, n_continuous), optional

        Returns
        -------
        ChainData
            The sequences concatenated (see :class:`~skillcell.learning._chain.ChainData`).

        Raises
        ------
        ValueError
            Bad parameters, shapes, dtypes, symbol or label out of range, labels that break
            the topology, sequences too short for it.
        """
        if hasattr(self, "layout_"):
            return self._prepare_inputs(
                self.topology_, self.n_continuous_ > 0, symbols, labels, continuous, fitted=True
            )
        settings = self._check_params()
        return self._prepare_inputs(
            settings.topology, settings.continuous, symbols, labels, continuous
        )

    def _prepare_inputs(
        self,
        topology: Topology,
        uses_continuous: bool,
        symbols: Sequence[np.ndarray],
        labels: Sequence[np.ndarray] | None,
        continuous: Sequence[np.ndarray] | None,
        *,
        fitted: bool = False,
    ) -> ChainData:
        """Check that ``continuous`` is given iff the model uses continuous features, then
        :meth:`ChainModel._prepare` (``fitted``: against the symbol counts and continuous
        width of the last fit)."""
        if uses_continuous and continuous is None:
            raise ValueError("this CRF uses continuous features: pass continuous=[...] arrays")
        if not uses_continuous and continuous is not None:
            raise ValueError("continuous arrays given but the CRF was built with continuous=False")
        return self._prepare(
            topology,
            symbols,
            labels,
            continuous,
            n_symbols_fitted=getattr(self, "n_symbols_", None) if fitted else None,
            n_continuous=getattr(self, "n_continuous_", None) if fitted else None,
        )

    @staticmethod
    def _layout(data: ChainData, settings: _Settings) -> ChainLayout:
        return ChainLayout(
            n_rows=data.n_rows,
            n_states=settings.topology.n_states,
            n_succ=settings.topology.n_succ,
            n_continuous=data.n_continuous,
            observation_transitions=settings.observation_transitions,
        )

    def empirical_counts(self, data: ChainData) -> np.ndarray:
        """Feature counts of every labeled sequence, shape (n_sequences, n_weights).

        A training set's empirical counts are the sum of its rows, so leave-one-out folds
        take the total minus the held-out row.

        Parameters
        ----------
        data : ChainData
            From :meth:`prepare`, with labels.
        """
        settings = self._check_params()
        return self._empirical_counts(data, settings.topology, self._layout(data, settings))

    @staticmethod
    def _empirical_counts(data: ChainData, topology: Topology, layout: ChainLayout) -> np.ndarray:
        counts = np.zeros((data.n_sequences, layout.size))
        labels = data.labels
        if labels is None:
            raise ValueError("empirical counts need labeled data")
        one_hot = np.eye(topology.n_states)
        for n in range(data.n_sequences):
            state, trans, obs, cont = layout.unpack(counts[n])
            lo, hi = data.starts[n], data.starts[n + 1]
            lab = labels[lo:hi]
            sym = data.symbols[lo:hi]
            np.add.at(state, (sym, lab[:, None]), 1.0)
            prev, nxt = lab[:-1], lab[1:]
            succ = topology.successor_index(prev, nxt)
            np.add.at(trans, (prev, succ), 1.0)
            if layout.observation_transitions:
                np.add.at(obs, (sym[1:], prev[:, None], succ[:, None]), 1.0)
            if layout.n_continuous:
                cont += data.continuous[lo:hi].T @ one_hot[lab]
        return counts

    # ------------------------------------------------------------------ objective
    def _loss(
        self,
        w: np.ndarray,
        settings: _Settings,
        layout: ChainLayout,
        data: ChainData,
        seq_ids: np.ndarray,
        empirical: np.ndarray,
        pool: ThreadPoolExecutor | None = None,
        groups: list[np.ndarray] | None = None,
    ) -> tuple[float, np.ndarray]:
        log_z, gradient = self._expectations(
            layout.weights(w),
            settings.topology,
            data,
            seq_ids,
            want_counts=True,
            pool=pool,
            groups=groups,
        )
        value = log_z - w @ empirical + 0.5 * settings.l2 * (w @ w)
        gradient -= empirical
        gradient += settings.l2 * w
        return float(value), gradient

    def loss_and_gradient(
        self,
        coef: np.ndarray,
        symbols: Sequence[np.ndarray],
        labels: Sequence[np.ndarray],
        continuous: Sequence[np.ndarray] | None = None,
    ) -> tuple[float, np.ndarray]:
        """The training objective ``-loglik + l2/2 ||w||²`` and its gradient at ``coef``.

        Evaluated with the current parameters, fitted or not.

        Parameters
        ----------
        coef : array, shape (n_weights,)
            Flat weights in the layout of ``coef_`` (see :meth:`n_weights`).

        Returns
        -------
        loss : float
        gradient : array, shape (n_weights,)
        """
        settings = self._check_params()
        data = self._prepare_inputs(
            settings.topology, settings.continuous, symbols, labels, continuous
        )
        layout = self._layout(data, settings)
        coef = np.asarray(coef, dtype=float)
        if coef.shape != (layout.size,):
            raise ValueError(f"coef must have shape ({layout.size},), got {coef.shape}")
        empirical = self._empirical_counts(data, settings.topology, layout).sum(axis=0)
        return self._loss(coef, settings, layout, data, np.arange(data.n_sequences), empirical)

    def n_weights(
        self, symbols: Sequence[np.ndarray], continuous: Sequence[np.ndarray] | None = None
    ) -> int:
        """Length of the flat weight vector for data shaped like ``symbols``."""
        settings = self._check_params()
        data = self._prepare_inputs(
            settings.topology, settings.continuous, symbols, None, continuous
        )
        return self._layout(data, settings).size

    # ------------------------------------------------------------------ training
    def fit(
        self,
        symbols: Sequence[np.ndarray],
        labels: Sequence[np.ndarray],
        continuous: Sequence[np.ndarray] | None = None,
    ) -> LinearChainCRF:
        """Train on labeled sequences.

        Parameters
        ----------
        symbols : list of int array, shape (n_steps, n_features)
            Feature ``f``'s symbol in ``[0, n_symbols[f])`` at every step.
        labels : list of int array, shape (n_steps,)
            States ``0 .. n_states - 1``, consistent with the topology.
        continuous : list of float array, shape (n_steps, n_continuous), optional
            Continuous state-feature values (required iff ``continuous=True``).

        Returns
        -------
        self
        """
        settings = self._check_params()
        warm = self.warm_start and self._is_fitted()
        data = self._prepare_inputs(
            settings.topology, settings.continuous, symbols, labels, continuous, fitted=warm
        )
        coef_init = curvature_init = None
        if warm and self.coef_.shape == (self._layout(data, settings).size,):
            coef_init, curvature_init = self.coef_, getattr(self, "curvature_", None)
        return self.fit_prepared(data, coef_init=coef_init, curvature_init=curvature_init)

    def fit_prepared(
        self,
        data: ChainData,
        seq_ids: np.ndarray | None = None,
        *,
        empirical: np.ndarray | None = None,
        coef_init: np.ndarray | None = None,
        curvature_init: CurvatureMemory | None = None,
    ) -> LinearChainCRF:
        """Train on a prepared batch, or on some of its sequences.

        Parameters
        ----------
        data : ChainData
            Labeled, from :meth:`prepare` of an estimator with the same parameters.
        seq_ids : int array, shape (n_train,), optional
            The sequences to train on (default: all).
        empirical : array, shape (n_weights,), optional
            Their summed empirical feature counts, when the caller has them (rows of
            :meth:`empirical_counts`); counted here otherwise.
        coef_init : array, shape (n_weights,), optional
            Starting weights (zeros when omitted).
        curvature_init : CurvatureMemory, optional
            L-BFGS curvature to start from (e.g. ``curvature_`` of a fit near ``coef_init``).

        Returns
        -------
        self
        """
        settings = self._check_params()
        if data.labels is None:
            raise ValueError("fit_prepared needs labeled data: prepare(symbols, labels, ...)")
        layout = self._layout(data, settings)
        seq_ids = np.arange(data.n_sequences) if seq_ids is None else np.asarray(seq_ids, np.int64)
        if empirical is None:
            per_demo = self._empirical_counts(data, settings.topology, layout)
            empirical = per_demo[seq_ids].sum(axis=0)
        x0 = np.zeros(layout.size) if coef_init is None else coef_init
        lengths = np.diff(data.starts)[seq_ids]
        groups = split_balanced(seq_ids, lengths, settings.n_jobs)
        pool = ThreadPoolExecutor(len(groups)) if len(groups) > 1 else None

        def objective(w: np.ndarray) -> tuple[float, np.ndarray]:
            return self._loss(w, settings, layout, data, seq_ids, empirical, pool, groups)

        try:
            result = minimize_lbfgs(
                objective,
                x0,
                max_iter=settings.max_iter,
                ftol=settings.tol,
                gtol=1e-6,
                n_corrections=settings.n_corrections,
                memory=curvature_init,
            )
        finally:
            if pool is not None:
                pool.shutdown()
        self.topology_ = settings.topology
        self.coef_ = result.x
        self.curvature_ = result.memory
        self.layout_ = layout
        self.n_symbols_ = data.n_symbols
        self.n_features_ = len(data.n_symbols)
        self.n_continuous_ = data.n_continuous
        self.n_iter_ = result.n_iter
        self.n_evaluations_ = result.n_evaluations
        self.converged_ = result.converged
        self.objective_ = result.fun
        return self

    # ------------------------------------------------------------------ inference
    def predict_marginals_prepared(self, data: ChainData) -> np.ndarray:
        """Posterior state marginals of a prepared batch, shape (n_total, n_states).

        ``data.split`` cuts them per sequence.
        """
        self._check_fitted()
        return self._marginals(data)

    def predict_marginals(
        self, symbols: Sequence[np.ndarray], continuous: Sequence[np.ndarray] | None = None
    ) -> list[np.ndarray]:
        """Posterior state marginals p(s_t = j | O).

        Returns
        -------
        list of array, shape (n_steps, n_states)
            Rows sum to one.
        """
        self._check_fitted()
        data = self.prepare(symbols, None, continuous)
        return data.split(self.predict_marginals_prepared(data))

    def predict_prepared(self, data: ChainData, method: str = "marginal") -> list[np.ndarray]:
        """Labels of a prepared batch, list of int array, shape (n_steps,); see :meth:`predict`."""
        self._check_fitted()
        topo = self.topology_
        if method == "marginal":
            marginals = data.split(self._marginals(data))
            if not topo.banded:
                return [m.argmax(axis=1) for m in marginals]
            # Max-expected-accuracy path: the admissible path with the most expected correct
            # labels (plain per-step argmax could step backwards).
            no_obs = np.zeros((0, topo.n_states, topo.n_succ))
            trans_scores = topo.masked(self.layout_.unpack(self.coef_)[1])
            zero_trans = np.where(np.isfinite(trans_scores), 0.0, -np.inf)
            out = []
            for m, sym in zip(marginals, data.split(data.symbols), strict=True):
                path, _ = chain_viterbi(m, zero_trans, no_obs, sym, topo.flags)
                out.append(path)
            return out
        if method == "viterbi":
            return self._viterbi(data)
        raise ValueError(f"method must be 'marginal' or 'viterbi', got {method!r}")

    def predict(
        self,
        symbols: Sequence[np.ndarray],
        continuous: Sequence[np.ndarray] | None = None,
        method: str = "marginal",
    ) -> list[np.ndarray]:
        """Label sequences.

        Parameters
        ----------
        symbols : list of int array, shape (n_steps, n_features)
        continuous : list of float array, shape (n_steps, n_continuous), optional
        method : {"marginal", "viterbi"}
            ``"marginal"`` labels each step by its maximal marginal (paper); under the
            left-right topology it returns the admissible path that maximizes the sum of
            marginals, i.e. the expected number of correct labels, so the labels never move
            backwards or jump further than ``max_jump``. ``"viterbi"`` is the most probable path.

        Returns
        -------
        list of int array, shape (n_steps,)
        """
        self._check_fitted()
        if method not in ("marginal", "viterbi"):
            raise ValueError(f"method must be 'marginal' or 'viterbi', got {method!r}")
        return self.predict_prepared(self.prepare(symbols, None, continuous), method)

    def log_likelihood(
        self,
        symbols: Sequence[np.ndarray],
        labels: Sequence[np.ndarray],
        continuous: Sequence[np.ndarray] | None = None,
    ) -> float:
        """Sum over sequences of log p(labels | symbols), without the L2 term."""
        self._check_fitted()
        data = self.prepare(symbols, labels, continuous)
        empirical = self._empirical_counts(data, self.topology_, self.layout_).sum(axis=0)
        return float(self.coef_ @ empirical - self._log_partition(data))

    def score(
        self,
        symbols: Sequence[np.ndarray],
        labels: Sequence[np.ndarray],
        continuous: Sequence[np.ndarray] | None = None,
        method: str = "marginal",
    ) -> float:
        """Mean over sequences of the classification rate (paper eq. 14), in 0..1."""
        predicted = self.predict(symbols, continuous, method=method)
        data = self.prepare(symbols, labels, continuous)
        truth = data.split(data.labels)
        return float(np.mean([np.mean(p == y) for p, y in zip(predicted, truth, strict=True)]))

    # ------------------------------------------------------------------ fitted views
    @property
    def state_weights_(self) -> list[np.ndarray]:
        self._check_fitted()
        state = self.layout_.unpack(self.coef_)[0]
        return [state[a:b].copy() for a, b in feature_bounds(self.n_symbols_)]

    @property
    def transition_weights_(self) -> np.ndarray:
        self._check_fitted()
        return self.topology_.to_square(self.layout_.unpack(self.coef_)[1])

    @property
    def observation_transition_weights_(self) -> list[np.ndarray] | None:
        self._check_fitted()
        if not self.layout_.observation_transitions:
            return None
        obs = self.layout_.unpack(self.coef_)[2]
        return [
            np.stack([self.topology_.to_square(block) for block in obs[a:b]])
            for a, b in feature_bounds(self.n_symbols_)
        ]

    @property
    def continuous_weights_(self) -> np.ndarray | None:
        self._check_fitted()
        if not self.layout_.n_continuous:
            return None
        return self.layout_.unpack(self.coef_)[3].copy()
