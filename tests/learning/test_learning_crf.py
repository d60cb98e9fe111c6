"""LinearChainCRF: exact gradient, banded recursions vs a plain reference, constraints, input."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.special import logsumexp

from skillcell.learning.crf import LinearChainCRF
from skillcell.learning.hmm import MultidimensionalHMM


def chain_problem(n_states, n_symbols, lengths, seed, *, max_jump=2, sharpness=3.0):
    """Labeled sequences drawn from a left-right HMM with peaked per-state emissions."""
    rng = np.random.default_rng(seed)
    hmm = MultidimensionalHMM(n_states, n_symbols, max_jump=max_jump)
    emission = []
    for r in n_symbols:
        centers = np.linspace(0, r - 1, n_states) + rng.normal(0, 0.3, n_states)
        logits = -sharpness * (np.arange(r)[None, :] - centers[:, None]) ** 2 / r
        p = np.exp(logits - logits.max(axis=1, keepdims=True))
        emission.append(p / p.sum(axis=1, keepdims=True))
    hmm.emissionprob_ = emission
    stay = max(0.3, 1.0 - 2.0 * n_states / np.mean(lengths))
    square = np.zeros((n_states, n_states))
    square[-1, -1] = 1.0
    for i in range(n_states - 1):
        moves = [stay, (1 - stay) * 0.8, (1 - stay) * 0.2][: min(max_jump + 1, n_states - i)]
        square[i, i : i + len(moves)] = np.array(moves) / sum(moves)
    hmm.transmat_ = square
    draws = [hmm.sample(n, rng) for n in lengths]
    return [d[0] for d in draws], [d[1] for d in draws]


# ---------------------------------------------------------------- plain reference (numpy)
def reference_potentials(crf, symbols, continuous=None):
    """Full (T, S) emission and (T, S, S) transition log-potentials from the public weights."""
    topo = crf.topology_
    s = crf.n_states
    emission = sum(w[symbols[:, f]] for f, w in enumerate(crf.state_weights_))
    if continuous is not None:
        emission = emission + continuous @ crf.continuous_weights_
    trans = np.broadcast_to(crf.transition_weights_, (len(symbols), s, s)).copy()
    if crf.observation_transition_weights_ is not None:
        for f, w in enumerate(crf.observation_transition_weights_):
            trans += w[symbols[:, f]]
    start = np.zeros(s)
    end = np.zeros(s)
    if topo.banded:
        start[1:] = -np.inf
        if topo.force_end:
            end[:-1] = -np.inf
    return emission, trans, start, end


def reference_forward_backward(emission, trans, start, end):
    n_steps, s = emission.shape
    log_alpha = np.empty((n_steps, s))
    log_beta = np.empty((n_steps, s))
    log_alpha[0] = start + emission[0]
    for t in range(1, n_steps):
        log_alpha[t] = logsumexp(log_alpha[t - 1][:, None] + trans[t], axis=0) + emission[t]
    log_beta[-1] = end
    for t in range(n_steps - 2, -1, -1):
        log_beta[t] = logsumexp(trans[t + 1] + (emission[t + 1] + log_beta[t + 1])[None, :], axis=1)
    log_z = logsumexp(log_alpha[-1] + end)
    return log_z, np.exp(log_alpha + log_beta - log_z)


def reference_path_score(emission, trans, start, end, path):
    score = start[path[0]] + end[path[-1]] + emission[np.arange(len(path)), path].sum()
    return score + sum(trans[t, path[t - 1], path[t]] for t in range(1, len(path)))


def reference_viterbi(emission, trans, start, end):
    n_steps, s = emission.shape
    delta = start + emission[0]
    back = np.zeros((n_steps, s), dtype=int)
    for t in range(1, n_steps):
        cand = delta[:, None] + trans[t]
        back[t] = cand.argmax(axis=0)
        delta = cand.max(axis=0) + emission[t]
    path = [int(np.argmax(delta + end))]
    for t in range(n_steps - 1, 0, -1):
        path.append(int(back[t, path[-1]]))
    return np.array(path[::-1])


CONFIGS = [
    pytest.param({"topology": "left-right"}, id="left-right"),
    pytest.param({"topology": "left-right", "force_end": False}, id="left-right-free-end"),
    pytest.param({"topology": "left-right", "max_jump": 1}, id="left-right-jump1"),
    pytest.param({"topology": "full"}, id="full"),
    pytest.param({"topology": "left-right", "observation_transitions": True}, id="lr-obs-trans"),
    pytest.param({"topology": "full", "observation_transitions": True}, id="full-obs-trans"),
    pytest.param({"topology": "left-right", "continuous": True}, id="lr-continuous"),
    pytest.param(
        {"topology": "full", "continuous": True, "observation_transitions": True},
        id="full-everything",
    ),
]


def small_problem(params, seed=0, n_states=4, lengths=(9, 7, 11)):
    symbols, labels = chain_problem(
        n_states, (3, 4), lengths, seed, max_jump=params.get("max_jump", 2)
    )
    rng = np.random.default_rng(seed + 100)
    continuous = [rng.normal(size=(len(y), 2)) + y[:, None] * 0.3 for y in labels]
    if not params.get("continuous"):
        continuous = None
    crf = LinearChainCRF(n_states, (3, 4), l2=0.5, **params)
    return crf, symbols, labels, continuous, rng


@pytest.mark.parametrize("params", CONFIGS)
def test_gradient_matches_finite_differences(params):
    crf, symbols, labels, continuous, rng = small_problem(params)
    coef = rng.normal(0, 0.7, crf.n_weights(symbols, continuous))
    loss, grad = crf.loss_and_gradient(coef, symbols, labels, continuous)
    h = 1e-5
    numeric = np.empty_like(coef)
    for i in range(len(coef)):
        step = np.zeros_like(coef)
        step[i] = h
        plus, _ = crf.loss_and_gradient(coef + step, symbols, labels, continuous)
        minus, _ = crf.loss_and_gradient(coef - step, symbols, labels, continuous)
        numeric[i] = (plus - minus) / (2 * h)
    assert np.isfinite(loss)
    np.testing.assert_allclose(grad, numeric, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("params", CONFIGS)
def test_fast_recursions_equal_reference(params):
    crf, symbols, labels, continuous, rng = small_problem(params, seed=3)
    crf.fit(symbols, labels, continuous)
    # Perturb the fitted weights so no structure of the optimum hides a bug.
    crf.coef_ = crf.coef_ + rng.normal(0, 0.5, crf.coef_.shape)
    marginals = crf.predict_marginals(symbols, continuous)
    viterbi = crf.predict(symbols, continuous, method="viterbi")
    total = 0.0
    for n, (sym, y) in enumerate(zip(symbols, labels, strict=True)):
        cont = None if continuous is None else continuous[n]
        pots = reference_potentials(crf, sym, cont)
        log_z, ref_marg = reference_forward_backward(*pots)
        np.testing.assert_allclose(marginals[n], ref_marg, rtol=1e-9, atol=1e-12)
        ref_path = reference_viterbi(*pots)
        np.testing.assert_allclose(
            reference_path_score(*pots, viterbi[n]),
            reference_path_score(*pots, ref_path),
            rtol=1e-12,
        )
        total += reference_path_score(*pots, y) - log_z
    assert crf.log_likelihood(symbols, labels, continuous) == pytest.approx(total, rel=1e-10)


@pytest.mark.parametrize("params", CONFIGS[::3])
@pytest.mark.parametrize("gain", [30.0, 3000.0])
def test_sharp_weights_match_reference(params, gain):
    """Weights far beyond the double range per step take the log-space path, still exact."""
    crf, symbols, labels, continuous, rng = small_problem(params, seed=6)
    crf.fit(symbols, labels, continuous)
    crf.coef_ = gain * rng.normal(0, 1.0, crf.coef_.shape)
    marginals = crf.predict_marginals(symbols, continuous)
    total = 0.0
    for n, y in enumerate(labels):
        cont = None if continuous is None else continuous[n]
        pots = reference_potentials(crf, symbols[n], cont)
        log_z, ref_marg = reference_forward_backward(*pots)
        np.testing.assert_allclose(marginals[n], ref_marg, rtol=1e-7, atol=1e-9)
        total += reference_path_score(*pots, y) - log_z
    assert crf.log_likelihood(symbols, labels, continuous) == pytest.approx(total, rel=1e-9)
    _, grad = crf.loss_and_gradient(crf.coef_, symbols, labels, continuous)
    assert np.isfinite(grad).all()


def test_viterbi_and_partition_match_brute_force():
    crf, symbols, labels, _, rng = small_problem(
        {"topology": "left-right"}, seed=5, n_states=3, lengths=(6,)
    )
    crf.fit(symbols, labels)
    crf.coef_ = rng.normal(0, 1.0, crf.coef_.shape)
    pots = reference_potentials(crf, symbols[0])
    scores = {
        path: reference_path_score(*pots, np.array(path))
        for path in itertools.product(range(3), repeat=6)
    }
    finite = {p: v for p, v in scores.items() if np.isfinite(v)}
    for p in finite:  # every admissible path starts at 0, ends at 2, never steps back
        assert p[0] == 0 and p[-1] == 2 and all(0 <= b - a <= 2 for a, b in itertools.pairwise(p))
    best = max(finite, key=finite.get)
    assert tuple(crf.predict(symbols, method="viterbi")[0]) == best
    log_z = logsumexp(list(finite.values()))
    expected = finite[tuple(labels[0])] - log_z
    assert crf.log_likelihood(symbols, labels) == pytest.approx(expected, rel=1e-10)


@pytest.mark.parametrize("max_jump", [1, 2, 3])
@pytest.mark.parametrize("method", ["marginal", "viterbi"])
def test_predictions_respect_left_right_constraints(max_jump, method):
    symbols, labels = chain_problem(8, (6, 6), (40, 50, 45, 60), seed=11, max_jump=max_jump)
    crf = LinearChainCRF(8, (6, 6), max_jump=max_jump, l2=1.0).fit(symbols, labels)
    rng = np.random.default_rng(4)
    # Random symbols: the model is pushed far outside what it saw.
    noise = [rng.integers(0, 6, size=(n, 2)) for n in (30, 45, 80)]
    for path in crf.predict(noise, method=method) + crf.predict(symbols, method=method):
        steps = np.diff(path)
        assert path[0] == 0 and path[-1] == 7
        assert steps.min() >= 0 and steps.max() <= max_jump


def test_marginals_sum_to_one_and_predictions_learn():
    symbols, labels = chain_problem(6, (8, 8, 8), (80,) * 8, seed=2)
    for topology in ("left-right", "full"):
        crf = LinearChainCRF(6, 8, topology=topology, l2=1.0).fit(symbols[:6], labels[:6])
        for m in crf.predict_marginals(symbols[6:]):
            assert m.shape == (80, 6)
            np.testing.assert_allclose(m.sum(axis=1), 1.0, atol=1e-12)
            assert (m >= 0).all()
        # Held-out demonstrations are labeled far above chance (1/6).
        assert crf.score(symbols[6:], labels[6:]) > 0.8
    assert crf.converged_ and crf.n_iter_ > 0


def test_fitted_attributes_have_documented_shapes():
    symbols, labels = chain_problem(5, (4, 6), (30, 35), seed=8)
    crf = LinearChainCRF(5, (4, 6), observation_transitions=True).fit(symbols, labels)
    assert [w.shape for w in crf.state_weights_] == [(4, 5), (6, 5)]
    trans = crf.transition_weights_
    assert trans.shape == (5, 5)
    forbidden = ~np.isfinite(trans)
    i, j = np.indices((5, 5))
    np.testing.assert_array_equal(forbidden, (j < i) | (j > i + 2))
    assert [w.shape for w in crf.observation_transition_weights_] == [(4, 5, 5), (6, 5, 5)]
    assert crf.continuous_weights_ is None


def test_threads_and_warm_start_reach_the_same_optimum():
    symbols, labels = chain_problem(6, (8, 8), (60, 70, 50, 65), seed=9)
    single = LinearChainCRF(6, 8, tol=1e-10).fit(symbols, labels)
    threaded = LinearChainCRF(6, 8, tol=1e-10, n_jobs=2)
    coef = np.random.default_rng(0).normal(size=single.coef_.shape)
    a = single.loss_and_gradient(coef, symbols, labels)
    data = threaded.prepare(symbols, labels)
    settings = threaded._check_params()
    layout = threaded._layout(data, settings)
    emp = threaded.empirical_counts(data).sum(axis=0)
    from concurrent.futures import ThreadPoolExecutor

    from skillcell.learning._chain import split_balanced

    ids = np.arange(4)
    with ThreadPoolExecutor(2) as pool:
        groups = split_balanced(ids, data.lengths, 2)
        assert len(groups) == 2
        b = threaded._loss(coef, settings, layout, data, ids, emp, pool, groups)
    assert a[0] == pytest.approx(b[0], rel=1e-12)
    np.testing.assert_allclose(a[1], b[1], rtol=1e-10, atol=1e-10)
    threaded.fit(symbols, labels)
    assert threaded.objective_ == pytest.approx(single.objective_, rel=1e-7)
    warm = LinearChainCRF(6, 8, tol=1e-10, warm_start=True).fit(symbols, labels)
    cold_iters = warm.n_iter_
    warm.fit(symbols, labels)
    assert warm.n_iter_ < cold_iters
    assert warm.objective_ <= single.objective_ * (1 + 1e-7)


def test_long_sequence_many_states_stays_finite():
    """20 000 samples × 60 states: no overflow, underflow or NaN anywhere."""
    n_states, n_steps = 60, 20_000
    symbols, labels = chain_problem(n_states, (16, 16, 16), (n_steps,), seed=1, sharpness=8.0)
    rng = np.random.default_rng(0)
    continuous = [rng.normal(size=(n_steps, 2)) + labels[0][:, None] / n_states]
    crf = LinearChainCRF(
        n_states, 16, l2=0.1, max_iter=15, continuous=True, observation_transitions=True
    )
    crf.fit(symbols, labels, continuous)
    assert np.isfinite(crf.coef_).all() and np.isfinite(crf.objective_)
    ll = crf.log_likelihood(symbols, labels, continuous)
    assert np.isfinite(ll) and ll < 0
    marginals = crf.predict_marginals(symbols, continuous)[0]
    assert np.isfinite(marginals).all()
    np.testing.assert_allclose(marginals.sum(axis=1), 1.0, atol=1e-9)
    # Large weights (a sharp model) must not overflow either.
    crf.coef_ = crf.coef_ * 40.0
    sharp = crf.predict_marginals(symbols, continuous)[0]
    assert np.isfinite(sharp).all()
    np.testing.assert_allclose(sharp.sum(axis=1), 1.0, atol=1e-9)
    path = crf.predict(symbols, continuous, method="viterbi")[0]
    assert path[0] == 0 and path[-1] == n_states - 1 and np.diff(path).max() <= 2


# ---------------------------------------------------------------- bad input
def _good():
    symbols, labels = chain_problem(4, (3, 3), (12, 10), seed=0)
    return symbols, labels


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda s, y: ([], y), "empty list"),
        (lambda s, y: (s[0], y), "list of arrays"),
        (lambda s, y: ([s[0][:, 0], s[1]], y), "shape"),
        (lambda s, y: ([s[0][:, :1], s[1]], y), "features"),
        (lambda s, y: ([s[0].astype(float), s[1]], y), "integers"),
        (lambda s, y: ([s[0] + 3, s[1]], y), "out of range"),
        (lambda s, y: ([s[0] - 5, s[1]], y), "out of range"),
        (lambda s, y: ([s[0][:0], s[1]], [y[0][:0], y[1]]), "empty"),
        (lambda s, y: (s, [y[0]]), "labels has 1"),
        (lambda s, y: (s, [y[0][:-1], y[1]]), "steps"),
        (lambda s, y: (s, [y[0] + 7, y[1]]), "out of range"),
        (lambda s, y: (s, [np.r_[y[0][:-1], 2], y[1]]), "last state"),
        (lambda s, y: (s, [y[0][::-1].copy(), y[1]]), "start in state 0"),
        (lambda s, y: (s, [np.r_[0, 3, 3, y[0][3:]], y[1]]), "steps forward"),
        (lambda s, y: (s, [np.r_[0, 1, 0, y[0][3:]], y[1]]), "steps forward"),
    ],
)
def test_bad_input_raises_clear_value_error(mutate, message):
    symbols, labels = mutate(*_good())
    with pytest.raises(ValueError, match=message):
        LinearChainCRF(4, 3).fit(symbols, labels)


def test_bad_prediction_input_and_settings():
    symbols, labels = _good()
    crf = LinearChainCRF(4, 3)
    with pytest.raises(ValueError, match="not fitted"):
        crf.predict(symbols)
    crf.fit(symbols, labels)
    with pytest.raises(ValueError, match="method"):
        crf.predict(symbols, method="beam")
    with pytest.raises(ValueError, match="at least 3"):
        crf.predict([symbols[0][:2]])
    with pytest.raises(ValueError, match="continuous=False"):
        crf.predict(symbols, continuous=[np.zeros((12, 1)), np.zeros((10, 1))])
    with pytest.raises(ValueError, match="topology"):
        LinearChainCRF(4, 3, topology="ring").fit(symbols, labels)
    with pytest.raises(ValueError, match="l2"):
        LinearChainCRF(4, 3, l2=float("nan")).fit(symbols, labels)
    with pytest.raises(ValueError, match="max_iter"):
        LinearChainCRF(4, 3, max_iter=0).fit(symbols, labels)
    cont = LinearChainCRF(4, 3, continuous=True)
    with pytest.raises(ValueError, match="continuous"):
        cont.fit(symbols, labels)
    with pytest.raises(ValueError, match="non-finite"):
        cont.fit(symbols, labels, [np.full((12, 1), np.nan), np.zeros((10, 1))])
    with pytest.raises(ValueError, match="shape"):
        cont.fit(symbols, labels, [np.zeros((11, 1)), np.zeros((10, 1))])


def test_optimizer_reaches_the_scipy_minimum():
    """The built-in L-BFGS ends where scipy's L-BFGS-B does, cold and from a warm memory."""
    from scipy.optimize import minimize

    symbols, labels = chain_problem(6, (8, 8), (60, 70, 50, 65), seed=12)
    crf = LinearChainCRF(6, 8, l2=2.0, tol=1e-13, max_iter=1000).fit(symbols, labels)
    reference = minimize(
        lambda w: crf.loss_and_gradient(w, symbols, labels),
        np.zeros_like(crf.coef_),
        jac=True,
        method="L-BFGS-B",
        options={"ftol": 1e-15, "gtol": 1e-10, "maxiter": 5000},
    )
    assert crf.converged_
    assert crf.objective_ == pytest.approx(reference.fun, rel=1e-10)
    np.testing.assert_allclose(crf.coef_, reference.x, atol=1e-4)
    _, grad = crf.loss_and_gradient(crf.coef_, symbols, labels)
    assert np.abs(grad).max() < 1e-3
    # A fold-like restart on fewer sequences from this optimum and its curvature.
    fold = LinearChainCRF(6, 8, l2=2.0, tol=1e-13, max_iter=1000, warm_start=True)
    fold.coef_, fold.curvature_ = crf.coef_, crf.curvature_
    fold.fit(symbols[1:], labels[1:])
    cold = LinearChainCRF(6, 8, l2=2.0, tol=1e-13, max_iter=1000).fit(symbols[1:], labels[1:])
    assert fold.objective_ == pytest.approx(cold.objective_, rel=1e-10)
    assert len(fold.curvature_.s) == fold.n_corrections


