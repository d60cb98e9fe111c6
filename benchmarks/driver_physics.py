"""Skills through the physics driver: how far the simulated robot's tool ends up from the plan.

The painting and peening skills (their noise-free intended paths as skills,
:func:`skillcell.service.sim.intended.intended_skill`, so the figures are the robot's and not the
learning's) are planned as the executor plans them (:func:`skillcell.robot.plan.plan_motion`,
nominal speed, 500 Hz) and their whole setpoint stream (approach + skill) is written to the
``physics`` driver (MuJoCo's UR5 under its joint position servo) cycle by cycle, on the
simulated clock, with and without velocity/acceleration feed-forward. Measured along the skill:

* joint tracking error, |q_measured − q_setpoint| over the joints (rad: p99, max);
* TCP deviation from the planned path (mm: p50, p99, max): the distance of the measured TCP
  (forward kinematics of MuJoCo's joints) from the polyline of the planned TCP;
* torque-saturation count: physics steps in which a joint's torque was clipped at its URDF
  effort limit;
* the switching error of the process signal (painting): each planned switch's setpoint is the
  one the gun acts at (the executor publishes it ``lead`` ahead, the gun opens ``lead`` after it
  arrives); where the measured TCP is along the path at that moment minus where the plan has
  the switch (mm).

Peer, same run: the same servo without feed-forward (PD + gravity compensation), as an
integrator would first commission it. Goal: TCP deviation p99 ≤ 0.5 mm with feed-forward,
switching error ≤ 5 mm.

    python benchmarks/driver_physics.py [--json] [--tasks painting,peening] [--bandwidth-hz 25]
        [--smoke]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
from scipy.spatial import cKDTree

from skillcell.robot.model import RobotModel
from skillcell.robot.otg import Phase
from skillcell.robot.plan import MotionPlan, PlanError, plan_motion
from skillcell.service.drivers.contract import Command
from skillcell.service.drivers.physics import PhysicsDriver
from skillcell.service.drivers.settings import PhysicsSettings
from skillcell.service.sim.intended import intended_skill

RATE_HZ = 500.0
SETTLE_S = 0.2  # after the stream: the robot comes to rest
GOAL_P99_MM = 0.5
GOAL_SWITCH_MM = 5.0


def run_stream(plan: MotionPlan, settings: PhysicsSettings) -> dict:
    """The plan's setpoints through the driver; what was commanded and measured per cycle."""
    robot, dt = plan.robot, 1.0 / plan.rate_hz
    driver = PhysicsDriver(robot, plan.q_start, settings, dt)
    fault = driver.configure() or driver.activate(0.0)
    if fault is not None:
        raise SystemExit(f"physics driver: {fault.message}")
    stream = plan.stream()
    commanded, measured, skill, taus = [], [], [], []
    k = 0
    t0 = time.perf_counter()
    while True:
        k += 1
        sp = stream.update()
        if sp.error:
            raise SystemExit(f"setpoint stream: {sp.error}")
        driver.write(Command(k, k * dt, sp.q, sp.qd, sp.qdd), k * dt)
        driver.read(k * dt)
        commanded.append(sp.q)
        measured.append(driver.state.q)
        skill.append(sp.phase in (Phase.SKILL, Phase.DONE))
        taus.append(sp.reference_time)
        if sp.done:
            break
    for j in range(1, int(SETTLE_S / dt)):
        driver.write(None, (k + j) * dt)
    wall = time.perf_counter() - t0
    return {
        "commanded": np.array(commanded),
        "measured": np.array(measured),
        "skill": np.array(skill),
        "tau": np.array(taus),
        "figures": driver.figures(),
        "cycles": k,
        "us_per_cycle": wall / (k + int(SETTLE_S / dt)) * 1e6,
    }


