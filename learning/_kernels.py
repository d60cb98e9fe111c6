"""Compiled chain recursions shared by the CRF and the HMM.

Both models are a chain of ``n_states`` labels whose log-potentials are

* a per-step emission score ``sum_f W[o_t^f, j] + sum_u x_t(u) C[u, j]``, and
* a transition score ``A[i, k] + sum_f Q[o_t^f, i, k]`` for the move from state ``i`` at
  ``t - 1`` to the ``k``-th successor of ``i`` at ``t``.

The successor list is where the left-right topology pays: with ``banded`` the ``k``-th
successor of ``i`` is ``i + k`` (``k = 0 .. max_jump``), so every recursion costs
O(T·S·(max_jump+1)) instead of O(T·S²); without it the ``k``-th successor is state ``k`` (the
full, unconstrained chain). Symbols arrive already offset into one stacked table of all
features (row ``r`` of ``W`` / ``Q``), so one gather per feature builds a step's scores.

For the HMM the same code runs with ``W = log B`` and ``A = log transmat``: log Z is then the
log-likelihood and the expected counts are the Baum–Welch sufficient statistics.

Arguments travel in small named tuples, which numba compiles to plain structs:
:class:`ChainWeights` (``W``, ``C``, ``A``, ``Q``; the expected counts have the same shapes and
use the same type), :class:`ChainBatch` (the concatenated sequences) and :class:`ChainFlags`
(topology). One sequence runs through one of three passes: the fused left-right pass (the hot
path: banded, no observation-dependent transitions), the general scaled pass, and the exact
log-space pass that takes over when scaled messages underflow. The emission potentials and the
per-step bookkeeping of marginals and counts are one function each, shared by the passes.

numba rather than vectorized numpy: the recursions are sequential in time, so numpy would pay
one interpreter round trip per time step (tens of thousands per objective evaluation). The
kernels release the GIL so several evaluations can run on threads at once.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, uint64

__all__ = ["ChainBatch", "ChainFlags", "ChainWeights", "chain_expectations", "chain_viterbi"]

# Below this a product of per-feature potentials is recomputed in log space (underflow guard).
_TINY = 1e-200

# Reassociation and contraction only (no nnan/ninf/afn): sums may be vectorized and FMAs used,
# which moves results by rounding (~1e-16 relative); exp, log, inf and nan keep their meaning.
_VECTOR_MATH = {"reassoc", "contract", "nsz", "arcp"}

# The running product of forward scales is turned into a log only when it leaves this range.
_SCALE_FLUSH = 1e-200


class ChainWeights(NamedTuple):
    """Weights of the chain's features, or expected counts of the same shapes.

    Attributes
    ----------
    state : array, shape (n_rows, n_states)
        Emission weights, one row per (feature, symbol) of the stacked table.
    continuous : array, shape (n_continuous, n_states)
        Weights of continuous state features (``n_continuous`` may be 0).
    trans : array, shape (n_states, n_succ)
        Transition weights; ``-inf`` forbids a move.
    obs_trans : array, shape (n_rows or 0, n_states, n_succ)
        Observation-dependent transition weights (empty: none).
    """

    state: np.ndarray
    continuous: np.ndarray
    trans: np.ndarray
    obs_trans: np.ndarray


class ChainBatch(NamedTuple):
    """Sequences concatenated into one batch.

    Attributes
    ----------
    symbols : int32 array, shape (n_total, n_features)
        Stacked-table row of every step's symbol per feature.
    continuous : array, shape (n_total, n_continuous)
    starts : int64 array, shape (n_sequences + 1,)
        Sequence ``n`` occupies rows ``starts[n]:starts[n + 1]``.
    """

    symbols: np.ndarray
    continuous: np.ndarray
    starts: np.ndarray


class ChainFlags(NamedTuple):
    """Topology: left-right successors; start in state 0; end in the last state."""

    banded: bool
    force_start: bool
    force_end: bool


class _Potentials(NamedTuple):
    """exp-shifted weights of one call, in the layouts the passes read.

    ``exp_w = exp(W - row_shift)`` per row; transitions in "edge" layout (banded
    ``(n_succ, n_states)`` with ``[k, i]`` for the move i -> i + k, so the recursions run over
    contiguous memory; full ``(n_states, n_states)``), ``fwd_trans`` the banded edges by target
    state, ``edge_obs`` the observation-dependent ones, each with its log shift.
    """

    exp_w: np.ndarray
    row_shift: np.ndarray
    edge_trans: np.ndarray
    fwd_trans: np.ndarray
    trans_shift: float
    edge_obs: np.ndarray
    obs_shift: np.ndarray
    valid: np.ndarray


def chain_expectations(weights, batch, seq_ids, flags, counts, marginals, want_counts):
    """Scaled forward–backward over the selected sequences of a concatenated batch.

    Parameters
    ----------
    weights : ChainWeights
    batch : ChainBatch
    seq_ids : int64 array, shape (n_selected,)
        Which sequences to process.
    flags : ChainFlags
    counts : ChainWeights
        Expected feature counts, accumulated (``+=``) when ``want_counts``; same shapes as
        ``weights``.
    marginals : array, shape (n_total, n_states) or (0, n_states)
        If not empty, receives p(s_t = j | O) for the selected sequences' rows.
    want_counts : bool

    Returns
    -------
    log_z : float
        Sum of log partition functions; ``nan`` when some sequence has no feasible path,
        in which case the outputs are incomplete.

    Notes
    -----
    Two compiled kernels, chosen here rather than inside one: the left-right chain without
    observation-dependent transitions (every CRF and HMM the pipeline fits) runs the fused pass
    only, and a sequence whose scaled messages underflow is redone by the general kernel in log
    space. numba compiles a kernel on its first call, so a fresh install compiles only what a
    learn uses: the general kernel (the scaled and the log-space passes, ~8 of the ~18 CPU
    seconds the one kernel took) only for another topology or an underflow.
    """
    if flags.banded and weights.obs_trans.shape[0] == 0:
        failed = np.zeros(seq_ids.shape[0], dtype=np.bool_)
        log_z = _fused_expectations(
            weights, batch, seq_ids, flags, counts, marginals, want_counts, failed
        )
        if failed.any():
            log_z += _general_expectations(
                weights, batch, seq_ids[failed], flags, counts, marginals, want_counts, True
            )
        return log_z
    return _general_expectations(
        weights, batch, seq_ids, flags, counts, marginals, want_counts, False
    )


@njit(cache=True, nogil=True, fastmath=False)
def _fused_expectations(weights, batch, seq_ids, flags, counts, marginals, want_counts, failed):
    """:func:`chain_expectations` by the fused left-right pass; ``failed[i]`` set (and
    nothing of it counted) for each selected sequence whose scaled pass underflowed."""
    pot = _potentials(weights, flags.banded)
    n_states = weights.state.shape[1]
    starts = batch.starts
    max_steps = 0
    for n in seq_ids:
        max_steps = max(max_steps, starts[n + 1] - starts[n])
    pad = pot.fwd_trans.shape[0] - 1
    psi_buf = np.empty((max_steps, n_states))
    alpha_buf = np.empty((max_steps, pad + n_states))
    work = np.zeros((6, n_states + pad))
    trans_acc = np.zeros(pot.edge_trans.shape)
    total = _zeros_like_counts(counts, pot)
    seq = _zeros_like_counts(counts, pot)
    # The fused pass accumulates its move terms here; they become counts times the potentials.
    fused_counts = ChainWeights(seq.state, seq.continuous, trans_acc, seq.obs_trans)
    log_z_total = 0.0
    for i in range(seq_ids.shape[0]):
        n = seq_ids[i]
        t0 = starts[n]
        # Counts go to per-sequence buffers first, so a failed pass leaves no trace.
        if want_counts:
            _clear_counts(seq)
            trans_acc[:] = 0.0
        log_z = _banded_sequence(
            t0, starts[n + 1] - t0, pot, weights, batch, flags, psi_buf, alpha_buf, work,
            fused_counts, marginals, want_counts,
        )  # fmt: skip
        if np.isnan(log_z):
            failed[i] = True
            continue
        log_z_total += log_z
        if want_counts:
            _multiply_into(seq.trans, pot.edge_trans, trans_acc)
            _add_to(total.state, seq.state)
            _add_to(total.continuous, seq.continuous)
            _add_to(total.trans, seq.trans)
    if want_counts:
        _finish_counts(counts, total, pot, 0, flags.banded)
    return log_z_total


@njit(cache=True, nogil=True, fastmath=False)
def _general_expectations(
    weights, batch, seq_ids, flags, counts, marginals, want_counts, log_space_only
):
    """:func:`chain_expectations` by the general scaled pass, redone in log space where it
    underflows (``log_space_only``: in log space from the start, for the fused kernel's
    failures)."""
    pot = _potentials(weights, flags.banded)
    n_obs = pot.edge_obs.shape[0]
    starts = batch.starts
    total = _zeros_like_counts(counts, pot)
    seq = _zeros_like_counts(counts, pot)
    log_z_total = 0.0
    for n in seq_ids:
        t0 = starts[n]
        n_steps = starts[n + 1] - t0
        log_z = np.nan
        # Counts go to per-sequence buffers first, so a failed scaled pass leaves no trace.
        for attempt in range(1 if log_space_only else 0, 2):
            if want_counts:
                _clear_counts(seq)
            if attempt == 0:
                log_z = _scaled_sequence(
                    t0, n_steps, pot, weights, batch, flags, seq, marginals, want_counts
                )
            else:
                # Potentials beyond the double range within one step: redo it in log space.
                log_z = _log_space_sequence(
                    t0, n_steps, weights, pot.valid, batch, flags, seq, marginals, want_counts
                )
            if not np.isnan(log_z):
                break
        if np.isnan(log_z):
            return np.nan
        log_z_total += log_z
        if want_counts:
            _add_to(total.state, seq.state)
            _add_to(total.continuous, seq.continuous)
            _add_to(total.trans, seq.trans)
            for r in range(n_obs):
                _add_to(total.obs_trans[r], seq.obs_trans[r])
    if want_counts:
        _finish_counts(counts, total, pot, n_obs, flags.banded)
    return log_z_total


@njit(cache=True, nogil=True)
def _finish_counts(counts, total, pot, n_obs, banded):
    """Add the accumulated counts (transitions in edge layout) to ``counts``."""
    _add_to(counts.state, total.state)
    _add_to(counts.continuous, total.continuous)
    _add_from_edges(counts.trans, total.trans, pot.valid, banded)
    for r in range(n_obs):
        _add_from_edges(counts.obs_trans[r], total.obs_trans[r], pot.valid, banded)


@njit(cache=True, nogil=True)
def _potentials(weights, banded):
    """The :class:`_Potentials` of ``weights``: exp(W - rowmax) once per call, so a step's
    emission potential is a product over features instead of ``n_states`` exponentials."""
    state_w = weights.state
    n_rows, n_states = state_w.shape
    n_succ = weights.trans.shape[1]
    n_obs = weights.obs_trans.shape[0]
    valid = _valid_moves(n_states, n_succ, banded)
    row_shift = np.empty(n_rows)
    exp_w = np.empty((n_rows, n_states))
    for r in range(n_rows):
        m = -np.inf
        for j in range(n_states):
            m = max(m, state_w[r, j])
        row_shift[r] = m if np.isfinite(m) else 0.0
        for j in range(n_states):
            exp_w[r, j] = np.exp(state_w[r, j] - row_shift[r])
    trans_shift = _max_valid(weights.trans, valid)
    edge_shape = (n_succ, n_states) if banded else (n_states, n_succ)
    edge_trans = np.zeros(edge_shape)
    _to_edges(weights.trans, valid, banded, trans_shift, edge_trans)
    obs_shift = np.zeros(n_obs)
    edge_obs = np.zeros((n_obs, edge_shape[0], edge_shape[1]))
    for r in range(n_obs):
        obs_shift[r] = _max_valid(weights.obs_trans[r], valid)
        _to_edges(weights.obs_trans[r], valid, banded, obs_shift[r], edge_obs[r])
    fwd_trans = _shifted_edges(edge_trans) if banded else edge_trans
    return _Potentials(
        exp_w, row_shift, edge_trans, fwd_trans, trans_shift, edge_obs, obs_shift, valid
    )


@njit(cache=True, nogil=True)
def _zeros_like_counts(counts, pot):
    """Count buffers: state and continuous as ``counts``, transitions in edge layout."""
    return ChainWeights(
        np.zeros(counts.state.shape),
        np.zeros(counts.continuous.shape),
        np.zeros(pot.edge_trans.shape),
        np.zeros(pot.edge_obs.shape),
    )


@njit(cache=True, nogil=True)
def _clear_counts(counts):
    counts.state[:] = 0.0
    counts.continuous[:] = 0.0
    counts.trans[:] = 0.0
    counts.obs_trans[:] = 0.0


@njit(cache=True, nogil=True)
def _valid_moves(n_states, n_succ, banded):
    valid = np.zeros((n_states, n_succ), np.bool_)
    for i in range(n_states):
        for k in range(n_succ):
            valid[i, k] = (i + k < n_states) if banded else True
    return valid


@njit(cache=True, nogil=True)
def _max_valid(weights, valid):
    m = -np.inf
    for i in range(weights.shape[0]):
        for k in range(weights.shape[1]):
            if valid[i, k]:
                m = max(m, weights[i, k])
    return m if np.isfinite(m) else 0.0


@njit(cache=True, nogil=True)
def _to_edges(weights, valid, banded, shift, out):
    """Write exp(weights - shift) into ``out`` (zeros) in edge layout; forbidden moves stay 0.

    Filling a given array rather than returning one that the caller assigns to a slice: the
    slice assignment's shape check compiled numba's error-message formatting (~4 CPU s).
    """
    n_states, n_succ = weights.shape
    for i in range(n_states):
        for k in range(n_succ):
            if valid[i, k]:
                v = np.exp(weights[i, k] - shift)
                if banded:
                    out[k, i] = v
                else:
                    out[i, k] = v


@njit(cache=True, nogil=True)
def _shifted_edges(edges):
    """Banded edges by target state: ``out[k, j] = edges[k, j - k]`` (0 for j < k)."""
    out = np.zeros(edges.shape)
    for k in range(edges.shape[0]):
        for j in range(k, edges.shape[1]):
            out[k, j] = edges[k, j - k]
    return out


@njit(cache=True, nogil=True)
def _multiply_into(out, a, b):
    for x in range(out.shape[0]):
        for y in range(out.shape[1]):
            out[x, y] = a[x, y] * b[x, y]


@njit(cache=True, nogil=True)
def _add_from_edges(counts, edges, valid, banded):
    for i in range(counts.shape[0]):
        for k in range(counts.shape[1]):
            if valid[i, k]:
                counts[i, k] += edges[k, i] if banded else edges[i, k]


@njit(cache=True, nogil=True)
def _mul_sum(a, b, out):
    """out = a * b elementwise; returns sum(out). Four partial sums: the per-step reductions
    sit on the recursion's critical path, and a single accumulator serializes them."""
    n = a.shape[0]
    s0 = s1 = s2 = s3 = 0.0
    j = 0
    while j + 4 <= n:
        v0 = a[j] * b[j]
        v1 = a[j + 1] * b[j + 1]
        v2 = a[j + 2] * b[j + 2]
        v3 = a[j + 3] * b[j + 3]
        out[j] = v0
        out[j + 1] = v1
        out[j + 2] = v2
        out[j + 3] = v3
        s0 += v0
        s1 += v1
        s2 += v2
        s3 += v3
        j += 4
    while j < n:
        v0 = a[j] * b[j]
        out[j] = v0
        s0 += v0
        j += 1
    return (s0 + s1) + (s2 + s3)


