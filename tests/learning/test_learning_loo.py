"""Leave-one-out drivers: same answers as the plain per-fold loop, progress, protocol."""

from __future__ import annotations

import numpy as np
import pytest

from skillcell.learning import loo
from skillcell.learning.crf import LinearChainCRF
from skillcell.learning.hmm import MultidimensionalHMM


def problem(n_demos=5, n_states=6, seed=0):
    rng = np.random.default_rng(seed)
    truth = MultidimensionalHMM(n_states, (8, 8))
    truth.emissionprob_ = [rng.dirichlet(np.full(8, 0.3), size=n_states) for _ in range(2)]
    square = np.zeros((n_states, n_states))
    for i in range(n_states - 1):
        square[i, i : i + 3][: n_states - i] = [0.9, 0.08, 0.02][: n_states - i]
        square[i] /= square[i].sum()
    square[-1, -1] = 1.0
    truth.transmat_ = square
    draws = [truth.sample(int(n), rng) for n in rng.integers(60, 90, n_demos)]
    return [d[0] for d in draws], [d[1] for d in draws]


def plain_crf_fold(symbols, labels, n, **params):
    others = [k for k in range(len(symbols)) if k != n]
    crf = LinearChainCRF(6, 8, **params).fit(
        [symbols[k] for k in others], [labels[k] for k in others]
    )
    return crf


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_crf_loo_matches_independent_fits(n_jobs):
    symbols, labels = problem()
    calls = []
    result = loo.crf_leave_one_out(
        symbols,
        labels,
        6,
        8,
        n_jobs=n_jobs,
        progress=lambda *a: calls.append(a),
        return_marginals=True,
        tol=1e-10,
    )
    assert sorted(c[0] for c in calls) == list(range(5))
    assert all(c[1] == 5 and c[2] >= 0 for c in calls)
    assert result.warm_start_iter > 0 and (result.n_iter > 0).all()
    for n in range(5):
        crf = plain_crf_fold(symbols, labels, n, tol=1e-10)
        # Warm start reaches the same optimum: identical labels and near-equal marginals.
        np.testing.assert_array_equal(result.labels[n], crf.predict([symbols[n]])[0])
        np.testing.assert_allclose(
            result.marginals[n], crf.predict_marginals([symbols[n]])[0], atol=1e-4
        )
        expected_cr = np.mean(result.labels[n] == labels[n])
        assert result.classification_rates[n] == pytest.approx(expected_cr)
    assert result.mean_cr == pytest.approx(np.mean(result.classification_rates))
    assert result.seconds.shape == (5,) and result.total_seconds >= result.seconds.max()


def test_crf_loo_viterbi_continuous_and_no_warm_start():
    symbols, labels = problem(n_demos=4, seed=3)
    rng = np.random.default_rng(1)
    continuous = [rng.normal(size=(len(y), 2)) + y[:, None] / 3 for y in labels]
    cold = loo.crf_leave_one_out(
        symbols,
        labels,
        6,
        8,
        continuous=continuous,
        method="viterbi",
        warm_start=False,
        n_jobs=1,
        tol=1e-10,
    )
    warm = loo.crf_leave_one_out(
        symbols, labels, 6, 8, continuous=continuous, method="viterbi", n_jobs=2, tol=1e-10
    )
    assert cold.warm_start_iter == 0 and warm.warm_start_iter > 0
    for a, b in zip(cold.labels, warm.labels, strict=True):
        np.testing.assert_array_equal(a, b)
        assert np.diff(a).min() >= 0 and np.diff(a).max() <= 2


def test_hmm_loo_follows_the_paper_protocol():
    symbols, labels = problem(n_demos=5, seed=2)
    calls = []
    result = loo.hmm_leave_one_out(
        symbols, labels, 6, 8, n_jobs=2, progress=lambda *a: calls.append(a)
    )
    lengths = [len(s) for s in symbols]
    assert sorted(c[0] for c in calls) == list(range(5))
    for n in range(5):
        m = int(result.init_demos[n])
        others = [k for k in range(5) if k != n]
        assert m != n
        median = np.median([lengths[k] for k in others])
        assert abs(lengths[m] - median) == min(abs(lengths[k] - median) for k in others)
        hmm = MultidimensionalHMM(6, 8).init_from_labeled([symbols[m]], [labels[m]])
        hmm.fit([symbols[k] for k in others if k != m])
        np.testing.assert_array_equal(result.labels[n], hmm.predict([symbols[n]])[0])
        assert result.n_iter[n] == hmm.n_iter_
    assert result.mean_cr > 0.7


def test_loo_rejects_bad_input():
    symbols, labels = problem(n_demos=3)
    with pytest.raises(ValueError, match="at least 2"):
        loo.crf_leave_one_out(symbols[:1], labels[:1], 6, 8)
    with pytest.raises(ValueError, match="at least 3"):
        loo.hmm_leave_one_out(symbols[:2], labels[:2], 6, 8)
    with pytest.raises(ValueError, match="out of range"):
        loo.crf_leave_one_out([s + 8 for s in symbols], labels, 6, 8)
    with pytest.raises(ValueError, match="labels has 2"):
        loo.hmm_leave_one_out(symbols, labels[:2], 6, 8)
    with pytest.raises(ValueError, match="method"):
        loo.crf_leave_one_out(symbols, labels, 6, 8, method="greedy")
