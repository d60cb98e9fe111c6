"""HMM baseline leave-one-out: skillcell's MultidimensionalHMM vs hmmlearn, same model.

hmmlearn has no multi-feature categorical HMM, so the peer is a small ``hmmlearn.base.BaseHMM``
subclass with one categorical emission matrix per feature (features independent given the
state) — exactly our model — running hmmlearn's own forward–backward, Baum–Welch and Viterbi
(``implementation="scaling"``, its faster one). Both use the same left-right topology
(hmmlearn keeps forbidden transitions at 0), start in state 0, the same initial parameters
(ours from ``init_from_labeled`` of the paper protocol's labeled demo, copied into hmmlearn),
the same Dirichlet pseudo-counts (hmmlearn's prior = ours + 1), iteration limit and tolerance.
hmmlearn cannot force the end state, so ours runs with ``force_end=False`` here; skillcell's
default (``force_end=True``) CR is printed as well.

    python benchmarks/hmm_vs_hmmlearn.py [--json] [--task painting|peening|all]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from hmmlearn.base import BaseHMM

from skillcell.learning import loo, synthetic
from skillcell.learning.config import LearnConfig
from skillcell.learning.hmm import MultidimensionalHMM
from skillcell.learning.pipeline import prepare

N_ITER = 20
TOL = 1e-2


class PerFeatureCategoricalHMM(BaseHMM):
    """hmmlearn HMM with an independent categorical emission per feature column."""

    def __init__(self, n_components, n_symbols, emission_prior=1.0, **kwargs):
        super().__init__(n_components, init_params="", params="te", **kwargs)
        self.n_symbols = list(n_symbols)
        self.emission_prior = emission_prior

    def _get_n_fit_scalars_per_param(self):
        s = self.n_components
        return {"s": s - 1, "t": s * (s - 1), "e": s * sum(r - 1 for r in self.n_symbols)}

    def _compute_log_likelihood(self, X):
        with np.errstate(divide="ignore"):
            return sum(np.log(b[:, X[:, f]]).T for f, b in enumerate(self.emissionprob_))

    def _initialize_sufficient_statistics(self):
        stats = super()._initialize_sufficient_statistics()
        stats["obs"] = [np.zeros((self.n_components, r)) for r in self.n_symbols]
        return stats

    def _accumulate_sufficient_statistics(
        self, stats, X, lattice, posteriors, fwdlattice, bwdlattice
    ):
        super()._accumulate_sufficient_statistics(
            stats, X, lattice, posteriors, fwdlattice, bwdlattice
        )
        for f, counts in enumerate(stats["obs"]):
            for r in range(counts.shape[1]):
                counts[:, r] += posteriors[X[:, f] == r].sum(axis=0)

    def _do_mstep(self, stats):
        super()._do_mstep(stats)
        self.emissionprob_ = [
            (c + self.emission_prior - 1) / (c + self.emission_prior - 1).sum(axis=1, keepdims=True)
            for c in stats["obs"]
        ]


def task_data(task: str, n_demos: int | None = None):
    demos = synthetic.generate(task, n_demos=n_demos).demos
    return prepare(demos, LearnConfig.for_task(task).plain())


def hmmlearn_loo(data, prior: float) -> dict:
    start = time.perf_counter()
    symbols, labels = data.plain_symbols, data.labels
    lengths = [len(s) for s in symbols]
    rates, iters = [], []
    for n in range(len(symbols)):
        m = loo.hmm_init_demo(lengths, n)
        init = MultidimensionalHMM(
            data.n_states,
            data.n_plain_symbols,
            force_end=False,
            emission_prior=prior,
            transition_prior=prior,
        )
        init.init_from_labeled([symbols[m]], [labels[m]])
        peer = PerFeatureCategoricalHMM(
            data.n_states,
            data.n_plain_symbols,
            emission_prior=prior + 1,
            transmat_prior=prior + 1,
            n_iter=N_ITER,
            tol=TOL,
            implementation="scaling",
        )
        peer.startprob_ = init.startprob_
        peer.transmat_ = init.transmat_
        peer.emissionprob_ = init.emissionprob_
        train = [symbols[k] for k in range(len(symbols)) if k not in (n, m)]
        peer.fit(np.concatenate(train), [len(s) for s in train])
        predicted = peer.predict(symbols[n])
        rates.append(float(np.mean(predicted == labels[n])))
        iters.append(peer.monitor_.iter)
    return {
        "seconds": time.perf_counter() - start,
        "cr": float(np.mean(rates)),
        "iterations": float(np.mean(iters)),
    }


def skillcell_loo(data, prior: float, force_end: bool) -> dict:
    result = loo.hmm_leave_one_out(
        data.plain_symbols,
        data.labels,
        data.n_states,
        data.n_plain_symbols,
        n_jobs=2,
        n_iter=N_ITER,
        tol=TOL,
        emission_prior=prior,
        transition_prior=prior,
        force_end=force_end,
    )
    return {
        "seconds": result.total_seconds,
        "cr": result.mean_cr,
        "iterations": float(result.n_iter.mean()),
    }


def run(task: str, n_demos: int | None = None) -> dict:
    data = task_data(task, n_demos)
    prior = MultidimensionalHMM(2, 2).emission_prior
    skillcell_loo(data, prior, False)  # numba cache load / compile outside the timing
    ours = skillcell_loo(data, prior, False)
    ours_default = skillcell_loo(data, prior, True)
    peer = hmmlearn_loo(data, prior)
    return {
        "task": task,
        "n_demos": len(data.plain_symbols),
        "n_states": data.n_states,
        "skillcell_s": ours["seconds"],
        "hmmlearn_s": peer["seconds"],
        "ratio": peer["seconds"] / ours["seconds"],
        "skillcell_cr": ours["cr"],
        "hmmlearn_cr": peer["cr"],
        "skillcell_force_end_cr": ours_default["cr"],
        "skillcell_iterations": ours["iterations"],
        "hmmlearn_iterations": peer["iterations"],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=["painting", "peening", "all"], default="all")
    parser.add_argument("--json", action="store_true", help="print JSON only")
    parser.add_argument("--smoke", action="store_true", help="a tiny run: painting, 3 demos")
    args = parser.parse_args(argv)
    tasks = ["painting", "peening"] if args.task == "all" else [args.task]
    n_demos = None
    if args.smoke:  # does the script still work (CI), not its figures
        tasks, n_demos = ["painting"], 3
    rows = [run(task, n_demos) for task in tasks]
    if args.json:
        print(json.dumps({"rows": rows}, indent=2))
        return 0
    print(
        f"{'task':<9} {'skillcell s':>11} {'hmmlearn s':>10} {'ratio':>6} {'iters ours/hl':>13} "
        f"{'CR ours %':>9} {'CR hl %':>8} {'CR ours force_end %':>19}"
    )
    for r in rows:
        print(
            f"{r['task']:<9} {r['skillcell_s']:>11.2f} {r['hmmlearn_s']:>10.2f} "
            f"{r['ratio']:>6.1f} "
            f"{r['skillcell_iterations']:>6.1f}/{r['hmmlearn_iterations']:<6.1f} "
            f"{100 * r['skillcell_cr']:>9.2f} {100 * r['hmmlearn_cr']:>8.2f} "
            f"{100 * r['skillcell_force_end_cr']:>19.2f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