@njit(cache=True, nogil=True)
def _scale(a, factor):
    for j in range(a.shape[0]):
        a[j] *= factor


@njit(cache=True, nogil=True)
def _copy_into(target, values):
    # A loop, not ``target[:, :] = values``: an array-to-slice assignment's shape check
    # compiles numba's error-message formatting (~4 CPU s on a fresh cache).
    for a in range(target.shape[0]):
        for b in range(target.shape[1]):
            target[a, b] = values[a, b]


@njit(cache=True, nogil=True)
def _add_to(target, values):
    for a in range(target.shape[0]):
        for b in range(target.shape[1]):
            target[a, b] += values[a, b]


@njit(cache=True, nogil=True)
def _multiply_by(target, values):
    for a in range(target.shape[0]):
        for b in range(target.shape[1]):
            target[a, b] *= values[a, b]


# The two per-step helpers below are inlined into each pass (numba IR inlining): the pass's
# own fastmath flags then apply to them, and the hot loops compile as if written in place.
@njit(cache=True, nogil=True, inline="always")
def _emission_potentials(psi, logs, t0, n_steps, pot, weights, batch, log_z):
    """psi[t, j] ∝ exp(emission score of state j at step t), for the steps of one sequence.

    Returns ``log_z`` plus the log shifts taken out, or ``nan`` when a step has no state with
    a finite score. ``logs`` is scratch of ``n_states``.
    """
    exp_w, row_shift = pot.exp_w, pot.row_shift
    state_w, cont_w = weights.state, weights.continuous
    symbols, continuous = batch.symbols, batch.continuous
    n_states = exp_w.shape[1]
    n_features = symbols.shape[1]
    n_cont = cont_w.shape[0]
    for t in range(n_steps):
        row = t0 + t
        r = symbols[row, 0]
        shift = row_shift[r]
        for j in range(n_states):
            psi[t, j] = exp_w[r, j]
        for f in range(1, n_features):
            r = symbols[row, f]
            shift += row_shift[r]
            for j in range(n_states):
                psi[t, j] *= exp_w[r, j]
        mass = 0.0
        for j in range(n_states):
            mass += psi[t, j]
        if mass < _TINY:
            # Features disagree too strongly for the product: redo this step in logs.
            for j in range(n_states):
                logs[j] = 0.0
            for f in range(n_features):
                r = symbols[row, f]
                for j in range(n_states):
                    logs[j] += state_w[r, j]
            shift = -np.inf
            for j in range(n_states):
                shift = max(shift, logs[j])
            if not np.isfinite(shift):
                return np.nan
            for j in range(n_states):
                psi[t, j] = np.exp(logs[j] - shift)
        if n_cont > 0:
            for j in range(n_states):
                logs[j] = 0.0
            for u in range(n_cont):
                x = continuous[row, u]
                for j in range(n_states):
                    logs[j] += x * cont_w[u, j]
            m = -np.inf
            for j in range(n_states):
                m = max(m, logs[j])
            shift += m
            for j in range(n_states):
                psi[t, j] *= np.exp(logs[j] - m)
        log_z += shift
    return log_z


