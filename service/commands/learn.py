"""``skillcell learn DIR --out SKILL``: learn a skill offline from a folder of CSV demos.

The output is ``.npz`` (arrays ``t``, ``position``, ``orientation`` when the demos had one,
``keypoint_t``, ``keypoint_position``, ``crf_cr``, ``hmm_cr``, ``demo_keypoint_t`` and a JSON
``report``) or ``.json`` (the same as lists). Bad input exits with status 2 and a message that
names the file and line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from skillcell.learning.config import LearnConfig
from skillcell.learning.pipeline import Progress, learn_skill
from skillcell.learning.skill import Skill
from skillcell.service.files.demo_csv import DemoFileError, load_demo_folder

OUTPUT_SUFFIXES = (".npz", ".json")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "learn",
        help="learn a skill offline from a folder of CSV demonstrations",
        description=(
            "Learn a generalized trajectory from DIR/*.csv (one demonstration per file, header "
            "t,x,y,z optionally followed by qx,qy,qz,qw; seconds and metres)."
        ),
    )
    parser.add_argument("folder", metavar="DIR", help="folder of CSV demonstrations")
    parser.add_argument("--out", required=True, metavar="SKILL", help="output .npz or .json")
    parser.add_argument(
        "--features", help="observed features, e.g. pos,vel (default: the preset's)"
    )
    parser.add_argument(
        "--task-preset",
        choices=("painting", "peening"),
        help="the paper's LBG sizes for the task (default: none, the key-point cluster count "
        "is chosen from the data)",
    )
    parser.add_argument("--no-hmm", action="store_true", help="skip the HMM baseline")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--plot", metavar="PNG", help="save a figure of the skill")
    parser.set_defaults(handler=handle)


def handle(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix.lower() not in OUTPUT_SUFFIXES:
        return _fail(f"--out must end in .npz or .json, got {out.name!r}")
    try:
        demos = load_demo_folder(Path(args.folder))
    except DemoFileError as exc:
        return _fail(str(exc))
    options: dict[str, object] = {"run_hmm": not args.no_hmm}
    if args.features:
        options["features"] = args.features
    try:
        if args.task_preset:
            config = LearnConfig.for_task(args.task_preset, **options)
        else:
            config = LearnConfig(**options)
        skill = learn_skill(demos, config, progress=_show_progress)
    except ValueError as exc:
        return _fail(str(exc))
    write_skill(skill, out, [demo.name for demo in demos])
    summary = report_dict(skill, [demo.name for demo in demos])
    summary["out"] = str(out)
    if args.plot:
        from skillcell.service.files.plots import plot_skill

        plot_skill(demos, skill, Path(args.plot), title=f"{Path(args.folder).name}")
        summary["plot"] = args.plot
    if args.json:
        print(json.dumps(summary))
    else:
        hmm = summary["hmm_cr_mean"]
        print(
            f"learned from {summary['n_demos']} demos ({summary['features']}): "
            f"{summary['n_keypoints']} key points, CRF CR {summary['crf_cr_mean']:.2f} %"
            + ("" if hmm is None else f", HMM CR {hmm:.2f} %")
            + f", {summary['n_clusters']} key-point clusters"
            + f", reference demo {summary['reference_demo_name']} -> {out}"
        )
        for excluded in summary["excluded_demos"]:
            print(
                f"excluded {excluded['name']} (distance {excluded['distance']:.3g}): "
                f"{excluded['reason']}"
            )
        if report_has_process := summary["process_switches"]:
            n_on = sum(1 for switch in report_has_process if switch["on"])
            print(
                f"process signal from {summary['process_demos']} demos: {n_on} strokes, "
                f"switch spread across demos up to {summary['process_spread_mm']:.1f} mm "
                "along the path"
            )
        for warning in summary["warnings"]:
            if not warning.startswith("excluded "):  # printed above
                print(f"note: {warning}")
    return 0


def report_dict(skill: Skill, names: list[str] | None = None) -> dict[str, object]:
    """The learn report as plain JSON-able values (CR in percent).

    ``names``: of the demonstrations given, for the used and excluded ones (the per-demo lists
    follow ``used_demos``, indices into the demonstrations given).
    """
    report = skill.report
    used = list(report.learned_from)
    names = names or [f"#{i}" for i in range(max(used, default=-1) + 1)]
    return {
        "features": report.features,
        "n_demos": report.n_demos,
        "used_demos": used,
        "used_demo_names": [names[i] for i in used],
        "excluded_demos": [dataclasses.asdict(e) for e in report.excluded_demos],
        "n_clusters": report.n_clusters,
        "placed_keypoints": report.placed_keypoints,
        "n_keypoints": report.n_keypoints,
        "n_states": report.n_states,
        "crf_cr": [100 * x for x in report.crf.per_demo],
        "crf_cr_mean": 100 * report.crf.mean,
        "hmm_cr": None if report.hmm is None else [100 * x for x in report.hmm.per_demo],
        "hmm_cr_mean": None if report.hmm is None else 100 * report.hmm.mean,
        "reference_demo": report.reference_demo,
        "reference_demo_name": names[used[report.reference_demo]],
        "seconds": report.seconds,
        "warnings": list(report.warnings),
        "process_demos": report.process_demos,
        "process_switches": [dataclasses.asdict(s) for s in report.process_switches],
        "process_spread_mm": report.process_spread_mm,
    }


def write_skill(skill: Skill, path: Path, names: list[str] | None = None) -> None:
    """Save the trajectory, key points and CRs as ``.npz`` or ``.json``."""
    trajectory = skill.trajectory
    report = skill.report
    arrays: dict[str, np.ndarray] = {
        "t": trajectory.times,
        "position": trajectory.positions,
        "keypoint_t": trajectory.keypoint_times,
        "keypoint_position": trajectory.keypoint_positions,
        "crf_cr": np.asarray(report.crf.per_demo),
        "demo_keypoint_t": np.asarray(report.keypoint_times),
    }
    if trajectory.orientations is not None:
        arrays["orientation"] = trajectory.orientations
    if report.hmm is not None:
        arrays["hmm_cr"] = np.asarray(report.hmm.per_demo)
    if trajectory.process is not None:
        arrays["process_switch_t"] = trajectory.process.switch_times
        arrays["process_switch_on"] = trajectory.process.switch_on
        arrays["process_level"] = trajectory.process.level
    if path.suffix.lower() == ".npz":
        np.savez(path, report=np.array(json.dumps(report_dict(skill, names))), **arrays)
    else:
        data = {name: value.tolist() for name, value in arrays.items()}
        data["report"] = report_dict(skill, names)
        path.write_text(json.dumps(data))


def _show_progress(progress: Progress) -> None:
    if progress.n_folds:
        print(f"{progress.stage} fold {progress.fold}/{progress.n_folds}", file=sys.stderr)
    else:
        print(f"{progress.stage}: {progress.message}".rstrip(": "), file=sys.stderr)


def _fail(message: str) -> int:
    print(f"skillcell learn: error: {message}", file=sys.stderr)
    return 2
