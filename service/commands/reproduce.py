"""``skillcell reproduce``: the paper's Tables 1 and 2 on synthetic demonstrations.

For each observed feature set: leave-one-out CR (mean ± std, %) of the CRF and of the HMM baseline
against ``S_init``, the number of key points, and the generalization error — the RMS distance
between the generalized trajectory and the noise-free intended path after aligning the two by DTW
(shape, not timing; :func:`skillcell.learning.dtw.aligned_rms`). The demos' own RMS deviation from
the intended path, measured the same way, is printed beside it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable

from skillcell.learning.config import LearnConfig
from skillcell.learning.dtw import aligned_rms
from skillcell.learning.pipeline import Progress, learn_skill
from skillcell.learning.synthetic import generate, task_names

TABLE_ROWS = {
    "painting": ("pos", "vel", "pos,vel"),
    "peening": ("pos", "vel", "pos,vel", "pos,vel,orient"),
}
FEATURE_CHOICES = ("pos", "vel", "pos,vel", "pos,vel,orient", "all")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "reproduce",
        help="the paper's Tables 1-2 (CRF vs HMM leave-one-out CR) on synthetic demonstrations",
        description=(
            "Generate the synthetic painting or peening demonstrations, learn from them and "
            "report, per feature set, the leave-one-out classification rates of the CRF and "
            "the HMM, the key points and the generalization error to the intended path."
        ),
    )
    parser.add_argument("--task", required=True, choices=task_names())
    parser.add_argument(
        "--features",
        choices=FEATURE_CHOICES,
        help="one feature set (all = pos,vel,orient); default: the task's table rows",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the synthetic demos")
    parser.add_argument(
        "--paper-model",
        action="store_true",
        help="the paper's plain CRF (symbol features only) instead of the richer default",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--plot", metavar="PNG", help="save a figure of the last row's skill")
    parser.set_defaults(handler=handle)


def handle(args: argparse.Namespace) -> int:
    synthetic = generate(args.task, seed=args.seed)
    intended = synthetic.intended.positions
    demo_rms_mm = (
        1000
        * sum(aligned_rms(d.positions, intended) for d in synthetic.demos)
        / len(synthetic.demos)
    )
    feature_sets = TABLE_ROWS[args.task] if args.features is None else (args.features,)
    rows = []
    skill = None
    for features in feature_sets:
        config = LearnConfig.for_task(args.task, features=features)
        if args.paper_model:
            config = config.plain()
        start = time.perf_counter()
        skill = learn_skill(synthetic.demos, config, progress=_progress_printer(features))
        seconds = time.perf_counter() - start
        report = skill.report
        rows.append(
            {
                "features": features,
                "crf_cr_mean": 100 * report.crf.mean,
                "crf_cr_std": 100 * report.crf.std,
                "hmm_cr_mean": None if report.hmm is None else 100 * report.hmm.mean,
                "hmm_cr_std": None if report.hmm is None else 100 * report.hmm.std,
                "n_keypoints": report.n_keypoints,
                "generalization_rms_mm": 1000 * aligned_rms(skill.trajectory.positions, intended),
                "demo_rms_mm": demo_rms_mm,
                "seconds": seconds,
                "crf_model": _model_description(config),
                "warnings": list(report.warnings),
            }
        )
    if args.plot and skill is not None:
        from skillcell.service.files.plots import plot_skill

        plot_skill(
            synthetic.demos,
            skill,
            args.plot,
            title=f"{args.task}, features {feature_sets[-1]}",
            intended=synthetic.intended,
        )
    result = {"task": args.task, "seed": args.seed, "n_demos": len(synthetic.demos), "rows": rows}
    if args.json:
        print(json.dumps(result))
    else:
        _print_table(result)
    return 0


def _model_description(config: LearnConfig) -> dict[str, object]:
    return {
        "continuous": config.continuous,
        "context": config.context,
        "observation_transitions": config.observation_transitions,
        "decode": config.decode,
    }


def _progress_printer(features: str) -> Callable[[Progress], None]:
    def show(progress: Progress) -> None:
        if progress.n_folds:
            text = f"{progress.stage} fold {progress.fold}/{progress.n_folds}"
        else:
            text = f"{progress.stage}: {progress.message}" if progress.message else progress.stage
        print(f"[{features}] {text}", file=sys.stderr, flush=True)

    return show


def _print_table(result: dict) -> None:
    print(
        f"task {result['task']}: {result['n_demos']} synthetic demonstrations, "
        f"seed {result['seed']}"
    )
    header = (
        f"{'features':<16}{'CRF CR %':>16}{'HMM CR %':>16}{'key pts':>9}"
        f"{'gen RMS mm':>12}{'demo RMS mm':>13}{'time s':>8}"
    )
    print(header)
    print("-" * len(header))
    for row in result["rows"]:
        hmm = (
            "—"
            if row["hmm_cr_mean"] is None
            else f"{row['hmm_cr_mean']:.2f} ± {row['hmm_cr_std']:.2f}"
        )
        print(
            f"{row['features']:<16}{row['crf_cr_mean']:>8.2f} ± {row['crf_cr_std']:<5.2f}"
            f"{hmm:>16}{row['n_keypoints']:>9}{row['generalization_rms_mm']:>12.2f}"
            f"{row['demo_rms_mm']:>13.2f}{row['seconds']:>8.1f}"
        )
    for warning in sorted({w for row in result["rows"] for w in row["warnings"]}):
        print(f"note: {warning}")