@njit(cache=True, nogil=True, inline="always")
def _record_step(counts, marginals, batch, row, gamma, g, want_counts):
    """Store the marginals ``gamma[g, :n_states]`` of step ``row`` and add its state-feature
    counts (``gamma`` may be a wider work array)."""
    n_states = counts.state.shape[1]
    if marginals.shape[0] > 0:
        for j in range(n_states):
            marginals[row, j] = gamma[g, j]
    if want_counts:
        for f in range(batch.symbols.shape[1]):
            r = batch.symbols[row, f]
            for j in range(n_states):
                counts.state[r, j] += gamma[g, j]
        for u in range(counts.continuous.shape[0]):
            x = batch.continuous[row, u]
            for j in range(n_states):
                counts.continuous[u, j] += x * gamma[g, j]


@njit(cache=True, nogil=True, fastmath=False)
def _scaled_sequence(t0, n_steps, pot, weights, batch, flags, counts, marginals, want_counts):
    """Forward–backward of one sequence with normalized messages; ``nan`` on underflow.

    Any topology, observation-dependent transitions included. Transition arrays and counts
    are in edge layout (see :class:`_Potentials`).
    """
    banded, force_start, force_end = flags
    edge_trans, edge_obs = pot.edge_trans, pot.edge_obs
    symbols = batch.symbols
    n_states = pot.exp_w.shape[1]
    n_succ = edge_trans.shape[0] if banded else n_states
    n_features = symbols.shape[1]
    has_obs = edge_obs.shape[0] > 0
    want_marginals = marginals.shape[0] > 0
    psi = np.empty((n_steps, n_states))
    alpha = np.empty((n_steps, n_states))
    logs = np.empty(n_states)
    log_z = (n_steps - 1) * pot.trans_shift
    log_z = _emission_potentials(psi, logs, t0, n_steps, pot, weights, batch, log_z)
    if np.isnan(log_z):
        return np.nan

    # Per-step transition potentials when transitions depend on the observation.
    if has_obs:
        trans_t = np.empty((n_steps, edge_trans.shape[0], edge_trans.shape[1]))
        for t in range(1, n_steps):
            step = trans_t[t]
            _copy_into(step, edge_trans)
            for f in range(n_features):
                r = symbols[t0 + t, f]
                log_z += pot.obs_shift[r]
                _multiply_by(step, edge_obs[r])
    else:
        trans_t = np.empty((0, edge_trans.shape[0], edge_trans.shape[1]))

    # Forward pass, normalized at every step.
    total = 0.0
    for j in range(n_states):
        a = psi[0, j] if (j == 0 or not force_start) else 0.0
        alpha[0, j] = a
        total += a
    if not total > 0.0:
        return np.nan
    _scale(alpha[0], 1.0 / total)
    log_z += np.log(total)
    for t in range(1, n_steps):
        trans = trans_t[t] if has_obs else edge_trans
        prev = alpha[t - 1]
        cur = alpha[t]
        if banded:
            first = trans[0]
            for j in range(n_states):
                cur[j] = prev[j] * first[j]
            for k in range(1, n_succ):
                moves = trans[k]
                for j in range(k, n_states):
                    cur[j] += prev[j - k] * moves[j - k]
        else:
            cur[:] = 0.0
            for i in range(n_states):
                a = prev[i]
                moves = trans[i]
                for j in range(n_states):
                    cur[j] += a * moves[j]
        total = _mul_sum(cur, psi[t], cur)
        if not total > 0.0:
            return np.nan
        _scale(cur, 1.0 / total)
        log_z += np.log(total)
    last = n_steps - 1
    end_mass = alpha[last, n_states - 1] if force_end else 1.0
    if not end_mass > 0.0:
        return np.nan
    log_z += np.log(end_mass)
    if not (want_counts or want_marginals):
        return log_z

    # Backward pass fused with the expected counts; two beta rows are kept. Betas get their
    # own per-step normalization (max 1) instead of the forward scales: with sharp weights,
    # forward-scaled betas of states the past rules out overflow.
    beta = np.zeros(n_states)
    below = np.empty(n_states)
    tmp = np.empty(n_states)
    gammas = np.empty((1, n_states))
    gamma = gammas[0]
    weight = np.empty(n_states)
    pair = np.zeros(edge_trans.shape)
    for j in range(n_states):
        beta[j] = 1.0 if (j == n_states - 1 or not force_end) else 0.0
    norm = 0.0
    for j in range(n_states):
        gamma[j] = alpha[last, j] * beta[j]
        norm += gamma[j]
    for t in range(last, -1, -1):
        row = t0 + t
        _scale(gamma, 1.0 / norm)
        _record_step(counts, marginals, batch, row, gammas, 0, want_counts)
        if t == 0:
            break
        # beta_{t-1}(i) ∝ sum_k M_t(i, k) psi_t(j) beta_t(j); the pairwise marginal
        # xi_t(i, k) ∝ alpha_{t-1}(i) * (that summand), normalized by
        # sum_i alpha_{t-1}(i) beta_{t-1}(i).
        trans = trans_t[t] if has_obs else edge_trans
        _mul_sum(psi[t], beta, tmp)
        if banded:
            for i in range(n_states):
                v = trans[0, i] * tmp[i]
                pair[0, i] = v
                below[i] = v
            for k in range(1, n_succ):
                for i in range(n_states - k):
                    v = trans[k, i] * tmp[i + k]
                    pair[k, i] = v
                    below[i] += v
        else:
            for i in range(n_states):
                _mul_sum(trans[i], tmp, pair[i])
            below[:] = 0.0
            for i in range(n_states):
                row_pair = pair[i]
                s = 0.0
                for j in range(n_states):
                    s += row_pair[j]
                below[i] = s
        norm = _mul_sum(alpha[t - 1], below, gamma)
        if not norm > 0.0:
            return np.nan
        if want_counts:
            inv = 1.0 / norm
            for i in range(n_states):
                weight[i] = alpha[t - 1, i] * inv
            if banded:
                for k in range(n_succ):
                    for i in range(n_states - k):
                        pair[k, i] *= weight[i]
            else:
                for i in range(n_states):
                    for j in range(n_states):
                        pair[i, j] *= weight[i]
            _add_to(counts.trans, pair)
            if has_obs:
                for f in range(n_features):
                    _add_to(counts.obs_trans[symbols[row, f]], pair)
        peak = 0.0
        for i in range(n_states):
            peak = max(peak, below[i])
        inv = 1.0 / peak
        for i in range(n_states):
            beta[i] = below[i] * inv
    return log_z


