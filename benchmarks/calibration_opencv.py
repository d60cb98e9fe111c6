"""Robot-world / hand-eye calibration against OpenCV: skillcell's ``solve_handeye`` beside
``cv2.calibrateRobotWorldHandEye`` (``CALIB_ROBOT_WORLD_HAND_EYE_SHAH`` and ``..._LI``) on the
same pose sets, measured the same way.

Pose sets: :func:`robot.calibration_poses.generate_calibration_poses` for the UR5 (the prior is
the robot's default layout; the hidden truth is the one ``benchmarks/calibration.py`` and
``sim-tracker`` use: the tracker 23/-17/12 mm and 1.5/-1/2° off the prior, the marker 73 mm off
the flange), one tracker sample per pose with the simulated tracker's noise (0.1 mm and 0.05° σ
per axis). Scenarios, each over ``--seeds`` seeds (pose set and noise drawn per seed):

* ``noise-12``, ``noise-20``: 12 and 20 poses (tilt ≤ 35°, twist ≤ 60°);
* ``small-rotations``: 12 poses with tilt ≤ 10° and twist ≤ 15° (a tracker that sees the marker
  only nearly face on);
* ``one-bad-of-15``: 15 poses, one of them (drawn per seed) measured 5 mm and 2° off in random
  directions (a half-occluded marker, a reflection).

OpenCV's convention: it solves ``cTw = cTg · gTb · bTw`` (camera on the gripper, a fixed world)
for ``wTb`` ("base2world") and ``cTg`` ("gripper2cam") from ``cTw`` ("world2cam") and ``gTb``
("base2gripper"). Inverting ``A_i X = Y B_i`` gives ``B_i⁻¹ Y⁻¹ = X⁻¹ A_i⁻¹``: the marker is
OpenCV's camera, the flange its gripper, the tracker its world, so world2cam = ``B_i⁻¹``,
base2gripper = ``A_i⁻¹``, and base2world = ``Y⁻¹``, gripper2cam = ``X⁻¹``. The run first checks
the mapping on noise-free data (both OpenCV methods and skillcell must recover the truth to
1e-6 m / rad; it prints the figures) and stops otherwise.

Figures per scenario and method: error of ``Y = base_T_tracker`` and ``X = flange_T_marker``
(mm, deg), median, RMS and worst over the seeds, and the sets refused (skillcell refuses, OpenCV
never does); for skillcell, the poses left out, whether the one left out was the bad one, and in
how many seeds (paired: same poses, same noise) its error is at or below each OpenCV method's.
Goals: skillcell at or below both OpenCV methods in every median, RMS and worst figure of every
scenario, and no set refused (every scenario has at most one bad pose).

Why 100 seeds by default: the worst of 10 is a noisy figure (the errors of two estimators
within 20 % of each other swap order in about one seed in five), so at 10 seeds a tie of the
worst ``X`` rotation (0.0575° against Li's 0.0573°) said nothing about the methods; over 100
seeds and more the comparison is stable. ``--first-seed`` runs another range of seeds, to check
that a figure does not belong to one range.

    python benchmarks/calibration_opencv.py [--json] [--seeds 100] [--first-seed 0] [--smoke]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pinocchio as pin

from skillcell.robot.calibration import CellCalibration
from skillcell.robot.calibration_poses import PoseOptions, generate_calibration_poses
from skillcell.robot.handeye import HandEyeResult, se3_distance, solve_handeye
from skillcell.robot.model import RobotModel
from skillcell.service.commands.sim_tracker import DEFAULT_FLANGE_T_MARKER, TRUTH_OFFSET
from skillcell.service.sim.marker import MarkerTruth, parse_frame

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the spoiled measurement (tests/harness/handeye_sets.py)
from harness.handeye_sets import spoil  # noqa: E402


@dataclass(frozen=True, eq=False)
class Estimate:
    """A solver's answer: ``X = flange_T_marker``, ``Y = base_T_tracker``, poses left out."""

    x: pin.SE3
    y: pin.SE3
    left_out: tuple[int, ...] = ()


#: A solver: (A_i, B_i) → its estimate, or the reason why it gives none.
Solver = Callable[[list[pin.SE3], list[pin.SE3]], "Estimate | str"]


@dataclass(frozen=True)
class Scenario:
    """A kind of pose set: its size, its rotations, and how many poses are spoiled."""

    name: str
    n_poses: int
    max_tilt_deg: float = 35.0
    max_twist_deg: float = 60.0
    bad_poses: int = 0
    bad_mm: float = 5.0
    bad_deg: float = 2.0


SCENARIOS = (
    Scenario("noise-12", 12),
    Scenario("noise-20", 20),
    Scenario("small-rotations", 12, max_tilt_deg=10.0, max_twist_deg=15.0),
    Scenario("one-bad-of-15", 15, bad_poses=1),
)
FIGURES = ("y_mm", "y_deg", "x_mm", "x_deg")
STATISTICS: dict[str, Callable[[np.ndarray], float]] = {
    "median": np.median,
    "rms": lambda v: np.sqrt(np.mean(v**2)),
    "worst": np.max,
}


