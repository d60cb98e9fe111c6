"""Leave-one-out labeling (paper section 4): train on N-1 demonstrations, label the held-out one.

``crf_leave_one_out`` validates and batches all demonstrations once, counts each one's
empirical features once (a fold's counts are the total minus the held-out demo's), fits the
CRF on all demonstrations first and starts every fold from those weights and that fit's L-BFGS
curvature memory (the all-data optimum is one demonstration's influence away from each fold's,
so folds converge in far fewer L-BFGS iterations; the objective is strictly convex, so the
optimum is the same as from zeros), and runs the folds on a thread pool (the compiled kernels
release the GIL). It uses only the CRF's public prepared-data path (``prepare``,
``empirical_counts``, ``fit_prepared``, ``predict_prepared``, ``predict_marginals_prepared``).

``hmm_leave_one_out`` follows the paper's HMM protocol: for held-out demo n, initialize from
one labeled demo m of the others, Baum–Welch on the remaining N-2, Viterbi on n. m is the
demo whose length is closest to the median length of the others (lowest index on ties): a
typical demonstration, whose state durations — and hence initial transition probabilities —
are closest to the rest, and a deterministic choice.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass

import numpy as np

from skillcell.learning.crf import LinearChainCRF
from skillcell.learning.hmm import MultidimensionalHMM

__all__ = ["LeaveOneOutResult", "crf_leave_one_out", "hmm_leave_one_out"]

ProgressCallback = Callable[[int, int, float], None]


@dataclass(frozen=True, eq=False)
class LeaveOneOutResult:
    """Labels of every demonstration from the model trained without it.

    Attributes
    ----------
    labels : list of int array, shape (n_steps,)
        Predicted states of each held-out demonstration.
    classification_rates : array, shape (n_folds,)
        CR per demonstration (paper eq. 14), fractions 0..1.
    n_iter : int array, shape (n_folds,)
        Optimizer iterations per fold (L-BFGS for the CRF, Baum–Welch for the HMM).
    seconds : array, shape (n_folds,)
        Wall time per fold (training and labeling).
    total_seconds : float
        Wall time of the whole leave-one-out, including shared preparation.
    marginals : list of array, shape (n_steps, n_states), or None
        Posterior marginals of the held-out demonstrations, when asked for.
    init_demos : int array, shape (n_folds,) or None
        HMM: the labeled demonstration each fold was initialized from.
    warm_start_iter : int
        CRF: L-BFGS iterations of the all-data fit the folds started from (0 if none).
    """

    labels: list[np.ndarray]
    classification_rates: np.ndarray
    n_iter: np.ndarray
    seconds: np.ndarray
    total_seconds: float
    marginals: list[np.ndarray] | None = None
    init_demos: np.ndarray | None = None
    warm_start_iter: int = 0

    @property
    def mean_cr(self) -> float:
        return float(np.mean(self.classification_rates))

    @property
    def std_cr(self) -> float:
        return float(np.std(self.classification_rates))


def _check_folds(symbols: Sequence[np.ndarray], minimum: int) -> int:
    n = len(symbols) if isinstance(symbols, Sequence) else len(list(symbols))
    if n < minimum:
        raise ValueError(f"leave-one-out needs at least {minimum} sequences, got {n}")
    return n


def _run_folds(
    n_folds: int,
    run_fold: Callable[[int], tuple],
    n_jobs: int,
    progress: ProgressCallback | None,
) -> list[tuple]:
    """Run ``run_fold(n)`` for every fold, threads if ``n_jobs > 1``; report as they finish."""
    results: list[tuple | None] = [None] * n_folds

    def timed(n: int) -> tuple[int, tuple, float]:
        start = time.perf_counter()
        out = run_fold(n)
        return n, out, time.perf_counter() - start

    def record(n: int, out: tuple, seconds: float) -> None:
        results[n] = (*out, seconds)
        if progress is not None:
            progress(n, n_folds, seconds)

    if n_jobs <= 1:
        for n in range(n_folds):
            record(*timed(n))
    else:
        with ThreadPoolExecutor(min(n_jobs, n_folds)) as pool:
            futures = [pool.submit(timed, n) for n in range(n_folds)]
            # Report from this thread, in completion order (callbacks need not be thread-safe).
            for future in as_completed(futures):
                record(*future.result())
    return results  # type: ignore[return-value]


def crf_leave_one_out(
    symbols: Sequence[np.ndarray],
    labels: Sequence[np.ndarray],
    n_states: int,
    n_symbols: int | Sequence[int],
    *,
    continuous: Sequence[np.ndarray] | None = None,
    n_jobs: int = 2,
    progress: ProgressCallback | None = None,
    return_marginals: bool = False,
    method: str = "marginal",
    warm_start: bool = True,
    **crf_params: object,
) -> LeaveOneOutResult:
    """CRF leave-one-out: for each demo n, fit on the others and label n.

    Parameters
    ----------
    symbols : list of int array, shape (n_steps, n_features)
    labels : list of int array, shape (n_steps,)
        Initial labels ``S_init``.
    n_states : int
    n_symbols : int or sequence of int
    continuous : list of float array, shape (n_steps, n_continuous), optional
        Continuous state features (turns ``continuous=True`` on for the CRF).
    n_jobs : int
        Threads: folds run in parallel; the all-data warm-start fit splits its sequences.
    progress : callable, optional
        ``progress(fold, n_folds, seconds)`` after each fold.
    return_marginals : bool
        Also return the held-out marginals.
    method : {"marginal", "viterbi"}
        Decoding of the held-out demo.
    warm_start : bool
        Start every fold from the all-data fit (same optimum, fewer iterations).
    **crf_params
        Passed to :class:`LinearChainCRF` (``topology``, ``l2``, ``max_iter``, ...).
    """
    start = time.perf_counter()
    n_folds = _check_folds(symbols, 2)
    if method not in ("marginal", "viterbi"):
        raise ValueError(f"method must be 'marginal' or 'viterbi', got {method!r}")
    n_jobs = max(1, int(n_jobs))
    params = {**crf_params, "continuous": continuous is not None}
    template = LinearChainCRF(n_states, n_symbols, **params)  # type: ignore[arg-type]
    data = template.prepare(symbols, labels, continuous)
    per_demo = template.empirical_counts(data)
    total = per_demo.sum(axis=0)
    everything = np.arange(n_folds)

    coef_init = curvature_init = None
    warm_iter = 0
    if warm_start:
        full = LinearChainCRF(n_states, n_symbols, **{**params, "n_jobs": n_jobs})  # type: ignore[arg-type]
        full.fit_prepared(data, everything, empirical=total)
        coef_init, curvature_init = full.coef_, full.curvature_
        warm_iter = full.n_iter_

    def run_fold(n: int) -> tuple:
        crf = LinearChainCRF(n_states, n_symbols, **{**params, "n_jobs": 1})  # type: ignore[arg-type]
        crf.fit_prepared(
            data,
            np.delete(everything, n),
            empirical=total - per_demo[n],
            coef_init=coef_init,
            curvature_init=curvature_init,
        )
        held_out = data.select([n])
        predicted = crf.predict_prepared(held_out, method)[0]
        marginals = crf.predict_marginals_prepared(held_out) if return_marginals else None
        return predicted, marginals, crf.n_iter_

    results = _run_folds(n_folds, run_fold, n_jobs, progress)
    truth = data.split(data.labels)
    predicted = [r[0] for r in results]
    return LeaveOneOutResult(
        labels=predicted,
        classification_rates=np.array(
            [np.mean(p == y) for p, y in zip(predicted, truth, strict=True)]
        ),
        n_iter=np.array([r[2] for r in results], dtype=int),
        seconds=np.array([r[3] for r in results]),
        total_seconds=time.perf_counter() - start,
        marginals=[r[1] for r in results] if return_marginals else None,
        warm_start_iter=warm_iter,
    )


def hmm_init_demo(lengths: Sequence[int], held_out: int) -> int:
    """The labeled demo a fold's HMM starts from: closest to the others' median length."""
    others = [n for n in range(len(lengths)) if n != held_out]
    median = np.median([lengths[n] for n in others])
    return min(others, key=lambda n: (abs(lengths[n] - median), n))


def hmm_leave_one_out(
    symbols: Sequence[np.ndarray],
    labels: Sequence[np.ndarray],
    n_states: int,
    n_symbols: int | Sequence[int],
    *,
    n_jobs: int = 2,
    progress: ProgressCallback | None = None,
    return_marginals: bool = False,
    **hmm_params: object,
) -> LeaveOneOutResult:
    """HMM leave-one-out with the paper's protocol (see the module docstring).

    Parameters
    ----------
    symbols : list of int array, shape (n_steps, n_features)
    labels : list of int array, shape (n_steps,)
    n_states : int
    n_symbols : int or sequence of int
    n_jobs : int
        Folds run on this many threads.
    progress : callable, optional
        ``progress(fold, n_folds, seconds)`` after each fold.
    return_marginals : bool
    **hmm_params
        Passed to :class:`MultidimensionalHMM` (``n_iter``, ``tol``, priors, ...).
    """
    start = time.perf_counter()
    symbols = list(symbols)
    labels = list(labels)
    n_folds = _check_folds(symbols, 3)
    # Validate everything once, up front, so a bad demo fails before any fold runs.
    MultidimensionalHMM(n_states, n_symbols, **hmm_params).init_from_labeled(  # type: ignore[arg-type]
        symbols, labels
    )
    lengths = [len(s) for s in symbols]
    init_demos = np.array([hmm_init_demo(lengths, n) for n in range(n_folds)])

    def run_fold(n: int) -> tuple:
        m = int(init_demos[n])
        hmm = MultidimensionalHMM(n_states, n_symbols, **hmm_params)  # type: ignore[arg-type]
        hmm.init_from_labeled([symbols[m]], [labels[m]])
        hmm.fit([symbols[k] for k in range(n_folds) if k not in (n, m)])
        predicted = hmm.predict([symbols[n]])[0]
        marginals = hmm.predict_marginals([symbols[n]])[0] if return_marginals else None
        return predicted, marginals, hmm.n_iter_

    results = _run_folds(n_folds, run_fold, max(1, int(n_jobs)), progress)
    predicted = [r[0] for r in results]
    return LeaveOneOutResult(
        labels=predicted,
        classification_rates=np.array(
            [np.mean(p == np.asarray(y)) for p, y in zip(predicted, labels, strict=True)]
        ),
        n_iter=np.array([r[2] for r in results], dtype=int),
        seconds=np.array([r[3] for r in results]),
        total_seconds=time.perf_counter() - start,
        marginals=[r[1] for r in results] if return_marginals else None,
        init_demos=init_demos,
    )