@njit(cache=True, nogil=True, fastmath=_VECTOR_MATH)
def _banded_sequence(
    t0, n_steps, pot, weights, batch, flags, psi, alpha, work, counts, marginals, want_counts
):
    """Left-right forward–backward of one sequence, fused and vectorizable; ``nan`` on underflow.

    The hot path (banded, no observation-dependent transitions). Moves are stored twice:
    ``bwd_trans[k, i]`` for i → i + k and ``fwd_trans[k, j]`` for j - k → j (0 outside the
    chain), so both recursions are plain loops over states. ``alpha`` rows carry ``n_succ - 1``
    leading zeros for the shifted reads. Alphas are normalized per step (the scales multiply
    into a running product, logged rarely), betas by their sum. ``counts.trans[k, i]`` receives
    sum_t alpha_{t-1}(i) psi_t(i+k) beta_t(i+k) / norm_t; the expected move count is that
    times ``bwd_trans[k, i]`` (the caller's job). ``psi``, ``alpha`` and ``work`` are the
    caller's buffers, at least ``n_steps`` rows long.
    """
    force_start, force_end = flags.force_start, flags.force_end
    fwd_trans, bwd_trans = pot.fwd_trans, pot.edge_trans
    trans_acc = counts.trans
    n_states = pot.exp_w.shape[1]
    n_succ = fwd_trans.shape[0]
    pad = n_succ - 1
    want_marginals = marginals.shape[0] > 0
    # work rows: 0 logs, 1 psi_t * beta_t (zeros past the last state), 2 below, 3 beta,
    # 4 scaled alpha, 5 gamma. Rows of 2-D arrays are indexed, not sliced: a view per step
    # costs reference counting in the innermost loop.
    for j in range(n_states, work.shape[1]):
        work[1, j] = 0.0
    log_z = (n_steps - 1) * pot.trans_shift
    log_z = _emission_potentials(psi, work[0], t0, n_steps, pot, weights, batch, log_z)
    if np.isnan(log_z):
        return np.nan

    # Forward pass.
    for t in range(n_steps):
        for j in range(pad):
            alpha[t, j] = 0.0
    total = 0.0
    for j in range(n_states):
        v = psi[0, j] if (j == 0 or not force_start) else 0.0
        alpha[0, pad + j] = v
        total += v
    if not total > 0.0:
        return np.nan
    inv = 1.0 / total
    for j in range(n_states):
        alpha[0, pad + j] *= inv
    log_z += np.log(total)
    product = 1.0
    for t in range(1, n_steps):
        # Unsigned column indices: numba then skips its negative-index wraparound, which
        # would keep these loops from vectorizing.
        for j in range(n_states):
            col = uint64(pad + j)
            alpha[t, col] = fwd_trans[0, j] * alpha[t - 1, col]
        for k in range(1, n_succ):
            for j in range(n_states):
                col = uint64(pad + j)
                alpha[t, col] += fwd_trans[k, j] * alpha[t - 1, uint64(pad + j - k)]
        total = 0.0
        for j in range(n_states):
            col = uint64(pad + j)
            v = alpha[t, col] * psi[t, j]
            alpha[t, col] = v
            total += v
        if not total > 0.0:
            return np.nan
        inv = 1.0 / total
        for j in range(n_states):
            alpha[t, uint64(pad + j)] *= inv
        if total < _SCALE_FLUSH:
            log_z += np.log(total)
        else:
            product *= total
            if product < _SCALE_FLUSH or product > 1.0 / _SCALE_FLUSH:
                log_z += np.log(product)
                product = 1.0
    log_z += np.log(product)
    last = n_steps - 1
    end_mass = alpha[last, pad + n_states - 1] if force_end else 1.0
    if not end_mass > 0.0:
        return np.nan
    log_z += np.log(end_mass)
    if not (want_counts or want_marginals):
        return log_z

    # Backward pass fused with the expected counts. gamma_{t-1} and the pairwise terms come
    # from alpha_{t-1}, psi_t, beta_t, normalized by sum_i alpha_{t-1}(i) beta_{t-1}(i), so
    # neither alpha's nor beta's scale matters.
    norm = 0.0
    for j in range(n_states):
        b = 1.0 if (j == n_states - 1 or not force_end) else 0.0
        work[3, j] = b
        work[5, j] = alpha[last, uint64(pad + j)] * b
        norm += work[5, j]
    inv = 1.0 / norm
    for j in range(n_states):
        work[5, j] *= inv
    for t in range(last, -1, -1):
        _record_step(counts, marginals, batch, t0 + t, work, 5, want_counts)
        if t == 0:
            break
        for j in range(n_states):
            work[1, j] = psi[t, j] * work[3, j]
        for i in range(n_states):
            work[2, i] = bwd_trans[0, i] * work[1, i]
        for k in range(1, n_succ):
            for i in range(n_states):
                work[2, i] += bwd_trans[k, i] * work[1, uint64(i + k)]
        norm = 0.0
        mass = 0.0
        for i in range(n_states):
            b = work[2, i]
            norm += alpha[t - 1, uint64(pad + i)] * b
            mass += b
        # A near-zero beta sum would overflow 1 / mass into inf (then nan counts with a finite
        # log Z): leave such a sequence to the exact log-space fallback.
        if not (norm > _TINY and mass > _TINY):
            return np.nan
        inv = 1.0 / norm
        for i in range(n_states):
            a = alpha[t - 1, uint64(pad + i)] * inv
            work[4, i] = a
            work[5, i] = a * work[2, i]
        if want_counts:
            for k in range(n_succ):
                for i in range(n_states):
                    trans_acc[k, i] += work[4, i] * work[1, uint64(i + k)]
        inv = 1.0 / mass
        for i in range(n_states):
            work[3, i] = work[2, i] * inv
    return log_z


