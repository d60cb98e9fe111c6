"""Fidelity and smoothness of the generalized trajectory, and what the robot makes of it.

For each task (synthetic demos, ``learning.synthetic.generate(task, seed=...)``, the paper
preset, pos+vel) runs ``learning.pipeline.learn_skill`` and measures against the noise-free
intended path (the peer, measured in the same run):

* generalization error to the intended path after DTW alignment (shape, not timing;
  ``learning.dtw.aligned_rms``): RMS and max over the matched pairs, mm; the same for the
  demos themselves (mean over demos of their RMS, and their max);
* Cartesian speed (m/s), acceleration (m/s²) and jerk (m/s³) by finite differences at the
  sample rate: median, p99, max, for the generalized path and the intended path, and the jerk
  ratios generalized / intended; the largest sample-to-sample step (mm) of each and the speed
  at the first and last sample (at rest = ~0);
* the planned skill duration for the robot (``robot.plan.plan_motion``, default calibration,
  speed scale 1) of the generalized path vs its own time line (as demonstrated: the reference
  demo's duration) and vs the intended path's plan.

Goals (docs in ``learning/config.py``): error below the demos' own deviation, jerk p99 within
~2× the intended path's, no jump, planned duration within ~1.3× of the demonstrated.

    python benchmarks/generalization.py [--json] [--task painting|peening|all] [--seed 0]
        [--robot ur5] [--no-plan] [--generalization barycenter|paper]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from skillcell.learning.config import LearnConfig
from skillcell.learning.dtw import dtw
from skillcell.learning.pipeline import learn_skill
from skillcell.learning.skill import GeneralizedTrajectory
from skillcell.learning.synthetic import generate


def aligned_errors_mm(path: np.ndarray, intended: np.ndarray) -> tuple[float, float]:
    """RMS and max distance (mm) over the DTW-matched pairs (as ``aligned_rms``)."""
    pairs = dtw(path, intended, band=0.2).path
    distance = np.linalg.norm(path[pairs[:, 0]] - intended[pairs[:, 1]], axis=1) * 1e3
    return float(np.sqrt(np.mean(distance**2))), float(distance.max())


def motion_statistics(times: np.ndarray, positions: np.ndarray) -> dict[str, float]:
    """Median, p99 and max of speed, acceleration and jerk norms; largest step; end speeds."""
    dt = np.diff(times)
    velocity = np.diff(positions, axis=0) / dt[:, None]
    acceleration = np.diff(velocity, axis=0) / dt[1:, None]
    jerk = np.diff(acceleration, axis=0) / dt[2:, None]
    out: dict[str, float] = {}
    for name, values in (("speed", velocity), ("acc", acceleration), ("jerk", jerk)):
        norm = np.linalg.norm(values, axis=1)
        out[f"{name}_median"] = float(np.median(norm))
        out[f"{name}_p99"] = float(np.percentile(norm, 99))
        out[f"{name}_max"] = float(norm.max())
    out["step_max_mm"] = float(np.linalg.norm(np.diff(positions, axis=0), axis=1).max() * 1e3)
    out["speed_first"] = float(np.linalg.norm(velocity[0]))
    out["speed_last"] = float(np.linalg.norm(velocity[-1]))
    return out


def planned_skill_duration(trajectory: GeneralizedTrajectory, robot: object) -> float | str:
    from skillcell.robot.plan import PlanError, plan_motion

    plan = plan_motion(trajectory, robot)
    if isinstance(plan, PlanError):
        return f"{plan.kind}: {plan.reason}"
    return float(plan.skill_duration)


def measure(
    task: str,
    seed: int,
    robot: object | None,
    n_demos: int | None = None,
    generalization: str = "barycenter",
) -> dict[str, object]:
    synthetic = generate(task, seed=seed, n_demos=n_demos)
    intended = synthetic.intended
    start = time.perf_counter()
    skill = learn_skill(synthetic.demos, LearnConfig.for_task(task, generalization=generalization))
    learn_s = time.perf_counter() - start
    trajectory = skill.trajectory
    rms, worst = aligned_errors_mm(trajectory.positions, intended.positions)
    demo_errors = [aligned_errors_mm(d.positions, intended.positions) for d in synthetic.demos]
    learned = motion_statistics(trajectory.times, trajectory.positions)
    peer = motion_statistics(intended.times, intended.positions)
    row: dict[str, object] = {
        "task": task,
        "seed": seed,
        "learn_s": learn_s,
        "generalization_rms_mm": rms,
        "generalization_max_mm": worst,
        "demos_rms_mm": float(np.mean([e[0] for e in demo_errors])),
        "demos_max_mm": float(np.max([e[1] for e in demo_errors])),
        "generalized": learned,
        "intended": peer,
        "jerk_p99_ratio": learned["jerk_p99"] / peer["jerk_p99"],
        "jerk_max_ratio": learned["jerk_max"] / peer["jerk_max"],
        "step_max_ratio": learned["step_max_mm"] / peer["step_max_mm"],
        "duration_demonstrated_s": float(trajectory.times[-1] - trajectory.times[0]),
        "duration_demos_mean_s": float(
            np.mean([d.times[-1] - d.times[0] for d in synthetic.demos])
        ),
    }
    if robot is not None:
        planned = planned_skill_duration(trajectory, robot)
        intended_trajectory = GeneralizedTrajectory.from_path(
            intended.times, intended.positions, intended.orientations
        )
        planned_intended = planned_skill_duration(intended_trajectory, robot)
        row["planned_skill_s"] = planned
        row["planned_intended_s"] = planned_intended
        row["duration_intended_s"] = float(intended.times[-1])
        if isinstance(planned, float):
            row["planned_ratio"] = planned / row["duration_demonstrated_s"]
        if isinstance(planned_intended, float):
            row["planned_intended_ratio"] = planned_intended / float(intended.times[-1])
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--task", choices=("painting", "peening", "all"), default="all")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--robot", default="ur5")
    parser.add_argument("--no-plan", action="store_true", help="skip the robot's time planning")
    parser.add_argument("--smoke", action="store_true", help="a tiny run: painting, 3 demos")
    parser.add_argument(
        "--generalization",
        choices=("barycenter", "paper"),
        default="barycenter",
        help="LearnConfig.generalization (paper = the spline through the key points)",
    )
    args = parser.parse_args()
    robot = None
    if not args.no_plan:
        from skillcell.robot.model import RobotModel

        robot = RobotModel.load(args.robot)
    tasks = ("painting", "peening") if args.task == "all" else (args.task,)
    n_demos = None
    if args.smoke:  # does the script still work (CI), not its figures
        tasks, n_demos = ("painting",), 3
    rows = [measure(task, args.seed, robot, n_demos, args.generalization) for task in tasks]
    result = {
        "robot": None if args.no_plan else args.robot,
        "rows": rows,
        "load_average_1min": os.getloadavg()[0],
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    for row in rows:
        print(f"== {row['task']} (seed {row['seed']}), learned in {row['learn_s']:.1f} s")
        print(
            f"error to intended: rms {row['generalization_rms_mm']:.2f} mm, max "
            f"{row['generalization_max_mm']:.2f} mm; demos rms {row['demos_rms_mm']:.2f} mm, "
            f"max {row['demos_max_mm']:.2f} mm"
        )
        for name in ("speed", "acc", "jerk"):
            g, i = row["generalized"], row["intended"]
            print(
                f"{name:>5} median/p99/max generalized {g[name + '_median']:.2f} / "
                f"{g[name + '_p99']:.2f} / {g[name + '_max']:.2f}   intended "
                f"{i[name + '_median']:.2f} / {i[name + '_p99']:.2f} / {i[name + '_max']:.2f}"
            )
        print(
            f"step max {row['generalized']['step_max_mm']:.2f} mm (intended "
            f"{row['intended']['step_max_mm']:.2f}); end speeds "
            f"{row['generalized']['speed_first']:.4f} / {row['generalized']['speed_last']:.4f} m/s"
        )
        if "planned_skill_s" in row:
            print(
                f"planned skill {row['planned_skill_s']} s vs demonstrated "
                f"{row['duration_demonstrated_s']:.2f} s (ratio {row.get('planned_ratio')}); "
                f"intended path planned {row['planned_intended_s']} s of "
                f"{row['duration_intended_s']:.2f} s"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
