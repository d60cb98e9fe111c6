"""``skillcell sim-tracker``: publish synthetic demonstrations and drive recording."""

from __future__ import annotations

import argparse
import json
import math

from skillcell.proto import codec
from skillcell.service.client.session import add_client_arguments, open_client, run_client_command
from skillcell.service.sim import tracker as sim_tracker


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "sim-tracker",
        help="publish synthetic demonstrations like a tracker, starting/stopping recordings",
        description=sim_tracker.__doc__,
    )
    parser.add_argument(
        "--task", choices=("painting", "peening"), help="demonstrations to publish (or --marker)"
    )
    parser.add_argument("--demos", type=int, default=None, help="how many (default: the task's)")
    parser.add_argument("--skill", default=None, help="skill name (default: the task name)")
    parser.add_argument("--tool", default="tool1", help="tool name (key chunk)")
    parser.add_argument("--speed", type=float, default=1.0, help="publishing speed-up factor")
    parser.add_argument("--seed", type=int, default=0, help="synthetic data seed")
    marker = parser.add_argument_group(
        "calibration marker",
        "with --marker, measure a marker on the simulated robot's flange instead (from its "
        "JointState, in the tracker frame, with noise and latency) until SIGINT/SIGTERM; the "
        "ground truth below is the tracker's alone, the service never sees it",
    )
    marker.add_argument("--marker", metavar="TOOL", help="the marker's tool name (key chunk)")
    marker.add_argument("--robot", help="robot model (default: the config's)")
    marker.add_argument(
        "--true-base-T-tracker",
        metavar="X,Y,Z,R,P,Y",
        help="hidden tracker frame in the robot base, m and deg (default: the robot's default "
        "layout moved by 23, -17, 12 mm and turned by 1.5, -1, 2 deg)",
    )
    marker.add_argument(
        "--true-flange-T-marker",
        metavar="X,Y,Z,R,P,Y",
        default=DEFAULT_FLANGE_T_MARKER,
        help=f"hidden marker mount on the flange, m and deg (default {DEFAULT_FLANGE_T_MARKER})",
    )
    marker.add_argument("--noise-mm", type=float, default=0.1, help="position σ per axis")
    marker.add_argument("--noise-deg", type=float, default=0.05, help="rotation σ per axis")
    marker.add_argument("--latency-ms", type=float, default=20.0, help="measurement to publish")
    marker.add_argument("--rate", type=float, default=100.0, help="tracker rate, Hz")
    marker.add_argument(
        "--reflection-at",
        metavar="Q1,...,Qn",
        help="a bad measurement (a reflection) while the robot is at these joints (rad, within "
        "1e-3): the first visit only by default, later visits measure cleanly",
    )
    marker.add_argument(
        "--reflection",
        metavar="MM,DEG",
        default="5,2",
        help="how bad: moved by MM and turned by DEG (default 5,2)",
    )
    marker.add_argument(
        "--reflection-visits",
        type=int,
        default=1,
        metavar="N",
        help="how many visits are bad (default 1; 0: every visit)",
    )
    add_client_arguments(parser)
    parser.set_defaults(handler=run_client_command(handle))


DEFAULT_FLANGE_T_MARKER = "0.03,-0.02,0.06,10,-5,30"
#: The hidden offset of the tracker from the robot's default layout (m, deg).
TRUTH_OFFSET = "0.023,-0.017,0.012,1.5,-1.0,2.0"


def handle(args: argparse.Namespace) -> int:
    from skillcell.learning.synthetic import generate

    if args.marker is not None:
        return handle_marker(args)
    if args.task is None:
        raise ValueError("give --task (demonstrations) or --marker (calibration)")

    if args.speed <= 0:
        raise ValueError("--speed must be positive")
    if args.demos is not None and args.demos < 1:
        raise ValueError("--demos must be at least 1")
    demos = generate(args.task, n_demos=args.demos, seed=args.seed).demos
    skill = args.skill or args.task

    def report(outcome: sim_tracker.DemoOutcome) -> None:
        demo = outcome.stop.demo
        if args.json:
            print(
                json.dumps(
                    {
                        "index": outcome.index,
                        "published": outcome.published,
                        "seconds": round(outcome.seconds, 3),
                        "reply": codec.to_json_dict(outcome.stop),
                    }
                ),
                flush=True,
            )
        else:
            print(
                f"demo {outcome.index + 1}/{len(demos)}: id {demo.id} "
                f"{codec.to_json_dict(outcome.stop)['state'].lower()}, "
                f"{demo.n_samples}/{outcome.published} samples recorded, "
                f"{demo.quality.n_invalid + demo.quality.n_duplicate + demo.quality.n_out_of_order}"
                f" rejected, {demo.quality.n_gaps} gaps ({outcome.seconds:.1f} s)",
                flush=True,
            )

    with open_client(args) as client:
        sim_tracker.run(
            client, demos, skill=skill, tool=args.tool, speed=args.speed, on_outcome=report
        )
    return 0


def handle_marker(args: argparse.Namespace) -> int:
    """Measure the marker on the flange until SIGINT/SIGTERM."""
    import signal
    import sys
    import threading

    from skillcell.proto.keys import check_name
    from skillcell.robot.calibration import CellCalibration
    from skillcell.robot.model import RobotModel
    from skillcell.service.client.session import load_client_config
    from skillcell.service.sim.marker import MarkerTruth, parse_frame, run_marker_tracker

    check_name("tool", args.marker)
    if args.noise_mm < 0 or args.noise_deg < 0 or args.latency_ms < 0 or not args.rate > 0:
        raise ValueError("noise and latency must be >= 0, the rate positive")
    config = load_client_config(args)
    robot = RobotModel.load(args.robot or config.robot.name)
    if args.true_base_T_tracker:
        base_T_tracker = parse_frame(args.true_base_T_tracker)
    else:
        layout = CellCalibration.default(robot.name).base_T_tracker.to_se3()
        base_T_tracker = parse_frame(TRUTH_OFFSET) * layout
    truth = MarkerTruth(
        base_T_tracker,
        parse_frame(args.true_flange_T_marker),
        args.noise_mm / 1e3,
        math.radians(args.noise_deg),
        args.latency_ms / 1e3,
    )
    reflection = parse_reflection(args)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    with open_client(args, routed=True) as client:
        print(f"sim-tracker: measuring marker {args.marker} on {robot.name}", file=sys.stderr)
        published = run_marker_tracker(
            client.session, client.keys, robot, truth, args.marker, stop, rate_hz=args.rate,
            seed=args.seed, reflection=reflection,
        )  # fmt: skip
    print(json.dumps({"marker": args.marker, "published": published}))
    return 0


def parse_reflection(args: argparse.Namespace):
    """The ``--reflection*`` options as a :class:`~skillcell.service.sim.marker.Reflection`, or
    None without ``--reflection-at``; ValueError on a bad value."""
    import numpy as np

    from skillcell.service.sim.marker import Reflection

    if args.reflection_at is None:
        return None
    try:
        q = np.array([float(v) for v in args.reflection_at.split(",")])
        mm, deg = (float(v) for v in args.reflection.split(","))
    except ValueError as error:
        raise ValueError(
            "--reflection-at takes joint values (rad) and --reflection MM,DEG, "
            f"got {args.reflection_at!r} and {args.reflection!r}"
        ) from error
    if not (np.all(np.isfinite(q)) and math.isfinite(mm) and math.isfinite(deg)):
        raise ValueError("--reflection-at and --reflection must be finite numbers")
    if args.reflection_visits < 0:
        raise ValueError("--reflection-visits must be >= 0")
    return Reflection(q, mm, deg, args.reflection_visits)