def test_init_only_stores_parameters_and_fit_uses_their_current_values():
    """scikit-learn's contract: no validation or derived state in __init__, so a parameter set
    after construction (or a bad one) shows at fit time, and the topology follows it."""
    symbols, labels = chain_problem(5, (4, 4), (40, 45, 50), seed=4, max_jump=1)
    crf = LinearChainCRF(5, 4, topology="ring", l2=-1.0)
    assert not hasattr(crf, "topology_")
    crf.topology, crf.l2, crf.max_jump = "left-right", 5.0, 1
    crf.fit(symbols, labels)
    assert crf.topology_.max_jump == 1 and crf.transition_weights_.shape == (5, 5)
    assert np.isinf(crf.transition_weights_[0, 2])  # jumps of 2 forbidden by max_jump=1
    crf.max_jump = 2
    crf.fit(symbols, labels)
    assert crf.topology_.max_jump == 2 and np.isfinite(crf.transition_weights_[0, 2])


def test_prepared_path_gives_what_the_list_path_gives():
    symbols, labels = chain_problem(5, (4, 4), (40, 45, 50, 38), seed=6)
    crf = LinearChainCRF(5, 4, tol=1e-9)
    data = crf.prepare(symbols, labels)
    per_seq = crf.empirical_counts(data)
    assert per_seq.shape == (4, crf.n_weights(symbols))
    train = np.array([0, 1, 3])
    crf.fit_prepared(data, train, empirical=per_seq[train].sum(axis=0))
    listed = LinearChainCRF(5, 4, tol=1e-9).fit(
        [symbols[i] for i in train], [labels[i] for i in train]
    )
    np.testing.assert_allclose(crf.coef_, listed.coef_, rtol=1e-6, atol=1e-8)
    held_out = data.select([2])
    np.testing.assert_array_equal(
        crf.predict_prepared(held_out)[0], listed.predict([symbols[2]])[0]
    )
    marginals = crf.predict_marginals_prepared(held_out)
    np.testing.assert_allclose(marginals, listed.predict_marginals([symbols[2]])[0], atol=1e-8)
    with pytest.raises(ValueError, match="labeled"):
        LinearChainCRF(5, 4).fit_prepared(crf.prepare(symbols))
