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

numba rather than vectorized numpy: the recursions are sequential in time, so numpy would pay
one interpreter round trip per time step (tens of thousands per objective evaluation). The
kernels release the GIL so several evaluations can run on threads at once.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# Below this a product of per-feature potentials is recomputed in log space (underflow guard).
_TINY = 1e-200


@njit(cache=True, nogil=True, fastmath=False)
def chain_expectations(
    state_w,
    cont_w,
    trans_w,
    obs_trans_w,
    symbols,
    continuous,
    starts,
    seq_ids,
    banded,
    force_start,
    force_end,
    state_counts,
    cont_counts,
    trans_counts,
    obs_trans_counts,
    marginals,
    want_counts,
):
    """Scaled forward–backward over the selected sequences of a concatenated batch.

    Parameters
    ----------
    state_w : array, shape (n_rows, n_states)
        Emission weights, one row per (feature, symbol).
    cont_w : array, shape (n_continuous, n_states)
        Weights of continuous state features (``n_continuous`` may be 0).
    trans_w : array, shape (n_states, n_succ)
        Transition weights; ``-inf`` forbids a move.
    obs_trans_w : array, shape (n_rows or 0, n_states, n_succ)
        Observation-dependent transition weights (empty: none).
    symbols : int32 array, shape (n_total, n_features)
        Stacked-table row of every step's symbol per feature.
    continuous : array, shape (n_total, n_continuous)
    starts : int64 array, shape (n_sequences + 1,)
        Sequence ``n`` occupies rows ``starts[n]:starts[n + 1]``.
    seq_ids : int64 array, shape (n_selected,)
        Which sequences to process.
    banded, force_start, force_end : bool
        Left-right successors; start in state 0; end in the last state.
    state_counts, cont_counts, trans_counts, obs_trans_counts : arrays
        Expected feature counts, accumulated (``+=``) when ``want_counts``; same shapes as
        the weights.
    marginals : array, shape (n_total, n_states) or (0, n_states)
        If not empty, receives p(s_t = j | O) for the selected sequences' rows.
    want_counts : bool

    Returns
    -------
    log_z : float
        Sum of log partition functions; ``nan`` when some sequence has no feasible path
        (or its potentials underflow), in which case the outputs are incomplete.
    """
    n_rows, n_states = state_w.shape
    n_succ = trans_w.shape[1]

    # exp(W - rowmax) once per call: a step's emission potential is then a product over
    # features instead of n_states exponentials.
    row_shift = np.empty(n_rows)
    exp_w = np.empty((n_rows, n_states))
    for r in range(n_rows):
        m = -np.inf
        for j in range(n_states):
            if state_w[r, j] > m:
                m = state_w[r, j]
        if not np.isfinite(m):
            m = 0.0
        row_shift[r] = m
        for j in range(n_states):
            exp_w[r, j] = np.exp(state_w[r, j] - m)

    dest = np.full((n_states, n_succ), -1, np.int64)
    for i in range(n_states):
        for k in range(n_succ):
            j = i + k if banded else k
            if j < n_states:
                dest[i, k] = j

    trans_shift = -np.inf
    for i in range(n_states):
        for k in range(n_succ):
            if dest[i, k] >= 0 and trans_w[i, k] > trans_shift:
                trans_shift = trans_w[i, k]
    if not np.isfinite(trans_shift):
        trans_shift = 0.0
    exp_trans = np.zeros((n_states, n_succ))
    for i in range(n_states):
        for k in range(n_succ):
            if dest[i, k] >= 0:
                exp_trans[i, k] = np.exp(trans_w[i, k] - trans_shift)

    n_obs_rows = obs_trans_w.shape[0]
    obs_shift = np.zeros(n_obs_rows)
    exp_obs = np.zeros((n_obs_rows, n_states, n_succ))
    for r in range(n_obs_rows):
        m = -np.inf
        for i in range(n_states):
            for k in range(n_succ):
                if dest[i, k] >= 0 and obs_trans_w[r, i, k] > m:
                    m = obs_trans_w[r, i, k]
        if not np.isfinite(m):
            m = 0.0
        obs_shift[r] = m
        for i in range(n_states):
            for k in range(n_succ):
                if dest[i, k] >= 0:
                    exp_obs[r, i, k] = np.exp(obs_trans_w[r, i, k] - m)

    n_obs = obs_trans_w.shape[0]
    seq_state = np.zeros(state_counts.shape)
    seq_cont = np.zeros(cont_counts.shape)
    seq_trans = np.zeros(trans_counts.shape)
    seq_obs = np.zeros(obs_trans_counts.shape)
    log_z_total = 0.0
    for n in seq_ids:
        t0 = starts[n]
        n_steps = starts[n + 1] - t0
        # Counts go to per-sequence buffers first, so a failed scaled pass leaves no trace.
        if want_counts:
            seq_state[:] = 0.0
            seq_cont[:] = 0.0
            seq_trans[:] = 0.0
            seq_obs[:] = 0.0
        log_z = _scaled_sequence(
            t0,
            n_steps,
            exp_w,
            row_shift,
            state_w,
            cont_w,
            exp_trans,
            trans_shift,
            exp_obs,
            obs_shift,
            dest,
            symbols,
            continuous,
            force_start,
            force_end,
            seq_state,
            seq_cont,
            seq_trans,
            seq_obs,
            marginals,
            want_counts,
        )
        if np.isnan(log_z):
            # Potentials beyond the double range within one step: redo it in log space.
            if want_counts:
                seq_state[:] = 0.0
                seq_cont[:] = 0.0
                seq_trans[:] = 0.0
                seq_obs[:] = 0.0
            log_z = _log_space_sequence(
                t0,
                n_steps,
                state_w,
                cont_w,
                trans_w,
                obs_trans_w,
                dest,
                symbols,
                continuous,
                force_start,
                force_end,
                seq_state,
                seq_cont,
                seq_trans,
                seq_obs,
                marginals,
                want_counts,
            )
            if np.isnan(log_z):
                return np.nan
        log_z_total += log_z
        if want_counts:
            state_counts += seq_state
            cont_counts += seq_cont
            trans_counts += seq_trans
            if n_obs > 0:
                obs_trans_counts += seq_obs
    return log_z_total


