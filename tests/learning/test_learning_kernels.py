"""The chain kernels' dispatch: the fused left-right pass, and the log-space redo of a
sequence whose scaled messages underflow."""

import numpy as np
import pytest

from skillcell.learning._kernels import ChainBatch, ChainFlags, ChainWeights, chain_expectations


def _left_right_case(move_weight: float):
    """Three states, left-right (stay or move one on), start in 0, end in 2: a 3-step
    sequence has one feasible path, 0 -> 1 -> 2, two moves of ``move_weight`` each; a second,
    5-step sequence beside it, whose paths can also stay."""
    n_states, n_succ = 3, 2
    weights = ChainWeights(
        state=np.zeros((1, n_states)),  # one feature, one symbol: no emission preference
        continuous=np.zeros((0, n_states)),
        trans=np.array([[0.0, move_weight]] * n_states),
        obs_trans=np.zeros((0, n_states, n_succ)),
    )
    batch = ChainBatch(
        symbols=np.zeros((8, 1), dtype=np.int32),
        continuous=np.zeros((8, 0)),
        starts=np.array([0, 3, 8], dtype=np.int64),
    )
    flags = ChainFlags(banded=True, force_start=True, force_end=True)
    return weights, batch, flags


def _run(weights, batch, flags, seq_ids):
    counts = ChainWeights(*(np.zeros_like(w) for w in weights))
    marginals = np.zeros((batch.symbols.shape[0], weights.state.shape[1]))
    log_z = chain_expectations(
        weights, batch, np.asarray(seq_ids, dtype=np.int64), flags, counts, marginals, True
    )
    return log_z, counts, marginals


def test_an_underflowing_sequence_is_redone_in_log_space_and_counted_once():
    # exp(-800) is 0 in double precision: the scaled pass finds no path and the sequence is
    # redone in log space; its neighbour stays on the fused pass.
    weights, batch, flags = _left_right_case(-800.0)
    log_z, counts, marginals = _run(weights, batch, flags, [0, 1])
    # Sequence 0: the one path, two moves. Sequence 1 (5 steps, two moves needed, each path
    # also -1600): C(4, 2) = 6 ways to place the two moves among the 4 steps.
    assert log_z == pytest.approx(-1600.0 + -1600.0 + np.log(6.0), abs=1e-9)
    np.testing.assert_allclose(marginals[:3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(marginals[3:].sum(axis=1), 1.0, atol=1e-12)
    # Each sequence's expected moves counted once: 2 + 2 moves, 0 + 2 stays.
    assert counts.trans[:, 1].sum() == pytest.approx(4.0)
    assert counts.trans[:, 0].sum() == pytest.approx(2.0)
    assert counts.state.sum() == pytest.approx(8.0)


def test_the_fused_pass_and_the_log_space_redo_agree():
    # A move weight the scaled pass still represents: the same figures as the redo above
    # gives for its own weight.
    weights, batch, flags = _left_right_case(-3.0)
    log_z, counts, marginals = _run(weights, batch, flags, [0, 1])
    assert log_z == pytest.approx(-6.0 + -6.0 + np.log(6.0), abs=1e-9)
    assert counts.trans[:, 1].sum() == pytest.approx(4.0)
    np.testing.assert_allclose(marginals[:3], np.eye(3), atol=1e-12)


def test_a_sequence_with_no_path_at_all_is_nan():
    # Three steps cannot go from state 0 to state 2 when moves are forbidden.
    weights, batch, flags = _left_right_case(-np.inf)
    log_z, _, _ = _run(weights, batch, flags, [0])
    assert np.isnan(log_z)
