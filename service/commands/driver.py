"""``skillcell driver KIND``: one robot-driver process of any kind on the robot keys.

Kinds: ``sim`` (the kinematic stand-in, :mod:`skillcell.service.sim.robot`), ``physics``
(MuJoCo, :mod:`skillcell.service.drivers.physics`) and ``ur`` (Universal Robots over ur_rtde,
:mod:`skillcell.service.drivers.ur`), all served by
:func:`skillcell.service.drivers.runner.serve_driver`. ``skillcell sim-robot`` is this command
for the ``sim`` kind with its own flags and output (:func:`run_kind` is shared).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import zenoh

from skillcell.robot.calibration import CalibrationError, CellCalibration
from skillcell.robot.limits import JointLimits
from skillcell.robot.model import RobotModel, RobotModelError
from skillcell.service.client.session import add_client_arguments, load_client_config
from skillcell.service.drivers.contract import RobotDriver
from skillcell.service.drivers.runner import DriverReport, RunnerOptions, serve_driver
from skillcell.service.drivers.settings import PhysicsSettings, URSettings, settings_from
from skillcell.service.node.config import Config, ConfigError
from skillcell.service.node.zenoh_config import client_config
from skillcell.service.runtime.scheduling import enter_realtime

KINDS = ("sim", "physics", "ur")


def add_driver_arguments(parser: argparse.ArgumentParser) -> None:
    """The flags every kind shares (``skillcell sim-robot`` has them too)."""
    parser.add_argument("--robot", help="robot name (default: the config's, ur5)")
    parser.add_argument("--rate", type=float, help="state rate in Hz (default: control rate)")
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
        help="the tool's response to a process command on <prefix>/robot/io (a spray gun's "
        "opening time; the executor's [robot] process_lead_ms covers it); the report says "
        "where on the path (mm) each switch acted (default 0)",
    )
    parser.add_argument(
        "--driver-id",
        help="the id this driver stamps on its joint states and announces in its liveliness "
        "token <prefix>/alive/driver/<id> (default: the config's [robot] driver_id, the one "
        "driver the service's executor follows; sim by default)",
    )
    parser.add_argument(
        "--realtime-priority",
        type=int,
        help="SCHED_FIFO priority 1..99 where allowed, 0: normal scheduling (default: the "
        "config's [robot] realtime_priority, 40, as the control process uses)",
    )
    add_client_arguments(parser)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "driver",
        help="a robot driver of any kind (sim, physics, ur) on the robot keys",
        description=(
            "Serve one robot on <prefix>/robot/setpoint, /state and /io behind the driver "
            "contract (docs/drivers.md): the setpoint limit check in front, JointStates "
            "stamped with the driver id, hold on a stale stream. Runs until SIGINT/SIGTERM or "
            "until the robot stops (protective stop, lost connection), then prints its report."
        ),
    )
    parser.add_argument("kind", choices=KINDS, help="which robot")
    add_driver_arguments(parser)
    add_sim_arguments(parser.add_argument_group("sim"))
    physics = parser.add_argument_group("physics ([driver.physics] in the config)")
    physics.add_argument(
        "--no-feedforward", action="store_true", help="PD + gravity compensation only"
    )
    physics.add_argument("--bandwidth-hz", type=float, help="servo bandwidth per joint")
    ur = parser.add_argument_group("ur ([driver.ur] in the config)")
    ur.add_argument("--host", help="the robot's (or URSim's) address")
    ur.add_argument("--lookahead", type=float, help="servoJ look-ahead time, s (0.03..0.2)")
    ur.add_argument("--gain", type=float, help="servoJ gain (100..2000)")
    ur.add_argument(
        "--process-output",
        help="digital:N or analog:N, the output the process signal drives (default digital:0)",
    )
    ur.add_argument("--move-home", action="store_true", help="moveJ to --home at activation")
    parser.set_defaults(handler=run)


@dataclass
class Prepared:
    """Everything a driver process needs before its session opens."""

    config: Config
    model: RobotModel
    home: np.ndarray
    rate: float
    options: RunnerOptions
    priority: int


def prepare(args: argparse.Namespace, kind: str, *, event_source: str) -> Prepared:
    """Config, model, home and runner options from the shared flags (raises ValueError...)."""
    config = load_client_config(args)
    model = RobotModel.load(args.robot or config.robot.name)
    home = model.home if args.home is None else np.array([float(v) for v in args.home.split(",")])
    if home.shape != (model.n_joints,):
        raise ValueError(f"--home needs {model.n_joints} values, got {home.shape[0]}")
    if not args.stale_ms > 0:
        raise ValueError("--stale-ms must be > 0")
    if not 0 <= args.process_response_ms <= 1000:
        raise ValueError("--process-response-ms must be in 0..1000")
    rate = args.rate or config.robot.control_rate_hz
    if not rate > 0:
        raise ValueError("--rate must be positive")
    # Path positions in the report: the TCP of the configured calibration file (a calibration
    # stored by the service since may move the TCP a little; rarely how far it travels).
    calibration = CellCalibration.load(config.robot.calibration or None, model.name)
    tcp = model.with_tcp(calibration.flange_T_tcp.to_se3())
    # The cell's config names the one driver the executor follows: by default, be that one.
    driver_id = args.driver_id or config.robot.driver_id
    config.keys.alive_driver(driver_id)  # a valid key chunk, or InvalidNameError
    priority = config.robot.realtime_priority
    if args.realtime_priority is not None:
        priority = args.realtime_priority
    if not 0 <= priority <= 99:
        raise ValueError(f"--realtime-priority must be in 0..99, got {priority}")
    options = RunnerOptions(
        rate_hz=rate,
        driver_id=driver_id,
        stale_setpoint_s=args.stale_ms / 1e3,
        enforce_limits=kind != "sim",  # the stand-in tells; a real robot refuses
        tcp_positions=tcp.tcp_positions,
        process_response_s=args.process_response_ms / 1e3,
        event_source=event_source,
    )
    return Prepared(config, model, home, rate, options, priority)


def add_sim_arguments(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """The ``sim`` kind's options (``skillcell driver sim`` and ``skillcell sim-robot``)."""
    parser.add_argument(
        "--lag-ms",
        type=float,
        default=0.0,
        help="first-order lag time constant of the joints (default 0)",
    )
    parser.add_argument(
        "--protective-stop-after",
        type=int,
        default=0,
        metavar="N",
        help="protective-stop after N setpoints, as a robot's safety system does (default 0: "
        "never); the driver's last state names the fault and it leaves",
    )