@njit(cache=True, nogil=True, fastmath=False)
def _scaled_sequence(
    t0,
    n_steps,
    exp_w,
    row_shift,
    state_w,
    cont_w,
    exp_trans,
    trans_shift,
    exp_obs,
    obs_shift,
    dest,
    symbols,
    continuous,
    force_start,
    force_end,
    state_counts,
    cont_counts,
    trans_counts,
    obs_trans_counts,
    marginals,
    want_counts,
):
    """Forward–backward of one sequence with normalized messages; ``nan`` on underflow."""
    n_states = exp_w.shape[1]
    n_succ = exp_trans.shape[1]
    n_features = symbols.shape[1]
    n_cont = cont_w.shape[0]
    has_obs_trans = exp_obs.shape[0] > 0
    want_marginals = marginals.shape[0] > 0
    acc = np.empty(n_states)
    beta_next = np.empty(n_states)
    beta_cur = np.empty(n_states)
    tmp = np.empty(n_states)
    pair = np.zeros((n_states, n_succ))
    gamma = np.empty(n_states)
    logs = np.empty(n_states)
    psi = np.empty((n_steps, n_states))
    alpha = np.empty((n_steps, n_states))
    scale = np.empty(n_steps)
    log_z = 0.0

    # Emission potentials, with the per-step log shift folded into log Z.
    for t in range(n_steps):
        shift = 0.0
        for j in range(n_states):
            psi[t, j] = 1.0
        for f in range(n_features):
            r = symbols[t0 + t, f]
            shift += row_shift[r]
            for j in range(n_states):
                psi[t, j] *= exp_w[r, j]
        peak = 0.0
        for j in range(n_states):
            if psi[t, j] > peak:
                peak = psi[t, j]
        if peak < _TINY:
            # Features disagree too strongly for the product: redo this step in logs.
            for j in range(n_states):
                logs[j] = 0.0
            for f in range(n_features):
                r = symbols[t0 + t, f]
                for j in range(n_states):
                    logs[j] += state_w[r, j]
            m = -np.inf
            for j in range(n_states):
                if logs[j] > m:
                    m = logs[j]
            if not np.isfinite(m):
                return np.nan
            shift = m
            for j in range(n_states):
                psi[t, j] = np.exp(logs[j] - m)
        if n_cont > 0:
            m = -np.inf
            for j in range(n_states):
                s = 0.0
                for u in range(n_cont):
                    s += continuous[t0 + t, u] * cont_w[u, j]
                logs[j] = s
                if s > m:
                    m = s
            shift += m
            for j in range(n_states):
                psi[t, j] *= np.exp(logs[j] - m)
        log_z += shift
    log_z += (n_steps - 1) * trans_shift

    # Per-step transition potentials when transitions depend on the observation.
    if has_obs_trans:
        trans_t = np.empty((n_steps, n_states, n_succ))
        for t in range(1, n_steps):
            shift = 0.0
            for i in range(n_states):
                for k in range(n_succ):
                    trans_t[t, i, k] = exp_trans[i, k]
            for f in range(n_features):
                r = symbols[t0 + t, f]
                shift += obs_shift[r]
                for i in range(n_states):
                    for k in range(n_succ):
                        trans_t[t, i, k] *= exp_obs[r, i, k]
            log_z += shift
    else:
        trans_t = np.empty((0, n_states, n_succ))

    # Forward pass, normalized at every step.
    total = 0.0
    for j in range(n_states):
        a = psi[0, j]
        if force_start and j != 0:
            a = 0.0
        alpha[0, j] = a
        total += a
    if not total > 0.0:
        return np.nan
    scale[0] = total
    for j in range(n_states):
        alpha[0, j] /= total
    log_z += np.log(total)
    for t in range(1, n_steps):
        for j in range(n_states):
            acc[j] = 0.0
        for i in range(n_states):
            a = alpha[t - 1, i]
            if a == 0.0:
                continue
            for k in range(n_succ):
                j = dest[i, k]
                if j >= 0:
                    m_ik = trans_t[t, i, k] if has_obs_trans else exp_trans[i, k]
                    acc[j] += a * m_ik
        total = 0.0
        for j in range(n_states):
            a = acc[j] * psi[t, j]
            alpha[t, j] = a
            total += a
        if not total > 0.0:
            return np.nan
        scale[t] = total
        for j in range(n_states):
            alpha[t, j] /= total
        log_z += np.log(total)
    last = n_steps - 1
    end_mass = alpha[last, n_states - 1] if force_end else 1.0
    if not end_mass > 0.0:
        return np.nan
    log_z += np.log(end_mass)
    if not (want_counts or want_marginals):
        return log_z

    # Backward pass fused with the expected counts; only two beta rows are kept. Betas
    # get their own per-step normalization (max 1) instead of the forward scales: with
    # sharp weights, forward-scaled betas of states the past rules out overflow.
    for j in range(n_states):
        beta_cur[j] = 1.0 if (j == n_states - 1 or not force_end) else 0.0
    norm = 0.0
    for j in range(n_states):
        gamma[j] = alpha[last, j] * beta_cur[j]
        norm += gamma[j]
    for t in range(last, -1, -1):
        row = t0 + t
        for j in range(n_states):
            gamma[j] /= norm
        if want_marginals:
            for j in range(n_states):
                marginals[row, j] = gamma[j]
        if want_counts:
            for f in range(n_features):
                r = symbols[row, f]
                for j in range(n_states):
                    state_counts[r, j] += gamma[j]
            for u in range(n_cont):
                x = continuous[row, u]
                for j in range(n_states):
                    cont_counts[u, j] += x * gamma[j]
        if t == 0:
            break
        # beta_{t-1}(i) ∝ sum_k M_t(i, k) psi_t(j) beta_t(j); the pairwise marginal
        # xi_t(i, k) ∝ alpha_{t-1}(i) * (that summand), both normalized by
        # sum_i alpha_{t-1}(i) beta_{t-1}(i).
        for j in range(n_states):
            tmp[j] = psi[t, j] * beta_cur[j]
        norm = 0.0
        for i in range(n_states):
            s = 0.0
            for k in range(n_succ):
                j = dest[i, k]
                if j >= 0:
                    m_ik = trans_t[t, i, k] if has_obs_trans else exp_trans[i, k]
                    v = m_ik * tmp[j]
                    pair[i, k] = v
                    s += v
            beta_next[i] = s
            gamma[i] = alpha[t - 1, i] * s
            norm += gamma[i]
        if not norm > 0.0:
            return np.nan
        if want_counts:
            for i in range(n_states):
                a = alpha[t - 1, i] / norm
                if a == 0.0:
                    continue
                for k in range(n_succ):
                    if dest[i, k] >= 0:
                        xi = a * pair[i, k]
                        trans_counts[i, k] += xi
                        if has_obs_trans:
                            for f in range(n_features):
                                obs_trans_counts[symbols[row, f], i, k] += xi
        peak = 0.0
        for i in range(n_states):
            if beta_next[i] > peak:
                peak = beta_next[i]
        for i in range(n_states):
            beta_cur[i] = beta_next[i] / peak
    return log_z


