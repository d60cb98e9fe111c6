"""Peak memory of one painting-scale CRF fit: skillcell vs python-crfsuite.

Each fit runs in its own child process (so neither sees the other's heap): it imports
everything, prepares the synthetic painting demonstrations (pos+vel, 32 symbols, all 14
demos), records its resident set, fits on all demonstrations, and reports the peak resident
set (``resource.getrusage(RUSAGE_SELF).ru_maxrss``) and the growth the fit caused. Arrays the
numba kernels allocate are outside ``tracemalloc``'s view, hence RSS. skillcell keeps
O(T·S) per sequence (emission potentials and normalized forward messages; two backward rows).

    python benchmarks/crf_memory.py [--json] [--task painting|peening]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time


def _rss_mib() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def child(which: str, task: str, n_demos: int | None = None) -> dict:
    import numpy as np

    from benchmarks.crf_vs_crfsuite import L2, task_data
    from skillcell.learning.crf import LinearChainCRF

    data = task_data(task, n_demos)
    if which == "skillcell":
        # Load the compiled kernels (numba cache) before measuring.
        LinearChainCRF(2, 2, max_iter=1).fit([np.zeros((3, 1), int)], [np.array([0, 1, 1])])
    before = _rss_mib()
    peak_before = _peak_mib()
    start = time.perf_counter()
    if which == "skillcell":
        crf = LinearChainCRF(data.n_states, data.n_symbols, l2=L2, n_jobs=2)
        crf.fit(data.symbols, data.labels)
        iterations = crf.n_iter_
    else:
        import pycrfsuite

        trainer = pycrfsuite.Trainer(algorithm="lbfgs", verbose=False)
        for sym, y in zip(data.symbols, data.labels, strict=True):
            trainer.append(
                [[f"f{f}={v}" for f, v in enumerate(r)] for r in sym], [str(v) for v in y]
            )
        trainer.set_params({"c1": 0.0, "c2": L2 / 2})
        with tempfile.TemporaryDirectory() as tmp:
            trainer.train(os.path.join(tmp, "m.crfsuite"))
        iterations = len(trainer.logparser.iterations)
    return {
        "model": which,
        "seconds": time.perf_counter() - start,
        "iterations": iterations,
        "rss_before_mib": before,
        "peak_rss_mib": _peak_mib(),
        "fit_growth_mib": _peak_mib() - max(before, peak_before),
        "n_samples": int(sum(len(y) for y in data.labels)),
        "n_states": data.n_states,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=["painting", "peening"], default="painting")
    parser.add_argument("--json", action="store_true", help="print JSON only")
    parser.add_argument("--smoke", action="store_true", help="a tiny run: 3 demos")
    parser.add_argument("--child", choices=["skillcell", "crfsuite"], help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    n_demos = 3 if args.smoke else None  # smoke: does the script still work (CI), not figures
    if args.child:
        print(json.dumps(child(args.child, args.task, n_demos)))
        return 0
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {**os.environ, "PYTHONPATH": root + os.pathsep + os.environ.get("PYTHONPATH", "")}
    rows = []
    for which in ("skillcell", "crfsuite"):
        out = subprocess.run(
            [
                sys.executable,
                os.path.abspath(__file__),
                "--child",
                which,
                "--task",
                args.task,
                *(["--smoke"] if args.smoke else []),
            ],
            capture_output=True,
            text=True,
            check=True,
            env=env,
            timeout=1800,
        )
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    if args.json:
        print(json.dumps({"task": args.task, "rows": rows}, indent=2))
        return 0
    print(
        f"{args.task}: one fit on all demos ({rows[0]['n_samples']} samples, "
        f"{rows[0]['n_states']} states)"
    )
    print(
        f"{'model':<10} {'fit s':>7} {'iters':>6} {'RSS before MiB':>14} {'peak RSS MiB':>12} "
        f"{'fit growth MiB':>14}"
    )
    for r in rows:
        print(
            f"{r['model']:<10} {r['seconds']:>7.2f} {r['iterations']:>6} "
            f"{r['rss_before_mib']:>14.1f} {r['peak_rss_mib']:>12.1f} "
            f"{r['fit_growth_mib']:>14.1f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
