"""Missed and late control cycles in the demo's own configuration (issue 15).

Runs ``skillcell demo`` itself, as a user does: service (control loop SCHED_FIFO 40 at 500 Hz
where allowed), sim-robot, the meshcat preview following the setpoints, the 25 s painting
execution; alternately with the machine otherwise idle and with a learn request running in the
service during the execution (``--learn-during-execution``), interleaved, ``--runs`` times each.
Each run's figures come from the demo's JSON summary (the execution.finished Event).

Goals: 0 missed cycles in every idle run; at most 0.05 % of the cycles missed while learning.
The load average is printed with every run: on a machine that is not idle the figures are
pessimistic, and the idle goal can only be judged on an idle machine.

With ``SKILLCELL_CYCLE_TRACE=DIR`` set, the control process also saves every cycle's timing
(lateness, work, page faults, preemptions; ``service.control_loop.TRACE_FIELDS``) to DIR.

The platform's own floor, in the same run: before every demo run, ``cyclictest`` (rt-tests, C,
``mlockall``, SCHED_FIFO 40 like the control loop, one thread per CPU at the control period,
as long as an execution; ``--floor-seconds``) counts the wake-ups that came half a period late
or a whole period late on this machine with nothing of ours running. A missed cycle that a bare
C loop also shows is the machine's (a virtual machine's vCPU descheduled by its host: the steal
time is printed beside it), not the demo's. Without ``cyclictest`` installed
(``apt-get install rt-tests``) the floor is reported as not measured.

Run: ``.venv/bin/python benchmarks/demo_cycles.py [--runs 5] [--demos 5] [--json]``;
``--smoke``: one idle run with 3 demonstrations and a 2 s floor (CI: that the benchmark runs,
not its figures).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GOAL_LEARNING = 0.0005  # as service.sim.demo.MISSED_GOAL_LEARNING
RATE_HZ = 500.0  # the demo's control rate
FLOOR_PRIORITY = 40  # the control loop's SCHED_FIFO priority in the demo


def steal_ticks() -> int:
    """The machine's steal time so far (clock ticks: CPU time its host gave to others)."""
    with open("/proc/stat") as handle:
        fields = handle.readline().split()
    return int(fields[8]) if len(fields) > 8 else 0


def platform_floor(seconds: float, rate_hz: float = RATE_HZ) -> dict:
    """Late and missed wake-ups of a bare C real-time loop (``cyclictest``) at ``rate_hz``."""
    period_us = round(1e6 / rate_hz)
    binary = shutil.which("cyclictest")
    if binary is None:
        return {"measured": False, "why": "cyclictest not installed (apt-get install rt-tests)"}
    command = [binary, "-p", str(FLOOR_PRIORITY), "-i", str(period_us), "-D", f"{seconds:g}"]
    command += ["-t", str(len(os.sched_getaffinity(0))), "-a", "-m", "-q"]
    command += ["-h", str(4 * period_us)]
    steal = steal_ticks()
    done = subprocess.run(command, capture_output=True, text=True, timeout=seconds + 30)
    if done.returncode != 0:
        return {"measured": False, "why": f"cyclictest failed: {done.stderr.strip()[-300:]}"}
    late = missed = 0
    maxima: list[int] = []
    for line in done.stdout.splitlines():
        if line.startswith("# Max Latencies:"):
            maxima = [int(v) for v in line.split(":", 1)[1].split()]
        elif line.startswith("# Histogram Overflows:"):  # beyond the histogram: both
            overflows = sum(int(v) for v in line.split(":", 1)[1].split())
            missed += overflows
            late += overflows
        elif line and not line.startswith("#"):
            latency_us, *counts = (int(v) for v in line.split())
            if latency_us > period_us // 2:
                late += sum(counts)
            if latency_us >= period_us:
                missed += sum(counts)
    return {
        "measured": True,
        "seconds": seconds,
        "threads": len(maxima),
        "cycles_per_thread": round(seconds * rate_hz),
        "late": late,
        "missed": missed,
        "max_latency_us": max(maxima, default=0),
        "steal_ms": 10 * (steal_ticks() - steal),  # USER_HZ = 100
    }