@njit(cache=True, nogil=True)
def _fill_log_moves(log_m, trans_w, obs_trans_w, valid, symbols, row):
    """Log-potentials of the moves into step ``row`` (log-space fallback)."""
    for i in range(log_m.shape[0]):
        for k in range(log_m.shape[1]):
            if not valid[i, k]:
                log_m[i, k] = -np.inf
                continue
            v = trans_w[i, k]
            if obs_trans_w.shape[0] > 0:
                for f in range(symbols.shape[1]):
                    v += obs_trans_w[symbols[row, f], i, k]
            log_m[i, k] = v


@njit(cache=True, nogil=True, fastmath=False)
def _log_space_sequence(t0, n_steps, weights, valid, batch, flags, counts, marginals, want_counts):
    """Log-space forward–backward of one sequence (slow, any weight magnitude).

    The fallback of the scaled passes; ``nan`` only when no admissible path exists. Counts in
    edge layout, as the scaled passes write them.
    """
    banded, force_start, force_end = flags
    state_w, cont_w = weights.state, weights.continuous
    trans_w, obs_trans_w = weights.trans, weights.obs_trans
    symbols, continuous = batch.symbols, batch.continuous
    n_states = state_w.shape[1]
    n_succ = trans_w.shape[1]
    n_features = symbols.shape[1]
    n_cont = cont_w.shape[0]
    has_obs_trans = obs_trans_w.shape[0] > 0
    want_marginals = marginals.shape[0] > 0
    log_psi = np.zeros((n_steps, n_states))
    for t in range(n_steps):
        for f in range(n_features):
            r = symbols[t0 + t, f]
            for j in range(n_states):
                log_psi[t, j] += state_w[r, j]
        for u in range(n_cont):
            x = continuous[t0 + t, u]
            for j in range(n_states):
                log_psi[t, j] += x * cont_w[u, j]
    # Transition log-potentials of step t (into t), rebuilt per step: memory O(S·K).
    log_m = np.empty((n_states, n_succ))

    log_alpha = np.full((n_steps, n_states), -np.inf)
    log_beta = np.full((n_steps, n_states), -np.inf)
    peak = np.empty(n_states)
    total = np.empty(n_states)
    for j in range(n_states):
        if j == 0 or not force_start:
            log_alpha[0, j] = log_psi[0, j]
    for t in range(1, n_steps):
        _fill_log_moves(log_m, trans_w, obs_trans_w, valid, symbols, t0 + t)
        peak[:] = -np.inf
        total[:] = 0.0
        for i in range(n_states):
            for k in range(n_succ):
                j = (i + k if banded else k) if valid[i, k] else -1
                if j >= 0 and log_alpha[t - 1, i] + log_m[i, k] > peak[j]:
                    peak[j] = log_alpha[t - 1, i] + log_m[i, k]
        for i in range(n_states):
            for k in range(n_succ):
                j = (i + k if banded else k) if valid[i, k] else -1
                if j >= 0 and peak[j] > -np.inf:
                    total[j] += np.exp(log_alpha[t - 1, i] + log_m[i, k] - peak[j])
        for j in range(n_states):
            if peak[j] > -np.inf:
                log_alpha[t, j] = peak[j] + np.log(total[j]) + log_psi[t, j]
    last = n_steps - 1
    for j in range(n_states):
        if j == n_states - 1 or not force_end:
            log_beta[last, j] = 0.0
    for t in range(last, 0, -1):
        _fill_log_moves(log_m, trans_w, obs_trans_w, valid, symbols, t0 + t)
        for i in range(n_states):
            m = -np.inf
            for k in range(n_succ):
                j = (i + k if banded else k) if valid[i, k] else -1
                if j >= 0:
                    v = log_m[i, k] + log_psi[t, j] + log_beta[t, j]
                    if v > m:
                        m = v
            if m == -np.inf:
                continue
            s = 0.0
            for k in range(n_succ):
                j = (i + k if banded else k) if valid[i, k] else -1
                if j >= 0:
                    s += np.exp(log_m[i, k] + log_psi[t, j] + log_beta[t, j] - m)
            log_beta[t - 1, i] = m + np.log(s)
    m = -np.inf
    for j in range(n_states):
        if log_alpha[last, j] + log_beta[last, j] > m:
            m = log_alpha[last, j] + log_beta[last, j]
    if not np.isfinite(m):
        return np.nan
    s = 0.0
    for j in range(n_states):
        s += np.exp(log_alpha[last, j] + log_beta[last, j] - m)
    log_z = m + np.log(s)
    if not (want_counts or want_marginals):
        return log_z
    gammas = np.empty((1, n_states))
    for t in range(n_steps):
        row = t0 + t
        for j in range(n_states):
            gammas[0, j] = np.exp(log_alpha[t, j] + log_beta[t, j] - log_z)
        _record_step(counts, marginals, batch, row, gammas, 0, want_counts)
        if want_counts and t > 0:
            _fill_log_moves(log_m, trans_w, obs_trans_w, valid, symbols, t0 + t)
            for i in range(n_states):
                for k in range(n_succ):
                    j = (i + k if banded else k) if valid[i, k] else -1
                    if j < 0:
                        continue
                    xi = np.exp(
                        log_alpha[t - 1, i] + log_m[i, k] + log_psi[t, j] + log_beta[t, j] - log_z
                    )
                    # Counts in edge layout, as the scaled pass writes them.
                    a, b = (k, i) if banded else (i, k)
                    counts.trans[a, b] += xi
                    if has_obs_trans:
                        for f in range(n_features):
                            counts.obs_trans[symbols[row, f], a, b] += xi
    return log_z


