"""IK benchmark: cold solves of random reachable poses, and the warm-started painting path.

1. For ur5 and panda: N poses from random joint configurations within the limits (shrunk by the
   IK's position margin), each solved from another random configuration (``solve_cold``:
   Levenberg–Marquardt with random restarts). Success rate, median / p99 / mean time,
   iterations, and the worst position / orientation error of the successes.
2. Peer, same run, same poses (the first ``--peer`` of them): the classic closed-loop IK of
   Pinocchio's documentation — damped pseudo-inverse on ``log6`` with a fixed step and damping,
   ``np.linalg.solve`` per iteration, same tolerances and restart budget. Ratio = peer / ours.
3. The synthetic painting path (learning.synthetic, intended path, default calibration, 5-D):
   time per warm-started waypoint (median and mean), max position and orientation error.

Goals: success ≥ 99.5 %, median ≤ 1 ms cold, ≤ 0.1 ms per warm waypoint, error ≤ 0.05 mm.
Times are wall-clock on whatever else the machine runs: the load average is printed.

    python benchmarks/ik.py [--json] [--poses 10000] [--peer 1000] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np
import pinocchio as pin

from skillcell.learning.synthetic import generate
from skillcell.robot.calibration import CellCalibration
from skillcell.robot.ik import IKOptions, IKSolver
from skillcell.robot.model import RobotModel
from skillcell.robot.path_ik import PathIKSolver
from skillcell.robot.plan import PATH_IK_OPTIONS


def _poses(robot: RobotModel, solver: IKSolver, n: int, seed: int):
    rng = np.random.default_rng(seed)
    lower, upper = solver.limits.safe_lower, solver.limits.safe_upper
    targets = [robot.tcp_pose(rng.uniform(lower, upper)) for _ in range(n)]
    starts = [rng.uniform(lower, upper) for _ in range(n)]
    return targets, starts


def _errors(robot: RobotModel, q: np.ndarray, target: pin.SE3) -> tuple[float, float]:
    reached = robot.tcp_pose(q)
    return (
        float(np.linalg.norm(reached.translation - target.translation)),
        float(np.linalg.norm(pin.log3(reached.rotation.T @ target.rotation))),
    )


def cold_solves(robot: RobotModel, n: int, seed: int) -> dict:
    solver = IKSolver(robot)
    targets, starts = _poses(robot, solver, n, seed)
    rng = np.random.default_rng(seed + 1)
    solver.solve_cold(targets[0], starts[0], rng)  # load numba's cached kernels first
    times, iterations, ok, worst_p, worst_r = [], [], 0, 0.0, 0.0
    for target, start in zip(targets, starts, strict=True):
        t0 = time.perf_counter()
        result = solver.solve_cold(target, start, rng)
        times.append(time.perf_counter() - t0)
        iterations.append(result.iterations)
        if result.success:
            ok += 1
            p, r = _errors(robot, result.q, target)
            worst_p, worst_r = max(worst_p, p), max(worst_r, r)
    t = np.array(times) * 1e3
    return {
        "robot": robot.name,
        "poses": n,
        "success_rate": ok / n,
        "median_ms": float(np.median(t)),
        "p99_ms": float(np.percentile(t, 99)),
        "mean_ms": float(np.mean(t)),
        "median_iterations": float(np.median(iterations)),
        "max_position_error_mm": worst_p * 1e3,
        "max_orientation_error_deg": math.degrees(worst_r),
    }


def peer_clik(
    robot: RobotModel,
    target: pin.SE3,
    q0: np.ndarray,
    rng,
    options: IKOptions,
    lower: np.ndarray,
    upper: np.ndarray,
) -> tuple[bool, np.ndarray, int]:
    """Pinocchio's documented CLIK: v = -Jᵀ (J Jᵀ + λI)⁻¹ e, q ← q + v·dt, with restarts."""
    model, data, frame = robot.model, robot.new_data(), robot.tcp_frame_id
    eps, step, damp = options.position_tolerance, 0.5, 1e-6
    used = 0
    q = q0.copy()
    for _ in range(options.restarts + 1):
        for _ in range(200):
            used += 1
            pin.forwardKinematics(model, data, q)
            current = pin.updateFramePlacement(model, data, frame)
            error_frame = current.actInv(target)
            err = pin.log6(error_frame).vector
            if (
                np.linalg.norm(err[:3]) < eps
                and np.linalg.norm(err[3:]) < options.orientation_tolerance
            ):
                return True, q, used
            jac = pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL)
            jac = -pin.Jlog6(error_frame.inverse()) @ jac
            v = -jac.T @ np.linalg.solve(jac @ jac.T + damp * np.eye(6), err)
            q = np.clip(q + v * step, lower, upper)
        q = rng.uniform(lower, upper)
    return False, q, used