@njit(cache=True, nogil=True, fastmath=False)
def _log_space_sequence(
    t0,
    n_steps,
    state_w,
    cont_w,
    trans_w,
    obs_trans_w,
    dest,
    symbols,
    continuous,
    force_start,
    force_end,
    state_counts,
    cont_counts,
    trans_counts,
    obs_trans_counts,
    marginals,
    want_counts,
):
    """Log-space forward–backward of one sequence (slow, any weight magnitude).

    The fallback of :func:`_scaled_sequence`; ``nan`` only when no admissible path exists.
    """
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

    def fill_log_m(t):
        for i in range(n_states):
            for k in range(n_succ):
                v = trans_w[i, k] if dest[i, k] >= 0 else -np.inf
                if has_obs_trans and dest[i, k] >= 0:
                    for f in range(n_features):
                        v += obs_trans_w[symbols[t0 + t, f], i, k]
                log_m[i, k] = v

    log_alpha = np.full((n_steps, n_states), -np.inf)
    log_beta = np.full((n_steps, n_states), -np.inf)
    peak = np.empty(n_states)
    total = np.empty(n_states)
    for j in range(n_states):
        if j == 0 or not force_start:
            log_alpha[0, j] = log_psi[0, j]
    for t in range(1, n_steps):
        fill_log_m(t)
        peak[:] = -np.inf
        total[:] = 0.0
        for i in range(n_states):
            for k in range(n_succ):
                j = dest[i, k]
                if j >= 0 and log_alpha[t - 1, i] + log_m[i, k] > peak[j]:
                    peak[j] = log_alpha[t - 1, i] + log_m[i, k]
        for i in range(n_states):
            for k in range(n_succ):
                j = dest[i, k]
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
        fill_log_m(t)
        for i in range(n_states):
            m = -np.inf
            for k in range(n_succ):
                j = dest[i, k]
                if j >= 0:
                    v = log_m[i, k] + log_psi[t, j] + log_beta[t, j]
                    if v > m:
                        m = v
            if m == -np.inf:
                continue
            s = 0.0
            for k in range(n_succ):
                j = dest[i, k]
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
    for t in range(n_steps):
        row = t0 + t
        for j in range(n_states):
            g = np.exp(log_alpha[t, j] + log_beta[t, j] - log_z)
            if want_marginals:
                marginals[row, j] = g
            if want_counts:
                for f in range(n_features):
                    state_counts[symbols[row, f], j] += g
                for u in range(n_cont):
                    cont_counts[u, j] += continuous[row, u] * g
        if want_counts and t > 0:
            fill_log_m(t)
            for i in range(n_states):
                for k in range(n_succ):
                    j = dest[i, k]
                    if j < 0:
                        continue
                    xi = np.exp(
                        log_alpha[t - 1, i] + log_m[i, k] + log_psi[t, j] + log_beta[t, j] - log_z
                    )
                    trans_counts[i, k] += xi
                    if has_obs_trans:
                        for f in range(n_features):
                            obs_trans_counts[symbols[row, f], i, k] += xi
    return log_z


@njit(cache=True, nogil=True, fastmath=False)
def chain_viterbi(emission, trans_w, obs_trans_w, symbols, banded, force_start, force_end):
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
    banded, force_start, force_end : bool
        As in :func:`chain_expectations`.

    Returns
    -------
    path : int64 array, shape (n_steps,)
    score : float
        Score of the path; ``-inf`` when no feasible path exists (path is then meaningless).
    """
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
