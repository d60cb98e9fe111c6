"""Path fidelity of a full painting execution: executed TCP vs the learned Cartesian trajectory.

Plans the painting skill (``learning.pipeline.learn_skill`` on the synthetic demonstrations, or
with ``--source intended`` the noise-free intended path) for the robot with the default
calibration, runs the whole ``SetpointStream`` (approach + skill) and measures:

* deviation of the executed TCP (forward kinematics of every setpoint of the skill phase) from
  the learned trajectory at the same path time — max and RMS in mm — and from the nearest point
  of the learned path (purely geometric);
* limit violations of the setpoints by differencing positions (position, velocity,
  acceleration, jerk) and the peak fraction of each limit;
* planned duration vs nominal (as demonstrated) vs executed;
* microseconds per ``update()`` (median, p99) and planning time.

Peer, same run: ruckig fed the same reference state one cycle ahead *without*
``minimum_duration`` (plain time-optimal state-to-state each cycle), for its deviation.

Goal: ≤ 0.5 mm max deviation at nominal speed, zero limit violations.

    python benchmarks/path_fidelity.py [--json] [--source learned|intended] [--robot ur5]
        [--rate 500] [--speed 1.0] [--smoke]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
from ruckig import InputParameter, OutputParameter, Result, Ruckig, RuckigError
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree

from skillcell.learning.skill import GeneralizedTrajectory
from skillcell.learning.synthetic import generate
from skillcell.robot.limits import JointLimits
from skillcell.robot.model import RobotModel
from skillcell.robot.otg import Phase
from skillcell.robot.plan import MotionPlan, PlanError, plan_motion


def learned_trajectory(
    source: str, n_samples: int | None = None
) -> tuple[GeneralizedTrajectory, str, float]:
    task = generate("painting")
    t0 = time.perf_counter()
    if source == "learned":
        from skillcell.learning.pipeline import learn_skill

        trajectory = learn_skill(task.demos).trajectory
        return (
            trajectory,
            "learning.pipeline.learn_skill (14 synthetic painting demos)",
            (time.perf_counter() - t0),
        )
    d, n = task.intended, n_samples
    trajectory = GeneralizedTrajectory.from_path(d.times[:n], d.positions[:n], d.orientations[:n])
    return trajectory, "learning.synthetic intended painting path (noise-free)", 0.0


def violations(q: np.ndarray, limits: JointLimits, dt: float) -> tuple[dict, dict]:
    """Counts of samples over each limit (positions differenced) and peak fractions."""
    tol = 1e-6
    v = np.diff(q, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    j = np.diff(a, axis=0) / dt
    counts = {
        "position": int(np.sum((q < limits.lower - 1e-9) | (q > limits.upper + 1e-9))),
    }
    peaks = {}
    for name, values, bound in (
        ("velocity", v, limits.velocity),
        ("acceleration", a, limits.acceleration),
        ("jerk", j, limits.jerk),
    ):
        ratio = np.abs(values) / bound
        counts[name] = int(np.sum(ratio > 1.0 + tol))
        peaks[name] = float(ratio.max())
    return counts, peaks


def deviation_mm(
    plan: MotionPlan, trajectory: GeneralizedTrajectory, q: np.ndarray, reference_time: np.ndarray
) -> dict:
    tcp = plan.robot.tcp_positions(q)
    times = np.asarray(trajectory.times)
    path_time = plan.timing.path_time(reference_time) * plan.speed_scale + times[0]
    learned = CubicSpline(times, plan.calibration.tracker_to_base(trajectory.positions))
    taught = learned(np.clip(path_time, times[0], times[-1]))
    synced = np.linalg.norm(tcp - taught, axis=1) * 1e3
    dense = learned(np.linspace(times[0], times[-1], 200 * len(times)))  # sharp turns: fine
    return {
        "max_mm": float(synced.max()),
        "rms_mm": float(np.sqrt(np.mean(synced**2))),
        "geometric_max_mm": float(_distance_to_polyline(tcp, dense).max() * 1e3),
    }


def _distance_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance of each point to the polyline through ``line`` (its nearest vertex's segments)."""
    _, index = cKDTree(line).query(points)
    best = np.full(len(points), np.inf)
    for offset in (-1, 0):
        i = np.clip(index + offset, 0, len(line) - 2)
        a, b = line[i], line[i + 1]
        ab = b - a
        u = np.clip(
            np.sum((points - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-30), 0.0, 1.0
        )
        best = np.minimum(best, np.linalg.norm(points - (a + u[:, None] * ab), axis=1))
    return best


def peer_plain_ruckig(plan: MotionPlan, trajectory: GeneralizedTrajectory) -> dict:
    """ruckig fed the reference one cycle ahead without minimum_duration."""
    ref, n, dt = plan.reference, plan.limits.n_joints, 1.0 / plan.rate_hz
    otg, inp, out = Ruckig(n, dt), InputParameter(n), OutputParameter(n)
    inp.max_velocity = plan.limits.velocity.tolist()
    inp.max_acceleration = plan.limits.acceleration.tolist()
    inp.max_jerk = plan.limits.jerk.tolist()
    inp.current_position, inp.current_velocity = ref.q[0].tolist(), [0.0] * n
    inp.current_acceleration = [0.0] * n
    qs = []
    for k in range(1, ref.q.shape[0]):
        inp.target_position = ref.q[k].tolist()
        inp.target_velocity = ref.qd[k].tolist()
        inp.target_acceleration = ref.qdd[k].tolist()
        try:
            result = otg.update(inp, out)
        except RuckigError as error:
            # Without minimum_duration, ruckig 0.19 rejects some near-zero steps (a target
            # within ~1e-11 rad of the current state: "error in step 2 ... for t sync"); the
            # product's stream, which sets it, takes the same input (tests/robot/test_robot_otg).
            return _peer_failure(k, ref.q.shape[0] - 1, str(error).strip().splitlines()[0])
        if result not in (Result.Working, Result.Finished):
            return _peer_failure(k, ref.q.shape[0] - 1, f"ruckig returned {result.name}")
        qs.append(out.new_position)
        out.pass_to_input(inp)
    q = np.array(qs)
    return deviation_mm(plan, trajectory, q, np.arange(1, ref.q.shape[0]) * dt)


def _peer_failure(cycle: int, cycles: int, reason: str) -> dict:
    """The peer's failure as a value: where it stopped and why (it stops the motion there)."""
    return {"error": reason, "failed_at_cycle": cycle, "cycles": cycles}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--source", choices=("learned", "intended"), default="learned")
    parser.add_argument("--robot", default="ur5")
    parser.add_argument("--rate", type=float, default=500.0, help="control rate, Hz")
    parser.add_argument("--speed", type=float, default=1.0, help="speed scale")
    parser.add_argument(
        "--smoke", action="store_true", help="a tiny run: the first 300 intended samples"
    )
    args = parser.parse_args()
    n_samples = None
    if args.smoke:  # does the script still work (CI), not its figures
        args.source, n_samples = "intended", 300

    trajectory, source, learn_s = learned_trajectory(args.source, n_samples)
    robot = RobotModel.load(args.robot)
    plan_motion(trajectory, robot, rate_hz=args.rate)  # warm numba's caches before timing
    t0 = time.perf_counter()
    plan = plan_motion(trajectory, robot, speed_scale=args.speed, rate_hz=args.rate)
    plan_s = time.perf_counter() - t0
    if isinstance(plan, PlanError):
        print(json.dumps({"error": plan.reason, "kind": plan.kind, "index": plan.index}))
        return 1
    stream = plan.stream()
    qs, taus, phases, costs = [], [], [], []
    while True:
        t1 = time.perf_counter()
        sp = stream.update()
        costs.append(time.perf_counter() - t1)
        qs.append(sp.q)
        taus.append(sp.reference_time)
        phases.append(sp.phase)
        if sp.error:
            print(json.dumps({"error": sp.error}))
            return 1
        if sp.done:
            break
    q = np.array(qs)
    dt = 1.0 / plan.rate_hz
    skill = np.array([p in (Phase.SKILL, Phase.DONE) for p in phases])
    full = np.vstack([plan.q_start] * 3 + [q])  # the robot at rest before the first cycle
    counts, peaks = violations(full, plan.limits, dt)
    costs_us = np.array(costs) * 1e6
    report = {
        "source": source,
        "learn_s": learn_s,
        "robot": args.robot,
        "rate_hz": args.rate,
        "speed_scale": args.speed,
        "waypoints": int(plan.joint_path.q.shape[0]),
        **deviation_mm(plan, trajectory, q[skill], np.array(taus)[skill]),
        "limit_violations": counts,
        "peak_limit_fraction": peaks,
        "duration_nominal_s": plan.nominal_duration,
        "duration_planned_skill_s": plan.skill_duration,
        "duration_planned_total_s": plan.duration,
        "duration_executed_s": len(qs) * dt,
        "approach_s": plan.approach_duration,
        "slowdowns": len(plan.slowdowns),
        "slowest_ratio": min((d.min_ratio for d in plan.slowdowns), default=1.0),
        "plan_s": plan_s,
        "update_us_median": float(np.median(costs_us)),
        "update_us_p99": float(np.percentile(costs_us, 99)),
        "peer_plain_ruckig": peer_plain_ruckig(plan, trajectory),
        "load_average_1min": os.getloadavg()[0],
    }
    report["goal_max_le_0.5mm"] = report["max_mm"] <= 0.5
    report["goal_zero_violations"] = not any(counts.values())
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for key, value in report.items():
            print(f"{key}: {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
