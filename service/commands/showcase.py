"""``skillcell demo``: the whole job in one command, on the embedded default."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from skillcell.service.sim.showcase import (
    DRIVERS,
    ShowcaseError,
    ShowcaseInterrupted,
    ShowcaseOptions,
    format_summary,
    robot_process,
    run_showcase,
    stop_on_signals,
    summary_json,
)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "demo",
        help="record, learn and execute a skill with simulated tracker and robot",
        description=(
            "Start the service, the simulated robot and the simulated tracker as separate "
            "processes on a free loopback port; record the demonstrations, learn the skill "
            "(CR table), execute it as jerk-limited setpoints, keep the meshcat preview open, "
            "print a summary, stop everything. Exit status 0 when the execution finished with "
            "no limit violation and no lost setpoint."
        ),
    )
    parser.add_argument("--task", choices=("painting", "peening"), default="painting")
    parser.add_argument(
        "--speed",
        type=float,
        default=10.0,
        help="replay the demonstrations this many times faster (default 10)",
    )
    parser.add_argument(
        "--robot-speed", type=float, default=1.0, help="execution speed scale in (0, 1] (default 1)"
    )
    parser.add_argument("--demos", type=int, help="number of demonstrations (default: the task's)")
    parser.add_argument(
        "--data", default="skillcell-data", help="data folder (default ./skillcell-data)"
    )
    parser.add_argument("--no-browser", action="store_true", help="do not open a browser")
    parser.add_argument(
        "--preview-seconds",
        type=float,
        default=20.0,
        help="keep the preview open this long after execution (0: no preview)",
    )
    parser.add_argument("--rate", type=float, default=500.0, help="control rate in Hz")
    parser.add_argument(
        "--learn-during-execution",
        action="store_true",
        help="learn the skill again while it executes (the control loop beside learning)",
    )
    parser.add_argument(
        "--driver",
        choices=DRIVERS,
        default="sim",
        help="the robot driver kind the job runs on: sim (the kinematic stand-in, default) or "
        "physics (MuJoCo's robot under a joint servo; docs/drivers.md)",
    )
    parser.add_argument(
        "--foxglove",
        type=int,
        default=0,
        metavar="PORT",
        help="stream the whole run to Foxglove on ws://127.0.0.1:PORT ([foxglove] live view, "
        "read-only; default off)",
    )
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    bad_port = not 0 <= args.foxglove < 65536
    if not args.speed > 0 or not 0 < args.robot_speed <= 1 or args.preview_seconds < 0 or bad_port:
        print(
            "skillcell demo: --speed > 0, 0 < --robot-speed <= 1, --preview-seconds >= 0, "
            "--foxglove a TCP port",
            file=sys.stderr,
        )
        return 2
    options = ShowcaseOptions(
        task=args.task,
        tracker_speed=args.speed,
        robot_speed=args.robot_speed,
        demos=args.demos,
        data_dir=Path(args.data),
        browser=not args.no_browser,
        preview_seconds=args.preview_seconds,
        control_rate_hz=args.rate,
        learn_during_execution=args.learn_during_execution,
        driver=args.driver,
        foxglove_port=args.foxglove,
    )
    say = (lambda text: print(text, file=sys.stderr)) if args.json else print
    try:
        with stop_on_signals():
            summary = run_showcase(options, say=say)
    except ShowcaseError as error:
        print(f"skillcell demo: {error}", file=sys.stderr)
        return 1
    except ShowcaseInterrupted as interrupted:
        left = interrupted.summary
        name, _ = robot_process(args.driver)
        robot = (
            f"{name}: {left.limit_violations} limit violations, {left.sequence_gaps} "
            f"sequence gaps, {left.robot_stale_holds} stale holds"
            if left is not None and left.limit_violations >= 0
            else f"{name}: no report"
        )
        print(f"skillcell demo: interrupted by {interrupted}; every process ended ({robot})")
        return 128 + interrupted.signum
    print(summary_json(summary) if args.json else format_summary(summary))
    return 0 if summary.ok else 1