def run_showcase(data: Path, demos: int, learn: bool, timeout_s: float) -> dict:
    command = [sys.executable, "-m", "skillcell.service.cli", "demo", "--no-browser", "--json"]
    command += ["--demos", str(demos), "--speed", "20", "--preview-seconds", "1"]
    command += ["--data", str(data)]
    if learn:
        command.append("--learn-during-execution")
    load_before = os.getloadavg()
    done = subprocess.run(command, capture_output=True, text=True, timeout=timeout_s, cwd=ROOT)
    if done.returncode not in (0, 1) or not done.stdout.strip():
        raise RuntimeError(f"skillcell demo failed ({done.returncode}):\n{done.stderr[-2000:]}")
    summary = json.loads(done.stdout.strip().splitlines()[-1])
    summary["load_before"] = load_before
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="runs of each situation")
    parser.add_argument("--demos", type=int, default=5, help="demonstrations recorded per run")
    parser.add_argument("--smoke", action="store_true", help="one idle run, 3 demos")
    parser.add_argument(
        "--floor-seconds", type=float, default=25.0, help="cyclictest run before each demo"
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    floor_s = 2.0 if args.smoke else args.floor_seconds
    situations = [False] if args.smoke else [False, True]
    runs = 1 if args.smoke else args.runs
    demos = 3 if args.smoke else args.demos
    results = []
    floors: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="demo-cycles-") as tmp:
        for k in range(runs):
            for learn in situations:  # interleaved: the machine's state drifts between runs
                floor = platform_floor(floor_s)
                if not args.json:
                    print(f"{'floor':>8}: {floor_text(floor)}", flush=True)
                floors.append(floor)
                summary = run_showcase(Path(tmp) / f"run{k}-{int(learn)}", demos, learn, 900.0)
                row = {
                    "learning": learn,
                    "cycles": summary["cycles"],
                    "missed": summary["missed_cycles"],
                    "late": summary["late_cycles"],
                    "max_lateness_ms": summary["max_lateness_ms"],
                    "outcome": summary["outcome"],
                    "load_before": summary["load_before"],
                    "load_after": summary["load_average"],
                }
                results.append(row)
                if not args.json:
                    print(
                        f"{'learning' if learn else 'idle':>8}: {row['cycles']} cycles, "
                        f"missed {row['missed']} ({100 * row['missed'] / max(1, row['cycles']):.3f}"
                        f" %), late {row['late']}, max lateness {row['max_lateness_ms']:.2f} ms, "
                        f"{row['outcome']}; load {row['load_before'][0]:.2f} -> "
                        f"{row['load_after'][0]:.2f}",
                        flush=True,
                    )
    idle = [r for r in results if not r["learning"]]
    learning = [r for r in results if r["learning"]]
    verdict = {
        "idle_zero_missed": all(r["missed"] == 0 for r in idle),
        "learning_within_0.05%": all(r["missed"] <= GOAL_LEARNING * r["cycles"] for r in learning),
        "all_finished": all(r["outcome"] == "finished" for r in results),
    }
    if args.json:
        print(json.dumps({"runs": results, "goals": verdict, "platform_floor": floors}))
    else:
        for name, met in verdict.items():
            print(f"goal {name}: {'met' if met else 'NOT met'}")
        print("(an idle-machine goal is only judged on an idle machine: see the load averages)")
    if args.smoke:
        return 0 if verdict["all_finished"] else 1
    return 0 if all(verdict.values()) else 1


def floor_text(floor: dict) -> str:
    if not floor["measured"]:
        return f"not measured: {floor['why']}"
    return (
        f"bare C loop (cyclictest, SCHED_FIFO {FLOOR_PRIORITY}) {floor['threads']} x "
        f"{floor['cycles_per_thread']} cycles: missed {floor['missed']}, late {floor['late']}, "
        f"max {floor['max_latency_us'] / 1e3:.2f} ms; steal {floor['steal_ms']} ms"
    )


if __name__ == "__main__":
    sys.exit(main())
