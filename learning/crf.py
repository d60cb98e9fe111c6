"""Linear-chain conditional random field over quantized trajectory features (paper eq. 4–13).

Features (all indicator products, weights learned jointly):

* state features ``I(s_t = i) I(o_t^f = v_r)`` for every feature ``f`` and symbol ``r``;
* transition features ``I(s_{t-1} = i) I(s_t = j)``;
* optional observation-dependent transitions ``I(s_{t-1} = i) I(s_t = j) I(o_t^f = v_r)``;
* optional continuous state features ``I(s_t = i) o_t(u)`` (Vail et al.; normalize them).

Training maximizes the L2-regularized conditional log-likelihood

    sum_n log p(S^(n) | O^(n)) - l2 / 2 * ||w||²

with L-BFGS; the gradient is empirical minus expected feature counts from a scaled
forward–backward pass (``learning._kernels``).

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
from dataclasses import dataclass, field

import numpy as np

from skillcell.learning._chain import (
    ChainData,
    Topology,
    check_labels,
    feature_bounds,
    prepare_chain_data,
    split_balanced,
)
from skillcell.learning._kernels import chain_expectations, chain_viterbi

__all__ = ["CurvatureMemory", "LinearChainCRF"]


@dataclass(frozen=True)
class _Layout:
    """Where each weight block lives in the flat parameter vector."""

    n_rows: int
    n_states: int
    n_succ: int
    n_continuous: int
    observation_transitions: bool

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


@dataclass
class CurvatureMemory:
    """L-BFGS curvature pairs ``s = x_{k+1} - x_k``, ``y = g_{k+1} - g_k``, oldest first.

    A fit leaves its last pairs in ``LinearChainCRF.curvature_``; a leave-one-out fold that
    starts from the all-data optimum starts from its curvature too, so its first step is
    already quasi-Newton (the fold's Hessian is the all-data one minus one demonstration).
    """

    s: list[np.ndarray] = field(default_factory=list)
    y: list[np.ndarray] = field(default_factory=list)

    def copy(self) -> CurvatureMemory:
        return CurvatureMemory(list(self.s), list(self.y))

    def add(self, s: np.ndarray, y: np.ndarray, size: int) -> None:
        # s·y > 0 always holds for l2 > 0 (strongly convex); skip a pair that would make
        # the inverse-Hessian estimate indefinite (l2 = 0, rounding).
        if s @ y > 1e-12 * np.sqrt((s @ s) * (y @ y)):
            self.s.append(s)
            self.y.append(y)
            del self.s[:-size], self.y[:-size]

    def direction(self, gradient: np.ndarray) -> np.ndarray:
        """``-H gradient`` by the two-loop recursion; steepest descent when empty."""
        q = gradient.copy()
        if not self.s:
            return -q
        rhos = [1.0 / (s @ y) for s, y in zip(self.s, self.y, strict=True)]
        alphas = []
        for s, y, rho in zip(self.s[::-1], self.y[::-1], rhos[::-1], strict=True):
            a = rho * (s @ q)
            q -= a * y
            alphas.append(a)
        s, y = self.s[-1], self.y[-1]
        q *= (s @ y) / (y @ y)
        for s, y, rho, a in zip(self.s, self.y, rhos, alphas[::-1], strict=True):
            q += (a - rho * (y @ q)) * s
        return -q


@dataclass(frozen=True)
class _Minimum:
    x: np.ndarray
    fun: float
    n_iter: int
    n_evaluations: int
    converged: bool
    memory: CurvatureMemory


def _minimize_lbfgs(
    fun,
    x0: np.ndarray,
    *,
    max_iter: int,
    ftol: float,
    gtol: float,
    n_corrections: int,
    memory: CurvatureMemory | None = None,
) -> _Minimum:
    """Unconstrained L-BFGS with a backtracking Armijo line search.

    The CRF objective is smooth and (for l2 > 0) strongly convex, so every step satisfies the
    curvature condition and Armijo alone keeps the search sound; the unit quasi-Newton step is
    accepted almost always, so an iteration costs about one evaluation. Stops when the relative
    decrease ``(f_k - f_{k+1}) / max(|f_k|, |f_{k+1}|, 1) <= ftol`` (scipy's L-BFGS-B rule)
    or ``max |g| <= gtol``. Written here rather than scipy's L-BFGS-B, whose bound-handling
    bookkeeping cost as much per iteration as a painting objective evaluation, and which
    cannot start from a given curvature memory.
    """
    memory = CurvatureMemory() if memory is None else memory.copy()
    x = np.array(x0, dtype=float)
    f, g = fun(x)
    n_eval = 1
    if np.max(np.abs(g)) <= gtol:
        return _Minimum(x, f, 0, n_eval, True, memory)
    n_iter = 0
    converged = False
    while n_iter < max_iter:
        d = memory.direction(g)
        slope = g @ d
        if not slope < 0:  # lost curvature information: restart from steepest descent
            memory = CurvatureMemory()
            d = -g
            slope = -(g @ g)
        step = 1.0 if memory.s else 1.0 / np.sqrt(-slope)
        for _ in range(40):
            x_new = x + step * d
            f_new, g_new = fun(x_new)
            n_eval += 1
            if f_new <= f + 1e-4 * step * slope:
                break
            # Minimizer of the quadratic through f, slope and f_new, kept in [0.1, 0.5] step.
            curve = f_new - f - step * slope
            guess = -slope * step * step / (2.0 * curve) if curve > 0 else 0.5 * step
            step = min(max(guess, 0.1 * step), 0.5 * step)
        else:
            break  # no decrease possible at this precision: x is as good as it gets
        n_iter += 1
        memory.add(x_new - x, g_new - g, n_corrections)
        decrease = (f - f_new) / max(abs(f), abs(f_new), 1.0)
        x, f, g = x_new, f_new, g_new
        if decrease <= ftol or np.max(np.abs(g)) <= gtol:
            converged = True
            break
    return _Minimum(x, float(f), n_iter, n_eval, converged, memory)


class LinearChainCRF:
    """Linear-chain CRF labeling quantized trajectories with left-right states.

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
    coef_ : array, shape (n_weights,)
        All weights, flat.
    state_weights_ : list of array, shape (n_symbols[f], n_states)
    transition_weights_ : array, shape (n_states, n_states)
        ``[i, j]`` weights the move i → j; ``-inf`` where the topology forbids it.
    observation_transition_weights_ : list of array, shape (n_symbols[f], n_states, n_states)
        or None
    continuous_weights_ : array, shape (n_continuous, n_states) or None
    n_iter_ : int
        L-BFGS iterations of the last fit.
    n_evaluations_ : int
        Objective/gradient evaluations of the last fit.
    converged_ : bool
    objective_ : float
        Final regularized negative log-likelihood.
    curvature_ : CurvatureMemory
        The last L-BFGS curvature pairs (a warm start continues from them).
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
        self.topology_ = Topology.create(n_states, topology, max_jump, force_end)
        self.n_states = int(n_states)
        self.n_symbols = n_symbols
        self.topology = topology
        self.max_jump = max_jump
        self.force_end = force_end
        if not (np.isfinite(l2) and l2 >= 0):
            raise ValueError(f"l2 must be a finite number >= 0, got {l2!r}")
        self.l2 = float(l2)
        if int(max_iter) < 1:
            raise ValueError(f"max_iter must be >= 1, got {max_iter!r}")
        self.max_iter = int(max_iter)
        self.tol = float(tol)
        self.continuous = bool(continuous)
        self.observation_transitions = bool(observation_transitions)
        self.warm_start = bool(warm_start)
        self.n_jobs = max(1, int(n_jobs))
        self.n_corrections = int(n_corrections)

    # ------------------------------------------------------------------ data
    def _prepare(
        self,
        symbols: Sequence[np.ndarray],
        labels: Sequence[np.ndarray] | None,
        continuous: Sequence[np.ndarray] | None,
    ) -> ChainData:
        if self.continuous and continuous is None:
            raise ValueError("this CRF uses continuous features: pass continuous=[...] arrays")
        if not self.continuous and continuous is not None:
            raise ValueError("continuous arrays given but the CRF was built with continuous=False")
        n_continuous = getattr(self, "n_continuous_", None)
        data = prepare_chain_data(
            symbols,
            self.n_symbols,
            continuous=continuous,
            n_continuous=n_continuous,
            n_symbols_fitted=getattr(self, "n_symbols_", None),
        )
        if labels is not None:
            data = data.with_labels(check_labels(labels, data, self.topology_))
        else:
            self.topology_.check_lengths(data)
        return data

    def _layout(self, data: ChainData) -> _Layout:
        return _Layout(
            n_rows=data.n_rows,
            n_states=self.n_states,
            n_succ=self.topology_.n_succ,
            n_continuous=data.n_continuous,
            observation_transitions=self.observation_transitions,
        )

    def empirical_counts(self, data: ChainData, layout: _Layout) -> np.ndarray:
        """Feature counts of every labeled sequence, shape (n_sequences, n_weights).

        A training set's empirical counts are the sum of its rows, so leave-one-out folds
        take the total minus the held-out row.
        """
        counts = np.zeros((data.n_sequences, layout.size))
        labels = data.labels
        if labels is None:
            raise ValueError("empirical counts need labeled data")
        one_hot = np.eye(self.n_states)
        for n in range(data.n_sequences):
            state, trans, obs, cont = layout.unpack(counts[n])
            lo, hi = data.starts[n], data.starts[n + 1]
            lab = labels[lo:hi]
            sym = data.symbols[lo:hi]
            np.add.at(state, (sym, lab[:, None]), 1.0)
            prev, nxt = lab[:-1], lab[1:]
            succ = self.topology_.successor_index(prev, nxt)
            np.add.at(trans, (prev, succ), 1.0)
            if layout.observation_transitions:
                np.add.at(obs, (sym[1:], prev[:, None], succ[:, None]), 1.0)
            if layout.n_continuous:
                cont += data.continuous[lo:hi].T @ one_hot[lab]
        return counts

    # ------------------------------------------------------------------ objective
    def _expectations(
        self,
        flat: np.ndarray,
        layout: _Layout,
        data: ChainData,
        seq_ids: np.ndarray,
        *,
        want_counts: bool,
        marginals: np.ndarray | None = None,
        pool: ThreadPoolExecutor | None = None,
        groups: list[np.ndarray] | None = None,
    ) -> tuple[float, np.ndarray]:
        """log Z summed over ``seq_ids`` and the expected counts (flat)."""
        state, trans, obs, cont = layout.unpack(flat)
        topo = self.topology_
        no_marginals = np.zeros((0, self.n_states))

        def run(ids: np.ndarray) -> tuple[float, np.ndarray]:
            expected = np.zeros(layout.size)
            e_state, e_trans, e_obs, e_cont = layout.unpack(expected)
            log_z = chain_expectations(
                state,
                cont,
                trans,
                obs,
                data.symbols,
                data.continuous,
                data.starts,
                ids,
                topo.banded,
                topo.force_start,
                topo.force_end,
                e_state,
                e_cont,
                e_trans,
                e_obs,
                no_marginals if marginals is None else marginals,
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
            raise FloatingPointError(
                "forward-backward failed: a sequence has no feasible state path under the "
                "current weights (potentials underflowed)"
            )
        return log_z, expected

    def _loss(
        self,
        w: np.ndarray,
        layout: _Layout,
        data: ChainData,
        seq_ids: np.ndarray,
        empirical: np.ndarray,
        pool: ThreadPoolExecutor | None = None,
        groups: list[np.ndarray] | None = None,
    ) -> tuple[float, np.ndarray]:
        log_z, gradient = self._expectations(
            w, layout, data, seq_ids, want_counts=True, pool=pool, groups=groups
        )
        value = log_z - w @ empirical + 0.5 * self.l2 * (w @ w)
        gradient -= empirical
        gradient += self.l2 * w
        return float(value), gradient

    def loss_and_gradient(
        self,
        coef: np.ndarray,
        symbols: Sequence[np.ndarray],
        labels: Sequence[np.ndarray],
        continuous: Sequence[np.ndarray] | None = None,
    ) -> tuple[float, np.ndarray]:
        """The training objective ``-loglik + l2/2 ||w||²`` and its gradient at ``coef``.

        Parameters
        ----------
        coef : array, shape (n_weights,)
            Flat weights in the layout of ``coef_`` (see :meth:`n_weights`).

        Returns
        -------
        loss : float
        gradient : array, shape (n_weights,)
        """
        data = self._prepare(symbols, labels, continuous)
        layout = self._layout(data)
        coef = np.asarray(coef, dtype=float)
        if coef.shape != (layout.size,):
            raise ValueError(f"coef must have shape ({layout.size},), got {coef.shape}")
        empirical = self.empirical_counts(data, layout).sum(axis=0)
        return self._loss(coef, layout, data, np.arange(data.n_sequences), empirical)

    def n_weights(
        self, symbols: Sequence[np.ndarray], continuous: Sequence[np.ndarray] | None = None
    ) -> int:
        """Length of the flat weight vector for data shaped like ``symbols``."""
        return self._layout(self._prepare(symbols, None, continuous)).size

    def fit_prepared(
        self,
        data: ChainData,
        seq_ids: np.ndarray,
        empirical: np.ndarray,
        x0: np.ndarray | None = None,
        pool: ThreadPoolExecutor | None = None,
        memory: CurvatureMemory | None = None,
    ) -> LinearChainCRF:
        """Train on already validated data (the leave-one-out driver's entry point).

        Parameters
        ----------
        data : ChainData
            Validated, labeled batch of all sequences.
        seq_ids : int array, shape (n_train,)
            The sequences to train on.
        empirical : array, shape (n_weights,)
            Their summed empirical feature counts.
        x0 : array, shape (n_weights,), optional
            Starting weights (zeros when omitted).
        pool : ThreadPoolExecutor, optional
            Threads to split each evaluation over (default: a private pool of ``n_jobs``).
        memory : CurvatureMemory, optional
            L-BFGS curvature to start from (e.g. ``curvature_`` of a fit near ``x0``).
        """
        layout = self._layout(data)
        seq_ids = np.asarray(seq_ids, dtype=np.int64)
        if x0 is None:
            x0 = np.zeros(layout.size)
        lengths = np.diff(data.starts)[seq_ids]
        n_groups = self.n_jobs if pool is None else pool._max_workers
        groups = split_balanced(seq_ids, lengths, n_groups)
        own_pool = pool is None and len(groups) > 1
        if own_pool:
            pool = ThreadPoolExecutor(len(groups))

        def objective(w: np.ndarray) -> tuple[float, np.ndarray]:
            return self._loss(w, layout, data, seq_ids, empirical, pool, groups)

        try:
            result = _minimize_lbfgs(
                objective,
                x0,
                max_iter=self.max_iter,
                ftol=self.tol,
                gtol=1e-6,
                n_corrections=self.n_corrections,
                memory=memory,
            )
        finally:
            if own_pool:
                pool.shutdown()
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

    # ------------------------------------------------------------------ public API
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
        if not self.warm_start:
            for name in ("n_symbols_", "n_continuous_"):
                self.__dict__.pop(name, None)
        data = self._prepare(symbols, labels, continuous)
        layout = self._layout(data)
        empirical = self.empirical_counts(data, layout).sum(axis=0)
        x0 = memory = None
        previous = getattr(self, "coef_", None)
        if self.warm_start and previous is not None and previous.shape == (layout.size,):
            x0, memory = previous, self.curvature_
        return self.fit_prepared(data, np.arange(data.n_sequences), empirical, x0, memory=memory)

    def _check_fitted(self) -> None:
        if not hasattr(self, "coef_"):
            raise ValueError("this LinearChainCRF is not fitted yet: call fit first")

    def _marginals_prepared(self, data: ChainData) -> np.ndarray:
        marginals = np.zeros((data.n_total, self.n_states))
        self._expectations(
            self.coef_,
            self.layout_,
            data,
            np.arange(data.n_sequences),
            want_counts=False,
            marginals=marginals,
        )
        return marginals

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
        data = self._prepare(symbols, None, continuous)
        return data.split(self._marginals_prepared(data))

    def predict_prepared(self, data: ChainData, method: str = "marginal") -> list[np.ndarray]:
        """Labels for already validated data; see :meth:`predict`."""
        topo = self.topology_
        state, trans, obs, cont = self.layout_.unpack(self.coef_)
        trans_scores = topo.masked(trans)
        if method == "marginal":
            marginals = data.split(self._marginals_prepared(data))
            if not topo.banded:
                return [m.argmax(axis=1) for m in marginals]
            # Max-expected-accuracy path: the admissible path with the most expected correct
            # labels (plain per-step argmax could step backwards).
            no_obs = np.zeros((0, self.n_states, topo.n_succ))
            zero_trans = np.where(np.isfinite(trans_scores), 0.0, -np.inf)
            out = []
            for m, sym in zip(marginals, data.split(data.symbols), strict=True):
                path, _ = chain_viterbi(
                    m, zero_trans, no_obs, sym, topo.banded, topo.force_start, topo.force_end
                )
                out.append(path)
            return out
        if method == "viterbi":
            out = []
            for n in range(data.n_sequences):
                lo, hi = data.starts[n], data.starts[n + 1]
                sym = data.symbols[lo:hi]
                emission = state[sym].sum(axis=1)
                if self.layout_.n_continuous:
                    emission += data.continuous[lo:hi] @ cont
                path, score = chain_viterbi(
                    emission,
                    trans_scores,
                    obs,
                    sym,
                    topo.banded,
                    topo.force_start,
                    topo.force_end,
                )
                if not np.isfinite(score):
                    raise FloatingPointError(f"sequence {n}: no feasible state path")
                out.append(path)
            return out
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
        return self.predict_prepared(self._prepare(symbols, None, continuous), method)

    def log_likelihood(
        self,
        symbols: Sequence[np.ndarray],
        labels: Sequence[np.ndarray],
        continuous: Sequence[np.ndarray] | None = None,
    ) -> float:
        """Sum over sequences of log p(labels | symbols), without the L2 term."""
        self._check_fitted()
        data = self._prepare(symbols, labels, continuous)
        empirical = self.empirical_counts(data, self.layout_).sum(axis=0)
        log_z, _ = self._expectations(
            self.coef_, self.layout_, data, np.arange(data.n_sequences), want_counts=False
        )
        return float(self.coef_ @ empirical - log_z)

    def score(
        self,
        symbols: Sequence[np.ndarray],
        labels: Sequence[np.ndarray],
        continuous: Sequence[np.ndarray] | None = None,
        method: str = "marginal",
    ) -> float:
        """Mean over sequences of the classification rate (paper eq. 14), in 0..1."""
        predicted = self.predict(symbols, continuous, method=method)
        data = self._prepare(symbols, labels, continuous)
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
        if not self.observation_transitions:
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
