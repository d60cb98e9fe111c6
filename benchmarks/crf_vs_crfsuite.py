"""Leave-one-out CRF training + labeling: skillcell's LinearChainCRF vs python-crfsuite.

Both see the same data: the pipeline's synthetic demonstrations (learning.synthetic), pos+vel
features, LBG symbols and initial key-point labels from ``learning.pipeline.prepare`` with the
paper's presets (32 symbols / 32 key-point clusters painting, 16 / 4 peening) and the plain
paper features (no context, no continuous, no observation transitions).

CRFsuite: ``pycrfsuite.Trainer`` with algorithm ``lbfgs``, one attribute ``f{f}={symbol}`` per
feature and nothing else, CRFsuite's default feature generation and stopping rule. Our
objective is ``-loglik + l2/2 ||w||²``; CRFsuite's is ``-loglik + c2 ||w||²``, so ``c2 = l2/2``.

The ratio is crfsuite_s / skillcell_s for the whole leave-one-out, measured in the same run:
``--repeat`` interleaved runs of each side (default 3), median and range printed, plus the
process CPU seconds of each side (less sensitive to other jobs on a shared machine).
skillcell uses its defaults (2 threads, folds warm-started from an all-data fit); its
single-thread time and a cold-start run (folds from zeros: same CR expected, since a converged
fold forgets the all-data fit's view of the held-out demo) are printed too.

    python benchmarks/crf_vs_crfsuite.py [--json] [--task painting|peening|all] [--repeat N]
    python benchmarks/crf_vs_crfsuite.py --pipeline --task painting   # learn_skill stage times
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np
import pycrfsuite

from skillcell.learning import loo, synthetic
from skillcell.learning.config import LearnConfig
from skillcell.learning.crf import LinearChainCRF
from skillcell.learning.pipeline import prepare

L2 = LinearChainCRF(2, 2).l2


def task_data(task: str, n_demos: int | None = None):
    demos = synthetic.generate(task, n_demos=n_demos).demos
    return prepare(demos, LearnConfig.for_task(task).plain())


def compile_seconds() -> float:
    """Time of the first tiny fit in this process: numba cache load (or compile when cold)."""
    start = time.perf_counter()
    rng = np.random.default_rng(0)
    symbols = [rng.integers(0, 4, (30, 2)) for _ in range(3)]
    labels = [np.minimum(np.arange(30) // 6, 4) for _ in range(3)]
    LinearChainCRF(5, 4, max_iter=2).fit(symbols, labels).predict(symbols, method="viterbi")
    return time.perf_counter() - start


def skillcell_loo(data, n_jobs: int, warm_start: bool = True) -> dict:
    cpu = time.process_time()
    result = loo.crf_leave_one_out(
        data.symbols,
        data.labels,
        data.n_states,
        data.n_symbols,
        n_jobs=n_jobs,
        warm_start=warm_start,
        l2=L2,
    )
    return {
        "seconds": result.total_seconds,
        "cpu_seconds": time.process_time() - cpu,
        "fold_seconds": result.seconds.tolist(),
        "iterations": result.n_iter.tolist(),
        "warm_start_iterations": result.warm_start_iter,
        "cr": result.mean_cr,
    }


def _attributes(symbols: np.ndarray) -> list[list[str]]:
    return [[f"f{f}={v}" for f, v in enumerate(row)] for row in symbols]


def crfsuite_loo(data) -> dict:
    start = time.perf_counter()
    cpu = time.process_time()
    xs = [_attributes(s) for s in data.symbols]
    ys = [[str(v) for v in y] for y in data.labels]
    fold_seconds, iterations, rates = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        model = os.path.join(tmp, "fold.crfsuite")
        for n in range(len(xs)):
            fold_start = time.perf_counter()
            trainer = pycrfsuite.Trainer(algorithm="lbfgs", verbose=False)
            for k in range(len(xs)):
                if k != n:
                    trainer.append(xs[k], ys[k])
            trainer.set_params({"c1": 0.0, "c2": L2 / 2})
            trainer.train(model)
            tagger = pycrfsuite.Tagger()
            tagger.open(model)
            predicted = np.array([int(v) for v in tagger.tag(xs[n])])
            tagger.close()
            fold_seconds.append(time.perf_counter() - fold_start)
            iterations.append(len(trainer.logparser.iterations))
            rates.append(float(np.mean(predicted == data.labels[n])))
    return {
        "seconds": time.perf_counter() - start,
        "cpu_seconds": time.process_time() - cpu,
        "fold_seconds": fold_seconds,
        "iterations": iterations,
        "cr": float(np.mean(rates)),
    }


def _spread(values: list[float]) -> dict:
    return {"median": float(np.median(values)), "min": min(values), "max": max(values)}


def run(task: str, repeat: int, n_demos: int | None = None) -> dict:
    data = task_data(task, n_demos)
    # Interleaved repeats, so both sides see the same (shared, noisy) machine.
    ours_runs, peer_runs = [], []
    for _ in range(repeat):
        ours_runs.append(skillcell_loo(data, n_jobs=2))
        peer_runs.append(crfsuite_loo(data))
    ours = ours_runs[int(np.argsort([r["seconds"] for r in ours_runs])[len(ours_runs) // 2])]
    peer = peer_runs[int(np.argsort([r["seconds"] for r in peer_runs])[len(peer_runs) // 2])]
    ours_1 = skillcell_loo(data, n_jobs=1)
    # Folds start from the all-data fit, which saw the held-out demo: only converged folds
    # are free of it. Cold folds (from zeros) must give the same CR.
    ours_cold = skillcell_loo(data, n_jobs=2, warm_start=False)
    ratios = [p["seconds"] / o["seconds"] for o, p in zip(ours_runs, peer_runs, strict=True)]
    cpu_ratios = [
        p["cpu_seconds"] / o["cpu_seconds"] for o, p in zip(ours_runs, peer_runs, strict=True)
    ]
    return {
        "task": task,
        "n_demos": len(data.symbols),
        "n_states": data.n_states,
        "n_features": len(data.n_symbols),
        "n_samples": int(sum(len(y) for y in data.labels)),
        "repeat": repeat,
        "skillcell_s": ours["seconds"],
        "skillcell_s_spread": _spread([r["seconds"] for r in ours_runs]),
        "skillcell_cpu_s": ours["cpu_seconds"],
        "skillcell_1thread_s": ours_1["seconds"],
        "crfsuite_s": peer["seconds"],
        "crfsuite_s_spread": _spread([r["seconds"] for r in peer_runs]),
        "crfsuite_cpu_s": peer["cpu_seconds"],
        "ratio": float(np.median(ratios)),
        "ratio_spread": _spread(ratios),
        "ratio_cpu": float(np.median(cpu_ratios)),
        "ratio_1thread": peer["seconds"] / ours_1["seconds"],
        "skillcell_cr": ours["cr"],
        "skillcell_cold_start_cr": ours_cold["cr"],
        "skillcell_cold_start_s": ours_cold["seconds"],
        "crfsuite_cr": peer["cr"],
        "skillcell_fold_s": float(np.mean(ours["fold_seconds"])),
        "crfsuite_fold_s": float(np.mean(peer["fold_seconds"])),
        "skillcell_iterations": float(np.mean(ours["iterations"])),
        "skillcell_warm_start_iterations": ours["warm_start_iterations"],
        "crfsuite_iterations": float(np.mean(peer["iterations"])),
    }


def pipeline_stages(task: str, repeat: int, n_demos: int | None = None) -> dict:
    """Wall seconds per stage of ``learn_skill`` (what ``skillcell reproduce --task T
    --features pos,vel`` runs: the default, richer CRF with continuous features, and the HMM)."""
    from skillcell.learning.pipeline import learn_skill

    demos = synthetic.generate(task, n_demos=n_demos).demos
    config = LearnConfig.for_task(task, features="pos,vel")
    runs = [learn_skill(demos, config).report.seconds for _ in range(repeat)]
    return {stage: _spread([r[stage] for r in runs]) for stage in runs[0]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=["painting", "peening", "all"], default="all")
    parser.add_argument("--json", action="store_true", help="print JSON only")
    parser.add_argument(
        "--repeat", type=int, default=3, help="interleaved LOO runs of each side (median)"
    )
    parser.add_argument(
        "--pipeline",
        action="store_true",
        help="instead: wall seconds per stage of the whole learn_skill pipeline (pos,vel)",
    )
    parser.add_argument("--smoke", action="store_true", help="a tiny run: painting, 3 demos")
    args = parser.parse_args(argv)
    first_call = compile_seconds()
    tasks = ["painting", "peening"] if args.task == "all" else [args.task]
    n_demos = None
    if args.smoke:  # does the script still work (CI), not its figures
        tasks, n_demos, args.repeat = ["painting"], 3, 1
    if args.pipeline:
        stages = {task: pipeline_stages(task, max(1, args.repeat), n_demos) for task in tasks}
        if args.json:
            print(json.dumps({"pipeline": stages, "first_call_s": first_call}, indent=2))
            return 0
        for task, by_stage in stages.items():
            print(f"{task} learn_skill pos,vel, {max(1, args.repeat)} runs (median, min..max s):")
            for stage, s in by_stage.items():
                print(f"  {stage:<15} {s['median']:6.2f}  {s['min']:.2f}..{s['max']:.2f}")
        return 0
    rows = [run(task, max(1, args.repeat), n_demos) for task in tasks]
    if args.json:
        print(json.dumps({"rows": rows, "first_call_s": first_call, "l2": L2}, indent=2))
        return 0
    print(f"first CRF call in this process (numba cache load or compile): {first_call:.2f} s")
    print(f"L2: skillcell l2={L2:g}, crfsuite c2={L2 / 2:g}\n")
    header = (
        f"{'task':<9} {'demos':>5} {'states':>6} {'skillcell s':>11} {'1-thread s':>10} "
        f"{'crfsuite s':>10} {'ratio':>6} {'fold s ours/cs':>15} {'iters ours/cs':>14} "
        f"{'CR ours %':>9} {'CR cs %':>8}"
    )
    print(header)
    for r in rows:
        print(
            f"{r['task']:<9} {r['n_demos']:>5} {r['n_states']:>6} {r['skillcell_s']:>11.2f} "
            f"{r['skillcell_1thread_s']:>10.2f} {r['crfsuite_s']:>10.2f} {r['ratio']:>6.1f} "
            f"{r['skillcell_fold_s']:>7.3f}/{r['crfsuite_fold_s']:<7.3f} "
            f"{r['skillcell_iterations']:>6.1f}/{r['crfsuite_iterations']:<7.1f} "
            f"{100 * r['skillcell_cr']:>9.2f} {100 * r['crfsuite_cr']:>8.2f}"
        )
    for r in rows:
        s, c, q = r["skillcell_s_spread"], r["crfsuite_s_spread"], r["ratio_spread"]
        print(
            f"{r['task']}: {r['repeat']} runs, skillcell {s['min']:.2f}..{s['max']:.2f} s, "
            f"crfsuite {c['min']:.2f}..{c['max']:.2f} s, ratio {q['min']:.1f}..{q['max']:.1f}; "
            f"CPU s skillcell / crfsuite {r['skillcell_cpu_s']:.2f} / {r['crfsuite_cpu_s']:.2f} "
            f"(ratio {r['ratio_cpu']:.1f})"
        )
    for r in rows:
        print(
            f"{r['task']}: cold-start folds (no warm start) CR "
            f"{100 * r['skillcell_cold_start_cr']:.2f} % in {r['skillcell_cold_start_s']:.2f} s"
        )
    print(
        "\nskillcell iterations are per warm-started fold; the all-data fit they start from "
        "took "
        + ", ".join(f"{r['skillcell_warm_start_iterations']}" for r in rows)
        + " iterations and is included in skillcell s."
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