def peer_comparison(robot: RobotModel, n: int, seed: int) -> dict:
    ours = IKSolver(robot)
    targets, starts = _poses(robot, ours, n, seed)
    rng = np.random.default_rng(seed + 1)
    options = IKOptions(restarts=5)
    lower, upper = ours.limits.safe_lower, ours.limits.safe_upper
    t_ours, ok_ours, t_peer, ok_peer = [], 0, [], 0
    for target, start in zip(targets, starts, strict=True):
        t0 = time.perf_counter()
        ok_ours += ours.solve_cold(target, start, rng).success
        t_ours.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        ok_peer += peer_clik(robot, target, start, rng, options, lower, upper)[0]
        t_peer.append(time.perf_counter() - t0)
    ours_ms, peer_ms = np.median(t_ours) * 1e3, np.median(t_peer) * 1e3
    return {
        "robot": robot.name,
        "poses": n,
        "peer": "pinocchio-docs CLIK (log6, Jlog6, fixed step 0.5, damping 1e-6, np.linalg.solve)",
        "ours_success_rate": ok_ours / n,
        "peer_success_rate": ok_peer / n,
        "ours_median_ms": float(ours_ms),
        "peer_median_ms": float(peer_ms),
        "median_ratio_peer_over_ours": float(peer_ms / ours_ms),
        "mean_ratio_peer_over_ours": float(np.mean(t_peer) / np.mean(t_ours)),
    }


def painting_path() -> dict:
    calibration = CellCalibration.default("ur5")
    robot = RobotModel.load("ur5", calibration.flange_T_tcp.to_se3())
    solver = IKSolver(robot, mode="5d")
    intended = generate("painting", n_demos=1).intended
    targets = calibration.tcp_targets(intended.positions, intended.orientations)
    path_solver = PathIKSolver(solver)
    q0 = path_solver.start_candidates(targets[0], robot.home, "5d")[0]
    times, q = [], q0
    max_p = max_r = 0.0
    for target in targets:
        t0 = time.perf_counter()
        result = solver.solve(target, q)
        times.append(time.perf_counter() - t0)
        if not result.success:
            return {"error": f"painting path failed: {result.reason}"}
        q = result.q
        max_p, max_r = max(max_p, result.position_error), max(max_r, result.orientation_error)
    # plan_motion solves paths to ~machine precision (PATH_IK_OPTIONS): one more step each.
    tight, tight_times, q = IKSolver(robot, options=PATH_IK_OPTIONS, mode="5d"), [], q0
    for target in targets:
        t0 = time.perf_counter()
        q = tight.solve(target, q).q
        tight_times.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    whole = path_solver.solve(targets, robot.home)
    whole_s = time.perf_counter() - t0
    t = np.array(times) * 1e3
    return {
        "robot": "ur5",
        "waypoints": len(targets),
        "mode": "5d",
        "warm_median_ms_per_waypoint": float(np.median(t)),
        "warm_mean_ms_per_waypoint": float(np.mean(t)),
        "max_position_error_mm": max_p * 1e3,
        "max_tool_axis_error_deg": math.degrees(max_r),
        "warm_median_ms_per_waypoint_plan_tolerance": float(np.median(tight_times) * 1e3),
        "whole_path_solve_s": whole_s,
        "whole_path_note": "start selection + 2 candidate paths + checks (PathIKSolver.solve)",
        "whole_path_ok": not hasattr(whole, "kind"),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--poses", type=int, default=10_000, help="random poses per robot")
    parser.add_argument("--peer", type=int, default=1000, help="poses for the peer comparison")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--smoke", action="store_true", help="a tiny run: 200 and 50 poses")
    args = parser.parse_args()
    if args.smoke:  # does the script still work (CI), not its figures
        args.poses, args.peer = 200, 50
    report: dict = {"load_average_1min": os.getloadavg()[0], "cold": [], "peer": []}
    for name in ("ur5", "panda"):
        robot = RobotModel.load(name)
        report["cold"].append(cold_solves(robot, args.poses, args.seed))
        if args.peer > 0:
            report["peer"].append(peer_comparison(robot, args.peer, args.seed + 100))
    report["painting"] = painting_path()
    cold_ok = all(r["success_rate"] >= 0.995 and r["median_ms"] <= 1.0 for r in report["cold"])
    paint = report["painting"]
    report["goals_met"] = {
        "cold_success_and_median": cold_ok,
        "warm_waypoint_le_0.1ms": paint.get("warm_median_ms_per_waypoint", 1e9) <= 0.1,
        "position_error_le_0.05mm": paint.get("max_position_error_mm", 1e9) <= 0.05
        and all(r["max_position_error_mm"] <= 0.05 for r in report["cold"]),
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for r in report["cold"]:
            print(
                f"{r['robot']:6s} cold: {r['success_rate']:.2%} ok, median {r['median_ms']:.3f} ms,"
                f" p99 {r['p99_ms']:.2f} ms, max error {r['max_position_error_mm']:.5f} mm"
            )
        for r in report["peer"]:
            print(
                f"{r['robot']:6s} peer CLIK: {r['peer_success_rate']:.2%} ok, median "
                f"{r['peer_median_ms']:.3f} ms vs ours {r['ours_median_ms']:.3f} ms "
                f"(×{r['median_ratio_peer_over_ours']:.1f})"
            )
        print(f"painting: {paint}")
        print(f"goals: {report['goals_met']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
