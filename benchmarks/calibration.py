"""Cell calibration accuracy: ``base_T_tracker`` from 12 generated poses with tracker noise, and
what the remaining error does to an executed painting path.

For each seed: generate the calibration poses for the UR5 (``robot.calibration_poses``, the prior
is the robot's default layout, the hidden truth is the layout ``sim-tracker --marker`` uses by
default: 23/-17/12 mm and 1.5/-1/2° away, marker 73 mm off the flange), measure the marker as
the simulated tracker does (0.1 mm and 0.05° σ per axis), solve (``robot.handeye``) and compare
with the truth. Two measurement modes: one sample per pose (the worst case) and the average of
``--samples`` samples per pose (what ``skillcell calibrate`` does: 0.5 s at 100 Hz). Peers in
the same run: the closed-form start alone (Li et al. 2010, no refinement) and the uncalibrated
prior.

Then the painting skill (learned from the synthetic demonstrations; ``--smoke``: the first 300
samples of the intended path) is planned with ``robot.plan.plan_motion`` with the true and with
the estimated calibration (the seed with the worst estimate); the TCP paths of the two plans
(forward kinematics of every IK waypoint, in the base frame) are compared point by point.

Goals: estimated ``base_T_tracker`` within 0.5 mm and 0.1° of the truth (worst seed, 12 poses),
the painting path within 1 mm of the one planned with the true calibration.

    python benchmarks/calibration.py [--json] [--seeds 10] [--poses 12] [--samples 50] [--smoke]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np
import pinocchio as pin

from skillcell.learning.skill import GeneralizedTrajectory
from skillcell.learning.synthetic import generate
from skillcell.robot.calibration import CellCalibration, Frame
from skillcell.robot.calibration_poses import PoseOptions, generate_calibration_poses
from skillcell.robot.handeye import (
    HandEyeOptions,
    HandEyeResult,
    closed_form,
    se3_distance,
    solve_handeye,
)
from skillcell.robot.model import RobotModel
from skillcell.robot.plan import PlanError, plan_motion
from skillcell.service.calibration.procedure import average_pose
from skillcell.service.commands.sim_tracker import DEFAULT_FLANGE_T_MARKER, TRUTH_OFFSET
from skillcell.service.sim.marker import MarkerTruth, parse_frame


def measure(truth: MarkerTruth, flanges: list[pin.SE3], samples: int, rng) -> list[pin.SE3]:
    if samples == 1:
        return [truth.measure(a, rng) for a in flanges]
    return [average_pose([truth.measure(a, rng) for _ in range(samples)])[0] for a in flanges]


def figures(errors: list[tuple[float, float]]) -> dict[str, float]:
    mm = np.array([e[0] for e in errors]) * 1e3
    deg = np.degrees([e[1] for e in errors])
    return {
        "median_mm": round(float(np.median(mm)), 4),
        "worst_mm": round(float(mm.max()), 4),
        "median_deg": round(float(np.median(deg)), 5),
        "worst_deg": round(float(deg.max()), 5),
    }


def painting(smoke: bool) -> tuple[GeneralizedTrajectory, str]:
    task = generate("painting")
    if smoke:
        d = task.intended
        n = 300
        return GeneralizedTrajectory.from_path(d.times[:n], d.positions[:n]), "intended[:300]"
    from skillcell.learning.pipeline import learn_skill

    return learn_skill(task.demos).trajectory, "learn_skill (14 synthetic painting demos)"


def tcp_path(plan) -> np.ndarray:
    return plan.robot.tcp_positions(plan.joint_path.q)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--poses", type=int, default=12)
    parser.add_argument("--samples", type=int, default=50, help="samples averaged per pose")
    parser.add_argument("--smoke", action="store_true", help="2 seeds, a short path")
    args = parser.parse_args()
    seeds = 2 if args.smoke else args.seeds
    robot = RobotModel.load("ur5")
    layout = CellCalibration.default("ur5")
    prior = layout.base_T_tracker.to_se3()
    truth_y = parse_frame(TRUTH_OFFSET) * prior
    truth = MarkerTruth(truth_y, parse_frame(DEFAULT_FLANGE_T_MARKER))
    options = HandEyeOptions(leave_one_out=not args.smoke)
    rows: dict[str, list[tuple[float, float]]] = {"single": [], "averaged": [], "closed_form": []}
    estimates: list[tuple[float, pin.SE3]] = []
    loo_worst = []
    solve_s = []
    for seed in range(seeds):
        poses = generate_calibration_poses(
            robot, prior, options=replace(PoseOptions(), n_poses=args.poses, seed=seed)
        )
        if not hasattr(poses, "q"):
            print(json.dumps({"error": poses.reason, "seed": seed}))
            return 1
        rng = np.random.default_rng(1000 + seed)
        for mode, samples in (("single", 1), ("averaged", args.samples)):
            measured = measure(truth, poses.base_T_flange, samples, rng)
            began = time.perf_counter()
            result = solve_handeye(poses.base_T_flange, measured, options)
            solve_s.append(time.perf_counter() - began)
            if not isinstance(result, HandEyeResult):
                print(json.dumps({"error": result.reason, "kind": result.kind, "seed": seed}))
                return 1
            error = se3_distance(result.base_T_tracker, truth_y)
            rows[mode].append(error)
            if mode == "single":
                _, y0 = closed_form(poses.base_T_flange, measured)
                rows["closed_form"].append(se3_distance(y0, truth_y))
                estimates.append((error[0], result.base_T_tracker))
                if result.loo_position_mm.size:
                    loo_worst.append(float(result.loo_position_mm.max()))
    worst_estimate = max(estimates, key=lambda e: e[0])[1]
    trajectory, source = painting(args.smoke)
    plans = {}
    for name, base_T_tracker in (
        ("true", truth_y),
        ("estimated", worst_estimate),
        ("uncalibrated", prior),
    ):
        calibration = replace(layout, base_T_tracker=Frame.from_se3(base_T_tracker))
        plan = plan_motion(trajectory, robot, calibration)
        if isinstance(plan, PlanError):
            print(json.dumps({"error": plan.reason, "kind": plan.kind, "calibration": name}))
            return 1
        plans[name] = tcp_path(plan)
    deviation = {
        name: round(float(np.linalg.norm(plans[name] - plans["true"], axis=1).max()) * 1e3, 4)
        for name in ("estimated", "uncalibrated")
    }
    report = {
        "robot": "ur5",
        "poses": args.poses,
        "seeds": seeds,
        "noise": {"position_mm": 0.1, "rotation_deg": 0.05, "per": "axis, 1 sigma"},
        "samples_per_pose": {"single": 1, "averaged": args.samples},
        "base_T_tracker_error": {mode: figures(errors) for mode, errors in rows.items()},
        "prior_error": figures([se3_distance(prior, truth_y)]),
        "loo_worst_mm_median": round(float(np.median(loo_worst)), 4) if loo_worst else None,
        "solve_ms_median": round(float(np.median(solve_s)) * 1e3, 1),
        "path": {
            "source": source,
            "waypoints": int(plans["true"].shape[0]),
            "max_deviation_mm": deviation,
        },
    }
    single = report["base_T_tracker_error"]["single"]
    report["goals_met"] = {
        "within_0.5mm_0.1deg": bool(single["worst_mm"] <= 0.5 and single["worst_deg"] <= 0.1),
        "path_within_1mm": bool(deviation["estimated"] <= 1.0),
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for mode, values in report["base_T_tracker_error"].items():
            print(
                f"{mode:12s} median {values['median_mm']:.4f} mm {values['median_deg']:.5f}°, "
                f"worst {values['worst_mm']:.4f} mm {values['worst_deg']:.5f}° ({seeds} seeds)"
            )
        print(
            f"path ({source}, {report['path']['waypoints']} waypoints): estimated "
            f"{deviation['estimated']:.4f} mm, uncalibrated {deviation['uncalibrated']:.2f} mm"
        )
        print(f"goals met: {report['goals_met']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