def build_driver(args: argparse.Namespace, prepared: Prepared) -> RobotDriver:
    """The driver of ``args.kind`` (raises ValueError for a bad setting)."""
    model, period = prepared.model, 1.0 / prepared.rate
    extra = prepared.config.extra
    if args.kind == "sim":
        from skillcell.service.sim.robot import SimDriver  # the stand-in, only for this kind

        if args.lag_ms < 0:
            raise ValueError("--lag-ms must be >= 0")
        if args.protective_stop_after < 0:
            raise ValueError("--protective-stop-after must be >= 0")
        return SimDriver(
            model.joint_names,
            prepared.home,
            period,
            lag_s=args.lag_ms / 1e3,
            protective_stop_after=args.protective_stop_after,
        )
    if args.kind == "physics":
        from skillcell.service.drivers.physics import PhysicsDriver

        settings = settings_from(extra, "physics", PhysicsSettings)
        if args.no_feedforward:
            settings.feedforward = False
        if args.bandwidth_hz is not None:
            settings.bandwidth_hz = args.bandwidth_hz
        return PhysicsDriver(model, prepared.home, settings, period)
    from skillcell.service.drivers.ur import URDriver

    settings = settings_from(extra, "ur", URSettings)
    if args.host:
        settings.host = args.host
    if args.lookahead is not None:
        settings.lookahead_time_s = args.lookahead
    if args.gain is not None:
        settings.gain = args.gain
    if args.process_output:
        output, _, index = args.process_output.partition(":")
        if output not in ("digital", "analog") or not index.isdigit():
            raise ValueError("--process-output must be digital:N or analog:N")
        settings.process_output, settings.process_output_index = output, int(index)
    home = prepared.home if args.move_home else None
    return URDriver(model.joint_names, settings, period, home=home)


def run(args: argparse.Namespace) -> int:
    return run_kind(args, args.kind, f"driver {args.kind}", event_source="driver")


def run_kind(
    args: argparse.Namespace,
    kind: str,
    name: str,
    *,
    event_source: str,
    build: Callable[[argparse.Namespace, Prepared], RobotDriver] = build_driver,
) -> int:
    """Prepare, build the driver, serve it until a signal or a stop, print the report."""
    try:
        prepared = prepare(args, kind, event_source=event_source)
        driver = build(args, prepared)
        conf = client_config(prepared.config.zenoh, connect=args.connect)
    except (ValueError, OSError, ConfigError, RobotModelError, CalibrationError) as error:
        print(f"skillcell {name}: {error}", file=sys.stderr)
        return 2
    # Before the session opens: its I/O threads, which carry the states, inherit the class.
    realtime = enter_realtime(prepared.priority)
    if realtime.reason:
        print(f"skillcell {name}: {realtime.reason}; normal scheduling", file=sys.stderr)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as error:
        print(f"skillcell {name}: cannot connect: {error}", file=sys.stderr)
        return 1
    model, rate = prepared.model, prepared.rate
    with session:
        report = serve_driver(
            session,
            prepared.config.keys,
            driver,
            JointLimits.for_robot(model),
            prepared.options,
            stop,
            ready=lambda: print(
                f"{name} {model.name}: {model.n_joints} joints at {rate:g} Hz", file=sys.stderr
            ),
        )
    print_report(report, args.json)
    if report.fault:
        print(f"skillcell {name}: {report.last_error}", file=sys.stderr)
        return 1
    return 0


def print_report(report: DriverReport, as_json: bool) -> None:
    if as_json:
        print(json.dumps(dataclasses.asdict(report)))
        return
    print(
        f"setpoints {report.setpoints}, limit violations {report.violations}, "
        f"sequence gaps {report.sequence_gaps}, stale holds {report.stale_holds}, "
        f"rejected {report.rejected_setpoints}"
        + (f", refused {report.refused_setpoints}" if report.refused_setpoints else "")
    )
    for line in report.first_violations:
        print(f"  {line}")
    for switch in report.process_switches:
        print(
            f"  process {'on ' if switch['on'] else 'off'} at {switch['path_mm']} mm "
            f"(setpoint {switch['sequence']} at {switch['planned_path_mm']} mm, lead "
            f"{switch['lead_measured_s']} s) {switch['reason']}".rstrip()
        )
    if report.driver:
        print("  " + ", ".join(f"{k} {v}" for k, v in report.driver.items()))
