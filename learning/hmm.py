"""Discrete multidimensional HMM baseline (paper section 5, Yang et al. 1994).

One emission matrix per observed feature, features independent given the state, and the
CRF's left-right transitions: from state ``i`` only ``i .. i + max_jump``, start in state 0 and,
with ``force_end=True`` (default, as the CRF), end in the last state. The recursions are the
CRF's compiled kernels run on log-probabilities (``learning._kernels``), through the base class
both share (``learning._base.ChainModel``: data checks, forward–backward, marginals, Viterbi);
this module writes the HMM's hooks, its parameters and Baum–Welch.

Baum–Welch here is MAP-EM with symmetric Dirichlet pseudo-counts (``emission_prior``,
``transition_prior``): each iteration increases ``log P(O) + prior`` (recorded in
``history_``); with both priors 0 it is plain maximum-likelihood Baum–Welch and the
log-likelihood itself increases. The pseudo-counts keep symbols unseen in training from
getting probability 0, which would make a held-out demonstration impossible.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from skillcell.learning._base import ChainLayout, ChainModel
from skillcell.learning._chain import ChainData, Topology, check_labels, feature_bounds
from skillcell.learning._kernels import ChainWeights

__all__ = ["MultidimensionalHMM"]


class MultidimensionalHMM(ChainModel):
    """Left-right HMM with one categorical emission per feature.

    Parameters
    ----------
    n_states : int
    n_symbols : int or sequence of int
        Symbols per feature (one int: the same for every feature of the data).
    max_jump : int
        Largest forward move per step.
    force_end : bool
        Sequences end in the last state.
    n_iter : int
        Baum–Welch iteration limit.
    tol : float
        Stop when an iteration raises the objective by less than this (absolute, nats).
    emission_prior, transition_prior : float
        Dirichlet pseudo-counts added to expected counts (also by ``init_from_labeled``).

    The constructor only stores the parameters; :meth:`fit`, :meth:`init_from_labeled` and the
    parameter setters check them and build ``topology_`` (hmmlearn's ``_check``).

    Attributes
    ----------
    topology_ : Topology
        The allowed moves (left-right, ``max_jump``, ``force_end``).
    startprob_ : array, shape (n_states,)
    transmat_ : array, shape (n_states, n_states)
    emissionprob_ : list of array, shape (n_states, n_symbols[f])
    history_ : list of float
        Objective (log-likelihood plus log prior) before each Baum–Welch update.
    log_likelihoods_ : list of float
        Log-likelihood of the training sequences before each update.
    n_iter_ : int
    converged_ : bool
    """

    def __init__(
        self,
        n_states: int,
        n_symbols: int | Sequence[int],
        *,
        max_jump: int = 2,
        force_end: bool = True,
        n_iter: int = 50,
        tol: float = 1e-2,
        emission_prior: float = 0.1,
        transition_prior: float = 0.1,
    ) -> None:
        self.n_states = n_states
        self.n_symbols = n_symbols
        self.max_jump = max_jump
        self.force_end = force_end
        self.n_iter = n_iter
        self.tol = tol
        self.emission_prior = emission_prior
        self.transition_prior = transition_prior

    # ------------------------------------------------------------------ parameters
    def _check(self) -> Topology:
        """Validate the parameters and (re)build ``topology_`` from them (as hmmlearn's
        ``_check``); run when parameters are fitted or set."""
        topology = Topology.create(self.n_states, "left-right", self.max_jump, self.force_end)
        for name in ("emission_prior", "transition_prior"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if int(self.n_iter) != self.n_iter or self.n_iter < 0:
            raise ValueError(f"n_iter must be an integer >= 0, got {self.n_iter!r}")
        if np.isnan(self.tol):
            raise ValueError(f"tol must be a number (-inf: never stop early), got {self.tol!r}")
        fitted = getattr(self, "_log_trans", None)
        if fitted is not None and fitted.shape != (topology.n_states, topology.n_succ):
            raise ValueError(
                f"the parameters were set for {fitted.shape[0]} states and jumps of at most "
                f"{fitted.shape[1] - 1}; n_states={self.n_states}, max_jump={self.max_jump} now: "
                "fit a new MultidimensionalHMM"
            )
        self.topology_ = topology
        return topology

    def _batch(self, symbols: Sequence[np.ndarray]) -> ChainData:
        """The symbols checked against ``topology_`` and the emission tables set (if any)."""
        return self._prepare(
            self.topology_, symbols, n_symbols_fitted=getattr(self, "n_symbols_", None)
        )

    def _set_from_counts(
        self, n_symbols: tuple[int, ...], state_counts: np.ndarray, trans_counts: np.ndarray
    ) -> None:
        """M-step: normalized counts plus pseudo-counts. state_counts is (n_rows, n_states)."""
        valid = self.topology_.valid_mask()
        trans = np.where(valid, trans_counts + float(self.transition_prior), 0.0)
        totals = trans.sum(axis=1, keepdims=True)
        # A state never visited (and no prior) keeps the uniform admissible moves.
        trans = np.where(
            totals > 0,
            trans / np.where(totals > 0, totals, 1.0),
            valid / valid.sum(axis=1, keepdims=True),
        )
        emission = state_counts + float(self.emission_prior)
        for a, b in feature_bounds(n_symbols):
            block = emission[a:b]
            totals = block.sum(axis=0, keepdims=True)
            emission[a:b] = np.where(
                totals > 0, block / np.where(totals > 0, totals, 1.0), 1.0 / (b - a)
            )
        with np.errstate(divide="ignore"):
            self._log_trans = np.where(valid, np.log(trans), -np.inf)
            self._log_emission = np.log(emission)
        self.n_symbols_ = n_symbols

    def _log_prior(self) -> float:
        valid = self.topology_.valid_mask()
        value = 0.0
        if self.transition_prior > 0:
            value += self.transition_prior * self._log_trans[valid].sum()
        if self.emission_prior > 0:
            value += self.emission_prior * self._log_emission.sum()
        return float(value)

    # ------------------------------------------------------------------ ChainModel hooks
    _fitted_attribute = "_log_trans"
    _unfitted_message = (
        "this MultidimensionalHMM has no parameters yet: call init_from_labeled or fit first"
    )
    _infeasible_error = ValueError
    _infeasible_batch = (
        "a sequence has probability zero under the HMM (no admissible "
        "state path; use emission_prior > 0)"
    )
    _infeasible_sequence = "symbols[{n}] has probability zero under the HMM"

    def _chain_weights(self) -> ChainWeights:
        s, k = self.topology_.n_states, self.topology_.n_succ
        return ChainWeights(
            self._log_emission, np.zeros((0, s)), self._log_trans, np.zeros((0, s, k))
        )

    @property
    def startprob_(self) -> np.ndarray:
        self._check_fitted()
        start = np.zeros(self.topology_.n_states)
        start[0] = 1.0
        return start

    @property
    def transmat_(self) -> np.ndarray:
        self._check_fitted()
        return np.exp(self.topology_.to_square(self._log_trans))

    @transmat_.setter
    def transmat_(self, value: np.ndarray) -> None:
        self._check()
        square = np.asarray(value, dtype=float)
        s = self.topology_.n_states
        if square.shape != (s, s) or not np.isfinite(square).all() or (square < 0).any():
            raise ValueError(f"transmat_ must be a non-negative ({s}, {s}) array")
        band = self.topology_.from_square(square)
        valid = self.topology_.valid_mask()
        outside = square.sum(axis=1) - np.where(valid, band, 0.0).sum(axis=1)
        if (outside > 1e-12).any() or not np.allclose(square.sum(axis=1), 1.0):
            raise ValueError("transmat_ rows must sum to one over the left-right moves only")
        with np.errstate(divide="ignore"):
            self._log_trans = np.where(valid, np.log(np.where(valid, band, 1.0)), -np.inf)

    @property
    def emissionprob_(self) -> list[np.ndarray]:
        self._check_fitted()
        return [np.exp(self._log_emission[a:b]).T for a, b in feature_bounds(self.n_symbols_)]

    @emissionprob_.setter
    def emissionprob_(self, value: Sequence[np.ndarray]) -> None:
        self._check()
        blocks = [np.asarray(b, dtype=float) for b in value]
        for f, b in enumerate(blocks):
            if b.ndim != 2 or b.shape[0] != self.topology_.n_states or (b < 0).any():
                raise ValueError(f"emissionprob_[{f}] must be non-negative, shape (n_states, R)")
            if not np.allclose(b.sum(axis=1), 1.0):
                raise ValueError(f"emissionprob_[{f}] rows must sum to one")
        with np.errstate(divide="ignore"):
            self._log_emission = np.log(np.concatenate([b.T for b in blocks]))
        self.n_symbols_ = tuple(b.shape[1] for b in blocks)
        if not hasattr(self, "_log_trans"):
            self._set_default_transitions()

    def _set_default_transitions(self) -> None:
        valid = self.topology_.valid_mask()
        self._log_trans = np.where(valid, -np.log(valid.sum(axis=1, keepdims=True)), -np.inf)

    # ------------------------------------------------------------------ estimation
    def _counts_from_labels(self, data: ChainData, labels: np.ndarray) -> tuple:
        state = np.zeros((data.n_rows, self.topology_.n_states))
        np.add.at(state, (data.symbols, labels[:, None]), 1.0)
        trans = np.zeros((self.topology_.n_states, self.topology_.n_succ))
        for lo, hi in zip(data.starts[:-1], data.starts[1:], strict=True):
            prev, nxt = labels[lo : hi - 1], labels[lo + 1 : hi]
            np.add.at(trans, (prev, nxt - prev), 1.0)
        return state, trans

    def init_from_labeled(
        self, symbols: Sequence[np.ndarray], labels: Sequence[np.ndarray]
    ) -> MultidimensionalHMM:
        """Set the parameters from labeled sequences: counts plus the pseudo-counts.

        Parameters
        ----------
        symbols : list of int array, shape (n_steps, n_features)
        labels : list of int array, shape (n_steps,)
        """
        self._check()
        self.__dict__.pop("n_symbols_", None)
        data = self._batch(symbols)
        y = check_labels(labels, data, self.topology_)
        self._set_from_counts(data.n_symbols, *self._counts_from_labels(data, y))
        return self

    def _do_estep(self, data: ChainData) -> tuple[float, np.ndarray, np.ndarray]:
        """E-step: log-likelihood, expected state (n_rows, n_states) and move (n_states, n_succ)
        counts under the current parameters."""
        weights = self._chain_weights()
        log_z, expected = self._expectations(weights, self.topology_, data, want_counts=True)
        counts = ChainLayout.of(weights).weights(expected)
        return log_z, counts.state, counts.trans

    def _even_split(self, n_steps: int) -> np.ndarray:
        """Left-right labels spreading ``n_steps`` evenly over the states (the start of EM).

        A sequence at least as long as the chain gets the usual ``t * S // T`` split (moves of
        0 or 1). A shorter one climbs by rounded equal moves ``round(t * top / (T - 1))``,
        each at most ``max_jump`` whenever the length is feasible, to the last state with
        ``force_end`` (else as far as the jumps allow).

        Raises
        ------
        ValueError
            When no left-right path of ``n_steps`` reaches the last state under ``force_end``.
        """
        s, jump = self.topology_.n_states, self.topology_.max_jump
        if n_steps >= s:
            return (np.arange(n_steps) * s // n_steps).astype(np.int64)
        reach = (n_steps - 1) * jump
        if self.topology_.force_end and reach < s - 1:
            raise ValueError(
                f"a sequence of {n_steps} samples cannot cross {s} left-right states with jumps "
                f"of at most {jump}; it needs at least {self.topology_.min_length()}"
            )
        if n_steps == 1:
            return np.zeros(1, dtype=np.int64)
        top = min(s - 1, reach)
        t = np.arange(n_steps)
        return ((2 * t * top + (n_steps - 1)) // (2 * (n_steps - 1))).astype(np.int64)

    def fit(self, symbols: Sequence[np.ndarray]) -> MultidimensionalHMM:
        """Baum–Welch on unlabeled sequences, starting from the current parameters.

        Without prior parameters, starts from an even split of every sequence into the
        states (the usual left-right initialization).

        Parameters
        ----------
        symbols : list of int array, shape (n_steps, n_features)
        """
        self._check()
        data = self._batch(symbols)
        if not hasattr(self, "_log_trans") or not hasattr(self, "_log_emission"):
            labels = np.concatenate([self._even_split(int(n)) for n in data.lengths])
            self._set_from_counts(data.n_symbols, *self._counts_from_labels(data, labels))
        self.history_: list[float] = []
        self.log_likelihoods_: list[float] = []
        self.converged_ = False
        self.n_iter_ = 0
        for _ in range(int(self.n_iter)):
            log_z, state_counts, trans_counts = self._do_estep(data)
            objective = log_z + self._log_prior()
            self.log_likelihoods_.append(log_z)
            self.history_.append(objective)
            if len(self.history_) > 1 and objective - self.history_[-2] < self.tol:
                self.converged_ = True
                break
            self._set_from_counts(data.n_symbols, state_counts, trans_counts)
            self.n_iter_ += 1
        return self

    # ------------------------------------------------------------------ inference
    def predict(self, symbols: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Most probable state paths (Viterbi).

        Returns
        -------
        list of int array, shape (n_steps,)
        """
        self._check_fitted()
        return self._viterbi(self._batch(symbols))

    def predict_marginals(self, symbols: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Posterior state probabilities, list of array shape (n_steps, n_states)."""
        self._check_fitted()
        data = self._batch(symbols)
        return data.split(self._marginals(data))

    def score(self, symbols: Sequence[np.ndarray]) -> float:
        """Log-likelihood of the sequences (summed; includes the end constraint)."""
        self._check_fitted()
        return self._log_partition(self._batch(symbols))

    def sample(
        self, n_steps: int, random_state: int | np.random.Generator | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Draw one sequence of exactly ``n_steps`` steps (conditioned on the end state).

        Returns
        -------
        symbols : int array, shape (n_steps, n_features)
        states : int array, shape (n_steps,)
        """
        self._check_fitted()
        topo = self.topology_
        if n_steps < topo.min_length():
            raise ValueError(f"n_steps must be >= {topo.min_length()} to reach the last state")
        rng = np.random.default_rng(random_state)
        trans = np.exp(self._log_trans)  # (S, K), 0 where forbidden
        s, k = self.topology_.n_states, topo.n_succ
        # reach[t, i] ∝ P(end constraint satisfied | s_t = i), normalized per step.
        reach = np.zeros((n_steps, s))
        reach[-1] = 1.0 if not topo.force_end else np.eye(s)[-1]
        padded = np.zeros(s + k)
        for t in range(n_steps - 2, -1, -1):
            padded[:s] = reach[t + 1]
            nxt = np.stack([padded[j : j + s] for j in range(k)], axis=1)
            reach[t] = (trans * nxt).sum(axis=1)
            reach[t] /= reach[t].max()
        states = np.zeros(n_steps, dtype=np.int64)
        for t in range(1, n_steps):
            i = states[t - 1]
            ks = np.arange(k)
            ok = i + ks < s
            w = np.where(ok, trans[i] * reach[t, np.minimum(i + ks, s - 1)], 0.0)
            states[t] = i + rng.choice(k, p=w / w.sum())
        emission = self.emissionprob_
        symbols = np.empty((n_steps, len(emission)), dtype=np.int64)
        for f, b in enumerate(emission):
            cdf = np.cumsum(b[states], axis=1)
            u = rng.random(n_steps)[:, None]
            symbols[:, f] = np.minimum((u > cdf).sum(axis=1), b.shape[1] - 1)
        return symbols, states
