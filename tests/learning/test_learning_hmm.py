"""MultidimensionalHMM: Baum–Welch monotonicity, Viterbi and likelihood vs brute force."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.special import logsumexp

from skillcell.learning.hmm import MultidimensionalHMM


def true_model(n_states=5, n_symbols=(6, 4), seed=0, stay=0.8):
    rng = np.random.default_rng(seed)
    hmm = MultidimensionalHMM(n_states, n_symbols)
    hmm.emissionprob_ = [rng.dirichlet(np.full(r, 0.4), size=n_states) for r in n_symbols]
    square = np.zeros((n_states, n_states))
    for i in range(n_states - 1):
        moves = np.array([stay, 0.75 * (1 - stay), 0.25 * (1 - stay)])[: n_states - i]
        square[i, i : i + len(moves)] = moves / moves.sum()
    square[-1, -1] = 1.0
    hmm.transmat_ = square
    return hmm


def brute_force(hmm, symbols):
    """All admissible paths' joint log-probabilities (start 0, end last, moves 0..2)."""
    n_states = hmm.n_states
    with np.errstate(divide="ignore"):
        log_a = np.log(hmm.transmat_)
    log_b = [np.log(b) for b in hmm.emissionprob_]
    scores = {}
    for path in itertools.product(range(n_states), repeat=len(symbols)):
        if path[0] != 0 or path[-1] != n_states - 1:
            continue
        if any(not 0 <= b - a <= 2 for a, b in itertools.pairwise(path)):
            continue
        s = sum(log_a[a, b] for a, b in itertools.pairwise(path))
        s += sum(lb[path[t], symbols[t, f]] for t in range(len(path)) for f, lb in enumerate(log_b))
        scores[path] = s
    return scores


def test_viterbi_likelihood_and_marginals_match_brute_force():
    hmm = true_model(n_states=3, n_symbols=(3, 2), seed=4)
    symbols, _ = hmm.sample(7, random_state=1)
    scores = brute_force(hmm, symbols)
    best = max(scores, key=scores.get)
    assert tuple(hmm.predict([symbols])[0]) == best
    log_p = logsumexp(list(scores.values()))
    assert hmm.score([symbols]) == pytest.approx(log_p, rel=1e-12)
    marginals = np.zeros((7, 3))
    for path, s in scores.items():
        marginals[np.arange(7), path] += np.exp(s - log_p)
    np.testing.assert_allclose(hmm.predict_marginals([symbols])[0], marginals, atol=1e-12)


@pytest.mark.parametrize("prior", [0.0, 0.5])
def test_baum_welch_increases_its_objective_monotonically(prior):
    truth = true_model(seed=1)
    data = [truth.sample(n, random_state=s)[0] for s, n in enumerate((120, 150, 90, 130))]
    hmm = MultidimensionalHMM(
        5, (6, 4), n_iter=40, tol=-np.inf, emission_prior=prior, transition_prior=prior
    )
    hmm.fit(data)
    history = np.array(hmm.history_)
    assert len(history) == 40
    assert np.all(np.diff(history) >= -1e-9 * np.abs(history[1:]))
    assert history[-1] > history[0] + 1.0  # it actually learned something
    if prior == 0.0:
        np.testing.assert_allclose(hmm.log_likelihoods_, history)
        assert hmm.score(data) >= history[-1] - 1e-9
    for b in hmm.emissionprob_:
        np.testing.assert_allclose(b.sum(axis=1), 1.0)
    np.testing.assert_allclose(hmm.transmat_.sum(axis=1), 1.0)


def test_init_from_labeled_is_counts_plus_prior():
    truth = true_model(seed=2)
    symbols, states = truth.sample(200, random_state=3)
    hmm = MultidimensionalHMM(5, (6, 4), emission_prior=0.5, transition_prior=0.25)
    hmm.init_from_labeled([symbols], [states])
    for f, r in enumerate((6, 4)):
        counts = np.zeros((5, r))
        for s, o in zip(states, symbols[:, f], strict=True):
            counts[s, o] += 1
        expected = (counts + 0.5) / (counts + 0.5).sum(axis=1, keepdims=True)
        np.testing.assert_allclose(hmm.emissionprob_[f], expected)
    moves = np.zeros((5, 5))
    for a, b in itertools.pairwise(states):
        moves[a, b] += 1
    i, j = np.indices((5, 5))
    allowed = (j >= i) & (j <= i + 2)
    expected = np.where(allowed, moves + 0.25, 0.0)
    np.testing.assert_allclose(hmm.transmat_, expected / expected.sum(axis=1, keepdims=True))


def test_recovers_states_of_held_out_sequences():
    truth = true_model(n_states=6, n_symbols=(8, 8, 8), seed=5, stay=0.9)
    draws = [truth.sample(150, random_state=s) for s in range(6)]
    hmm = MultidimensionalHMM(6, 8).init_from_labeled([draws[0][0]], [draws[0][1]])
    hmm.fit([d[0] for d in draws[1:5]])
    path = hmm.predict([draws[5][0]])[0]
    assert np.mean(path == draws[5][1]) > 0.85
    steps = np.diff(path)
    assert path[0] == 0 and path[-1] == 5 and steps.min() >= 0 and steps.max() <= 2


