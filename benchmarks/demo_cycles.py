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

Run: ``.venv/bin/python benchmarks/demo_cycles.py [--runs 5] [--demos 5] [--json]``;
``--smoke``: one idle run with 3 demonstrations (CI: that the benchmark runs, not its figures).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GOAL_LEARNING = 0.0005  # as service.sim.demo.MISSED_GOAL_LEARNING


def run_demo(data: Path, demos: int, learn: bool, timeout_s: float) -> dict:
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
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    situations = [False] if args.smoke else [False, True]
    runs = 1 if args.smoke else args.runs
    demos = 3 if args.smoke else args.demos
    results = []
    with tempfile.TemporaryDirectory(prefix="demo-cycles-") as tmp:
        for k in range(runs):
            for learn in situations:  # interleaved: the machine's state drifts between runs
                summary = run_demo(Path(tmp) / f"run{k}-{int(learn)}", demos, learn, 900.0)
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
        print(json.dumps({"runs": results, "goals": verdict}))
    else:
        for name, met in verdict.items():
            print(f"goal {name}: {'met' if met else 'NOT met'}")
        print("(an idle-machine goal is only judged on an idle machine: see the load averages)")
    if args.smoke:
        return 0 if verdict["all_finished"] else 1
    return 0 if all(verdict.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