def opencv_solver(method: int) -> Solver:
    """``cv2.calibrateRobotWorldHandEye`` with the mapping of the module docstring."""

    def solve(a_list: list[pin.SE3], b_list: list[pin.SE3]) -> Estimate | str:
        world2cam = [b.inverse() for b in b_list]
        base2gripper = [a.inverse() for a in a_list]
        try:
            r_bw, t_bw, r_gc, t_gc = cv2.calibrateRobotWorldHandEye(
                [m.rotation for m in world2cam],
                [m.translation.reshape(3, 1) for m in world2cam],
                [m.rotation for m in base2gripper],
                [m.translation.reshape(3, 1) for m in base2gripper],
                method=method,
            )
        except cv2.error as error:
            return f"OpenCV failed: {error}"
        tracker_T_base = pin.SE3(np.asarray(r_bw), np.asarray(t_bw).ravel())
        marker_T_flange = pin.SE3(np.asarray(r_gc), np.asarray(t_gc).ravel())
        return Estimate(marker_T_flange.inverse(), tracker_T_base.inverse())

    return solve


def skillcell_solver(a_list: list[pin.SE3], b_list: list[pin.SE3]) -> Estimate | str:
    """``solve_handeye`` with its defaults (the bad-pose screen on)."""
    result = solve_handeye(a_list, b_list)
    if not isinstance(result, HandEyeResult):
        return f"{result.kind}: {result.reason}"
    return Estimate(result.flange_T_marker, result.base_T_tracker, result.left_out)


SOLVERS: dict[str, Solver] = {
    "skillcell": skillcell_solver,
    "opencv-shah": opencv_solver(cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH),
    "opencv-li": opencv_solver(cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI),
}


def errors(estimate: Estimate, truth: MarkerTruth) -> dict[str, float]:
    x_m, x_rad = se3_distance(estimate.x, truth.flange_T_marker)
    y_m, y_rad = se3_distance(estimate.y, truth.base_T_tracker)
    return {
        "y_mm": y_m * 1e3,
        "y_deg": math.degrees(y_rad),
        "x_mm": x_m * 1e3,
        "x_deg": math.degrees(x_rad),
    }


def pose_set(
    robot: RobotModel, prior: pin.SE3, scenario: Scenario, seed: int
) -> list[pin.SE3] | str:
    options = PoseOptions(
        n_poses=scenario.n_poses,
        max_tilt_deg=scenario.max_tilt_deg,
        max_twist_deg=scenario.max_twist_deg,
        seed=seed,
    )
    poses = generate_calibration_poses(robot, prior, options=options)
    return poses.base_T_flange if hasattr(poses, "base_T_flange") else poses.reason


def convention_check(a_list: list[pin.SE3], truth: MarkerTruth) -> dict[str, float]:
    """Largest error (m or rad) of each solver on noise-free measurements."""
    exact = [truth.measure(a) for a in a_list]
    worst = {}
    for name, solve in SOLVERS.items():
        estimate = solve(a_list, exact)
        if isinstance(estimate, str):
            worst[name] = math.inf
            continue
        figures = errors(estimate, truth)
        worst[name] = max(
            figures["y_mm"] / 1e3,
            figures["x_mm"] / 1e3,
            math.radians(figures["y_deg"]),
            math.radians(figures["x_deg"]),
        )
    return worst


def run_scenario(
    robot: RobotModel, prior: pin.SE3, truth: MarkerTruth, scenario: Scenario, seeds: range
) -> dict[str, object]:
    rows: dict[str, list[dict[str, float]]] = {name: [] for name in SOLVERS}
    refused: dict[str, list[str]] = {name: [] for name in SOLVERS}
    seconds: dict[str, float] = dict.fromkeys(SOLVERS, 0.0)
    left_out, named_bad = 0, 0
    for seed in seeds:
        a_list = pose_set(robot, prior, scenario, seed)
        if isinstance(a_list, str):
            raise SystemExit(json.dumps({"error": a_list, "scenario": scenario.name, "seed": seed}))
        rng = np.random.default_rng(2000 + seed)
        b_list = [truth.measure(a, rng) for a in a_list]
        bad = rng.choice(len(a_list), size=scenario.bad_poses, replace=False)
        for i in bad:
            b_list[i] = spoil(b_list[i], rng, scenario.bad_mm, scenario.bad_deg)
        for name, solve in SOLVERS.items():
            began = time.perf_counter()
            estimate = solve(a_list, b_list)
            seconds[name] += time.perf_counter() - began
            if isinstance(estimate, str):
                refused[name].append(f"seed {seed}: {estimate}")
                continue
            rows[name].append(errors(estimate, truth))
            if name == "skillcell":
                left_out += len(estimate.left_out)
                named_bad += bool(len(bad)) and set(estimate.left_out) == {int(i) for i in bad}
    methods = {}
    for name in SOLVERS:
        values = {key: np.array([row[key] for row in rows[name]]) for key in FIGURES}
        methods[name] = {
            **{
                f"{key}_{stat}": (round(float(fn(v)), 5) if v.size else None)
                for key, v in values.items()
                for stat, fn in STATISTICS.items()
            },
            "refused": len(refused[name]),
            "refusals": refused[name],
            "solve_ms_mean": round(seconds[name] / len(seeds) * 1e3, 2),
        }
    ours = methods["skillcell"]
    ours["poses_left_out"] = left_out
    ours["bad_pose_named"] = f"{named_bad}/{len(seeds)}" if scenario.bad_poses else None
    if not refused["skillcell"]:
        # Paired: the same pose set and measurements for every solver in a seed.
        ours["seeds_at_or_below"] = {
            peer: {
                key: sum(
                    o[key] <= p[key] for o, p in zip(rows["skillcell"], rows[peer], strict=True)
                )
                for key in FIGURES
            }
            for peer in ("opencv-shah", "opencv-li")
        }
    return {
        "scenario": scenario.__dict__,
        "seeds": len(seeds),
        "first_seed": seeds.start,
        "methods": methods,
    }