def test_sample_respects_the_topology():
    hmm = true_model(seed=6)
    for seed in range(5):
        symbols, states = hmm.sample(12, random_state=seed)
        assert symbols.shape == (12, 2) and states.shape == (12,)
        assert states[0] == 0 and states[-1] == 4
        assert np.diff(states).min() >= 0 and np.diff(states).max() <= 2
    with pytest.raises(ValueError, match="n_steps"):
        hmm.sample(2)


def test_bad_input_raises_clear_value_error():
    hmm = true_model()
    symbols, states = hmm.sample(30, random_state=0)
    with pytest.raises(ValueError, match="empty list"):
        MultidimensionalHMM(5, (6, 4)).fit([])
    with pytest.raises(ValueError, match="out of range"):
        hmm.predict([symbols + 10])
    with pytest.raises(ValueError, match="shape"):
        hmm.predict([symbols[:, 0]])
    with pytest.raises(ValueError, match="out of range"):
        MultidimensionalHMM(5, (6, 4)).init_from_labeled([symbols], [states + 9])
    with pytest.raises(ValueError, match="steps forward"):
        MultidimensionalHMM(5, (6, 4)).init_from_labeled([symbols], [np.r_[0, 3, states[2:]]])
    with pytest.raises(ValueError, match="no parameters"):
        MultidimensionalHMM(5, (6, 4)).predict([symbols])
    with pytest.raises(ValueError, match="emission_prior"):
        MultidimensionalHMM(5, 6, emission_prior=-1.0).fit([symbols])
    changed = true_model()
    changed.n_states = 4
    with pytest.raises(ValueError, match="set for 5 states"):
        changed.fit([symbols])
    with pytest.raises(ValueError, match="transmat_"):
        hmm.transmat_ = np.eye(5)[::-1]
    unseen = true_model()
    unseen.emissionprob_ = [np.eye(5, 6), np.full((5, 4), 0.25)]
    with pytest.raises(ValueError, match="probability zero"):
        unseen.predict([np.column_stack([np.full(30, 5), np.zeros(30, int)])])


@pytest.mark.parametrize("max_jump", [1, 2, 3])
@pytest.mark.parametrize("force_end", [True, False])
def test_even_split_start_is_valid_for_every_feasible_length(max_jump, force_end):
    """Sequences shorter than the chain (down to the shortest feasible) start EM validly."""
    n_states = 9
    hmm = MultidimensionalHMM(n_states, (4,), max_jump=max_jump, force_end=force_end)
    shortest = hmm._check().min_length()
    assert shortest == (1 + -(-(n_states - 1) // max_jump) if force_end else 1)
    rng = np.random.default_rng(max_jump)
    for n_steps in range(shortest, n_states + 3):
        labels = hmm._even_split(n_steps)
        steps = np.diff(labels)
        assert labels.shape == (n_steps,) and labels[0] == 0
        assert steps.min(initial=0) >= 0 and steps.max(initial=0) <= max_jump
        if force_end:
            assert labels[-1] == n_states - 1
        symbols = [rng.integers(0, 4, (n_steps, 1)), rng.integers(0, 4, (n_steps + 1, 1))]
        fitted = MultidimensionalHMM(
            n_states, (4,), max_jump=max_jump, force_end=force_end, n_iter=3
        ).fit(symbols)
        assert np.isfinite(fitted.history_).all()
        for path, s in zip(fitted.predict(symbols), symbols, strict=True):
            assert len(path) == len(s) and np.diff(path).max(initial=0) <= max_jump
    if force_end:
        with pytest.raises(ValueError, match="needs at least"):
            hmm._even_split(shortest - 1)
        with pytest.raises(ValueError, match="needs at least"):
            hmm.fit([rng.integers(0, 4, (shortest - 1, 1))])


def test_expected_counts_stay_finite_when_the_scaled_beta_sum_underflows():
    """Peening pos,vel,orient: demo 2 under a model initialized from demo 0 has a finite log Z
    but drove the scaled backward pass's beta sum to ~0, so 1 / sum overflowed into nan counts
    (then "probability zero" in Baum–Welch). The exact log-space fallback must take over."""
    from skillcell.learning.config import LearnConfig
    from skillcell.learning.pipeline import prepare
    from skillcell.learning.synthetic import generate

    data = prepare(
        generate("peening").demos, LearnConfig.for_task("peening", features="pos,vel,orient")
    )
    hmm = MultidimensionalHMM(data.n_states, data.n_plain_symbols)
    hmm.init_from_labeled([data.plain_symbols[0]], [data.labels[0]])
    chain = hmm._batch([data.plain_symbols[3]])
    log_z, state_counts, trans_counts = hmm._do_estep(chain)
    assert np.isfinite(log_z)
    assert np.isfinite(state_counts).all() and np.isfinite(trans_counts).all()
    n_steps = len(data.plain_symbols[3])
    n_features = len(data.n_plain_symbols)
    # Every step's posterior sums to one in every feature's block of symbol rows.
    assert np.isclose(state_counts.sum(), n_steps * n_features)
    assert np.isclose(trans_counts.sum(), n_steps - 1)