@njit(cache=True, nogil=True, fastmath=False)
def chain_viterbi(emission, trans_w, obs_trans_w, symbols, flags):
    """Best path of one sequence under additive scores.

    Parameters
    ----------
    emission : array, shape (n_steps, n_states)
        Per-step state scores (log-potentials, or marginals for max-expected-accuracy).
    trans_w : array, shape (n_states, n_succ)
        Transition scores; ``-inf`` forbids a move.
    obs_trans_w : array, shape (n_rows or 0, n_states, n_succ)
        Observation-dependent transition scores, gathered with ``symbols``.
    symbols : int32 array, shape (n_steps, n_features)
    flags : ChainFlags

    Returns
    -------
    path : int64 array, shape (n_steps,)
    score : float
        Score of the path; ``-inf`` when no feasible path exists (path is then meaningless).
    """
    banded, force_start, force_end = flags
    n_steps, n_states = emission.shape
    n_succ = trans_w.shape[1]
    n_features = symbols.shape[1]
    has_obs_trans = obs_trans_w.shape[0] > 0
    delta = np.empty(n_states)
    nxt = np.empty(n_states)
    back = np.empty((n_steps, n_states), np.int64)
    for j in range(n_states):
        delta[j] = emission[0, j] if (j == 0 or not force_start) else -np.inf
    for t in range(1, n_steps):
        for j in range(n_states):
            nxt[j] = -np.inf
            back[t, j] = 0
        for i in range(n_states):
            d = delta[i]
            if d == -np.inf:
                continue
            for k in range(n_succ):
                j = i + k if banded else k
                if j >= n_states:
                    break
                s = d + trans_w[i, k]
                if has_obs_trans:
                    for f in range(n_features):
                        s += obs_trans_w[symbols[t, f], i, k]
                if s > nxt[j]:
                    nxt[j] = s
                    back[t, j] = i
        for j in range(n_states):
            delta[j] = nxt[j] + emission[t, j]
    path = np.empty(n_steps, np.int64)
    if force_end:
        best = n_states - 1
    else:
        best = 0
        for j in range(1, n_states):
            if delta[j] > delta[best]:
                best = j
    score = delta[best]
    path[n_steps - 1] = best
    for t in range(n_steps - 1, 0, -1):
        best = back[t, best]
        path[t - 1] = best
    return path, score
