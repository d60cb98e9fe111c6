"""``skillcell sim-robot``: a robot-driver stand-in over Zenoh."""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
import threading

import numpy as np
import zenoh

from skillcell.robot.calibration import CalibrationError, CellCalibration
from skillcell.robot.limits import JointLimits
from skillcell.robot.model import RobotModel, RobotModelError
from skillcell.service.client.session import add_client_arguments, load_client_config
from skillcell.service.node.zenoh_config import client_config
from skillcell.service.runtime.scheduling import enter_realtime
from skillcell.service.sim.robot import SimRobotCore, run_sim_robot


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "sim-robot",
        help="a simulated robot driver: consumes setpoints, publishes joint states",
        description=(
            "Consume JointSetpoints on <prefix>/robot/setpoint, publish JointState on "
            "<prefix>/robot/state at the control rate, flag every setpoint that violates the "
            "robot's position, velocity, acceleration or jerk limits (by differencing), and hold "
            "when the setpoint stream goes stale during motion. Runs until SIGINT/SIGTERM, then "
            "prints what it saw."
        ),
    )
    parser.add_argument("--robot", help="robot name (default: the config's, ur5)")
    parser.add_argument("--rate", type=float, help="state rate in Hz (default: control rate)")
    parser.add_argument(
        "--lag-ms",
        type=float,
        default=0.0,
        help="first-order lag time constant of the joints (default 0)",
    )
    parser.add_argument(
        "--stale-ms",
        type=float,
        default=100.0,
        help="hold when no setpoint arrives for this long during motion",
    )
    parser.add_argument("--home", help="start configuration, comma-separated joint values (rad)")
    parser.add_argument(
        "--process-response-ms",
        type=float,
        default=0.0,
        help="the simulated tool's response to a process command on <prefix>/robot/io (a spray "
        "gun's opening time; the executor's [robot] process_lead_ms covers it); the report "
        "says where on the path (mm) each switch acted (default 0)",
    )
    parser.add_argument(
        "--driver-id",
        default="sim",
        help="the id this driver stamps on its joint states and announces in its liveliness "
        "token <prefix>/alive/driver/<id> (default sim)",
    )
    parser.add_argument(
        "--realtime-priority",
        type=int,
        help="SCHED_FIFO priority 1..99 where allowed, 0: normal scheduling (default: the "
        "config's [robot] realtime_priority, 40, as the control process uses)",
    )
    add_client_arguments(parser)
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    try:
        config = load_client_config(args)
        model = RobotModel.load(args.robot or config.robot.name)
        home = (
            model.home if args.home is None else np.array([float(v) for v in args.home.split(",")])
        )
        if home.shape != (model.n_joints,):
            raise ValueError(f"--home needs {model.n_joints} values, got {home.shape[0]}")
        if args.lag_ms < 0 or not args.stale_ms > 0:
            raise ValueError("--lag-ms must be >= 0 and --stale-ms > 0")
        if not 0 <= args.process_response_ms <= 1000:
            raise ValueError("--process-response-ms must be in 0..1000")
        rate = args.rate or config.robot.control_rate_hz
        if not rate > 0:
            raise ValueError("--rate must be positive")
        limits = JointLimits.for_robot(model)
        # Path positions in the report: the TCP of the configured calibration file (a calibration
        # stored by the service since may move the TCP a little; rarely how far it travels).
        calibration = CellCalibration.load(config.robot.calibration or None, model.name)
        tcp = model.with_tcp(calibration.flange_T_tcp.to_se3())
        conf = client_config(config.zenoh, connect=args.connect)
        priority = config.robot.realtime_priority
        if args.realtime_priority is not None:
            priority = args.realtime_priority
        config.keys.alive_driver(args.driver_id)  # a valid key chunk, or InvalidNameError
        if not 0 <= priority <= 99:
            raise ValueError(f"--realtime-priority must be in 0..99, got {priority}")
    except (ValueError, OSError, RobotModelError, CalibrationError) as error:
        print(f"skillcell sim-robot: {error}", file=sys.stderr)
        return 2
    # Before the session opens: its I/O threads, which carry the states, inherit the class.
    realtime = enter_realtime(priority)
    if realtime.reason:
        print(f"skillcell sim-robot: {realtime.reason}; normal scheduling", file=sys.stderr)
    core = SimRobotCore(
        limits, home, 1.0 / rate, lag_s=args.lag_ms / 1e3, stale_setpoint_s=args.stale_ms / 1e3
    )
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as error:
        print(f"skillcell sim-robot: cannot connect: {error}", file=sys.stderr)
        return 1
    with session:
        report = run_sim_robot(
            session,
            config.keys,
            core,
            model.joint_names,
            rate,
            stop,
            ready=lambda: print(
                f"sim-robot {model.name}: {model.n_joints} joints at {rate:g} Hz", file=sys.stderr
            ),
            tcp_positions=tcp.tcp_positions,
            process_response_s=args.process_response_ms / 1e3,
            driver_id=args.driver_id,
        )
    summary = dataclasses.asdict(report)
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"setpoints {report.setpoints}, limit violations {report.violations}, "
            f"sequence gaps {report.sequence_gaps}, stale holds {report.stale_holds}, "
            f"rejected {report.rejected_setpoints}"
        )
        for line in report.first_violations:
            print(f"  {line}")
        for switch in report.process_switches:
            print(
                f"  process {'on ' if switch['on'] else 'off'} at {switch['path_mm']} mm "
                f"(setpoint {switch['sequence']} at {switch['planned_path_mm']} mm, lead "
                f"{switch['lead_measured_s']} s) {switch['reason']}".rstrip()
            )
    return 0