def arc_length(points: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def nearest_on_polyline(points: np.ndarray, line: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance of each point to the polyline and the arc length of its nearest point (m)."""
    arc = arc_length(line)
    _, index = cKDTree(line).query(points)
    best = np.full(len(points), np.inf)
    at = np.zeros(len(points))
    for offset in (-1, 0):
        i = np.clip(index + offset, 0, len(line) - 2)
        a, b = line[i], line[i + 1]
        ab = b - a
        u = np.sum((points - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-30)
        u = np.clip(u, 0.0, 1.0)
        distance = np.linalg.norm(points - (a + u[:, None] * ab), axis=1)
        closer = distance < best
        best = np.where(closer, distance, best)
        at = np.where(closer, arc[i] + u * np.linalg.norm(ab, axis=1), at)
    return best, at


def measure(plan: MotionPlan, run: dict, switch_taus: np.ndarray) -> dict:
    robot, skill = plan.robot, run["skill"]
    planned_tcp = robot.tcp_positions(run["commanded"][skill])
    measured_tcp = robot.tcp_positions(run["measured"][skill])
    deviation, along = nearest_on_polyline(measured_tcp, planned_tcp)
    deviation_mm = deviation * 1e3
    joint_error = np.abs(run["measured"][skill] - run["commanded"][skill]).max(axis=1)
    figures = run["figures"]
    report = {
        "cycles": run["cycles"],
        "skill_cycles": int(skill.sum()),
        "tracking_rad_p99": float(np.percentile(joint_error, 99)),
        "tracking_rad_max": float(joint_error.max()),
        "tcp_mm_p50": float(np.percentile(deviation_mm, 50)),
        "tcp_mm_p99": float(np.percentile(deviation_mm, 99)),
        "tcp_mm_max": float(deviation_mm.max()),
        "torque_saturated_steps": figures["torque_saturated_steps"],
        "max_effort_ratio": figures["max_effort_ratio"],
        "us_per_cycle": run["us_per_cycle"],
    }
    if switch_taus.size:
        # The gun acts at the cycle whose setpoint is the switch's (lead published = response).
        taus = run["tau"][skill]
        planned_arc = arc_length(planned_tcp)
        errors = []
        for tau in switch_taus:
            cycle = min(int(np.searchsorted(taus, tau)), len(taus) - 1)
            errors.append((along[cycle] - planned_arc[cycle]) * 1e3)
        report["switch_errors_mm"] = [round(e, 3) for e in errors]
        report["switch_mm_max_abs"] = float(np.max(np.abs(errors)))
    return report


def run_task(task: str, robot: RobotModel, bandwidth_hz: float, n_samples: int | None) -> dict:
    skill = intended_skill(task, n_samples)
    trajectory = skill.trajectory
    t0 = time.perf_counter()
    plan = plan_motion(trajectory, robot, speed_scale=1.0, rate_hz=RATE_HZ)
    if isinstance(plan, PlanError):
        raise SystemExit(f"{task}: {plan.kind}: {plan.reason}")
    plan_s = time.perf_counter() - t0
    switch_taus = np.zeros(0)
    if trajectory.process is not None:
        switch_taus = np.interp(
            trajectory.process.switch_times, plan.waypoint_times, plan.timing.waypoint_times
        )
    rows = {}
    for label, feedforward in (("feedforward", True), ("pd_gravity", False)):
        settings = PhysicsSettings(feedforward=feedforward, bandwidth_hz=bandwidth_hz)
        rows[label] = measure(plan, run_stream(plan, settings), switch_taus)
    ff, peer = rows["feedforward"], rows["pd_gravity"]
    return {
        "task": task,
        "skill_s": plan.skill_duration,
        "plan_s": plan_s,
        "switches": int(switch_taus.size),
        **rows,
        "ratio_tcp_p99_peer_over_ff": peer["tcp_mm_p99"] / max(ff["tcp_mm_p99"], 1e-12),
        "goal_tcp_p99": ff["tcp_mm_p99"] <= GOAL_P99_MM,
        "goal_switch": ff.get("switch_mm_max_abs", 0.0) <= GOAL_SWITCH_MM,
    }


def print_table(report: dict) -> None:
    print(
        f"physics driver: MuJoCo UR5, servo {report['bandwidth_hz']:g} Hz, "
        f"{report['timestep_s'] * 1e3:g} ms steps, {RATE_HZ:g} Hz setpoints"
    )
    head = (
        f"{'task':9} {'servo':11} {'track p99':>10} {'max':>8}  {'TCP p50':>8} {'p99':>7} "
        f"{'max':>7}  {'sat':>5}  {'switch max':>10}"
    )
    print(head)
    print(f"{'':9} {'':11} {'mrad':>10} {'mrad':>8}  {'mm':>8} {'mm':>7} {'mm':>7}  "
          f"{'steps':>5}  {'mm':>10}")  # fmt: skip
    for row in report["rows"]:
        for label in ("feedforward", "pd_gravity"):
            r = row[label]
            switch = f"{r['switch_mm_max_abs']:10.2f}" if "switch_mm_max_abs" in r else "        --"
            print(
                f"{row['task']:9} {label:11} {1e3 * r['tracking_rad_p99']:10.3f} "
                f"{1e3 * r['tracking_rad_max']:8.3f}  {r['tcp_mm_p50']:8.3f} "
                f"{r['tcp_mm_p99']:7.3f} {r['tcp_mm_max']:7.3f}  "
                f"{r['torque_saturated_steps']:5d}  {switch}"
            )
        print(
            f"  {row['task']}: TCP p99 without / with feed-forward "
            f"{row['ratio_tcp_p99_peer_over_ff']:.1f}x; goals: p99 <= {GOAL_P99_MM} mm "
            f"{'met' if row['goal_tcp_p99'] else 'NOT met'}, switching <= {GOAL_SWITCH_MM} mm "
            f"{'met' if row['goal_switch'] else 'NOT met'}"
        )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--tasks", default="painting,peening")
    parser.add_argument("--bandwidth-hz", type=float, default=PhysicsSettings.bandwidth_hz)
    parser.add_argument("--smoke", action="store_true", help="the first 300 painting samples")
    args = parser.parse_args()
    tasks, n_samples = args.tasks.split(","), None
    if args.smoke:  # does the script still work (CI), not its figures
        tasks, n_samples = ["painting"], 300
    robot = RobotModel.load("ur5")
    report = {
        "robot": "ur5",
        "bandwidth_hz": args.bandwidth_hz,
        "timestep_s": PhysicsSettings.timestep_s,
        "rows": [run_task(task, robot, args.bandwidth_hz, n_samples) for task in tasks],
        "load_average_1min": os.getloadavg()[0],
    }
    report["goals_met"] = all(r["goal_tcp_p99"] and r["goal_switch"] for r in report["rows"])
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print_table(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