def goals(scenarios: list[dict[str, object]]) -> dict[str, object]:
    """skillcell at or below both OpenCV methods in every figure; no set refused."""
    behind = []
    for row in scenarios:
        methods = row["methods"]
        ours = methods["skillcell"]
        for key in (f"{f}_{s}" for f in FIGURES for s in STATISTICS):
            for peer in ("opencv-shah", "opencv-li"):
                if ours[key] is None or ours[key] > methods[peer][key]:
                    behind.append(f"{row['scenario']['name']} {key} vs {peer}")
    refused = sum(row["methods"]["skillcell"]["refused"] for row in scenarios)
    return {
        "skillcell_at_or_below_opencv": not behind,
        "behind": behind,
        "no_refused_set": refused == 0,
    }


def print_table(report: dict[str, object]) -> None:
    check = report["convention_check_noise_free"]
    print(
        "noise-free check (largest error, m or rad): "
        + ", ".join(f"{k} {v:.1e}" for k, v in check.items())
    )
    first = report["scenarios"][0]
    print(f"seeds {first['first_seed']}..{first['first_seed'] + first['seeds'] - 1}")
    print(
        f"{'scenario':16s} {'method':12s} {'Y mm med/rms/worst':>22s} {'Y deg med/rms/worst':>22s} "
        f"{'X mm med/rms/worst':>22s} {'X deg med/rms/worst':>22s} {'refused':>7s}"
    )
    for row in report["scenarios"]:
        for name, m in row["methods"].items():
            cells = []
            for key, digits in (("y_mm", 3), ("y_deg", 4), ("x_mm", 3), ("x_deg", 4)):
                values = [m[f"{key}_{stat}"] for stat in STATISTICS]
                cells.append("-" if None in values else "/".join(f"{v:.{digits}f}" for v in values))
            extra = ""
            if name == "skillcell":
                extra = f"  left out {m['poses_left_out']}"
                if m["bad_pose_named"] is not None:
                    extra += f", bad pose named {m['bad_pose_named']}"
            print(
                f"{row['scenario']['name']:16s} {name:12s} {cells[0]:>22s} {cells[1]:>22s} "
                f"{cells[2]:>22s} {cells[3]:>22s} {m['refused']:>7d}{extra}"
            )
        paired = row["methods"]["skillcell"].get("seeds_at_or_below", {})
        for peer, counts in paired.items():
            print(
                f"{'':16s} skillcell at or below {peer} in "
                + ", ".join(f"{key} {n}/{row['seeds']}" for key, n in counts.items())
                + " seeds"
            )
    print(f"goals: {report['goals']}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--seeds", type=int, default=100, help="pose sets per scenario")
    parser.add_argument("--first-seed", type=int, default=0, help="the first pose set's seed")
    parser.add_argument("--smoke", action="store_true", help="1 seed per scenario")
    args = parser.parse_args()
    if args.seeds < 1 or args.first_seed < 0:
        parser.error("--seeds must be >= 1 and --first-seed >= 0")
    seeds = range(args.first_seed, args.first_seed + (1 if args.smoke else args.seeds))
    robot = RobotModel.load("ur5")
    prior = CellCalibration.default("ur5").base_T_tracker.to_se3()
    truth = MarkerTruth(parse_frame(TRUTH_OFFSET) * prior, parse_frame(DEFAULT_FLANGE_T_MARKER))
    first = pose_set(robot, prior, SCENARIOS[0], 0)
    if isinstance(first, str):
        print(json.dumps({"error": first}))
        return 1
    check = convention_check(first, truth)
    if max(check.values()) > 1e-6:
        print(json.dumps({"error": "a solver misses the noise-free truth", "check": check}))
        return 1
    began = time.perf_counter()
    scenarios = [run_scenario(robot, prior, truth, s, seeds) for s in SCENARIOS]
    report = {
        "robot": "ur5",
        "noise": {"position_mm": 0.1, "rotation_deg": 0.05, "per": "axis, 1 sigma"},
        "opencv": cv2.__version__,
        "convention_check_noise_free": {k: float(f"{v:.3g}") for k, v in check.items()},
        "scenarios": scenarios,
        "goals": goals(scenarios),
        "wall_s": round(time.perf_counter() - began, 1),
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print_table(report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
