"""Executing skills: the execute/stop/pause/resume queryables and the control-loop process.

Two processes, so the setpoint stream never waits for Python work elsewhere in the service:

- the **service process** (this module's :class:`Executor` component) answers the queries,
  plans in a worker thread (IK of the whole path, limits and continuity verified, via
  ``robot.plan.plan_motion``), publishes Events, and drives the preview;
- the **control process** (:func:`control_process_main`) is spawned once when the service
  starts. It owns its own Zenoh session, the declared setpoint publisher (congestion control
  BLOCK, express, real-time priority) and a polled robot-state subscriber, and runs the
  ruckig-based setpoint stream on a :class:`~service.control_loop.PacedLoop`. It talks to the
  service process over a pipe: commands in, progress and outcomes out.

The control process listens on a random loopback port of its own: two peers that only connect
to the service would not reach each other, and gossip scouting lets the robot driver find it.
"""

from __future__ import annotations

import contextlib
import ipaddress
import itertools
import logging
import multiprocessing
import multiprocessing.connection
import signal
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import Keys
from skillcell.service.config import Config, ZenohSection
from skillcell.service.robot_feedback import FeedbackMonitor, JointFeedback, RobotFeedback

log = logging.getLogger("skillcell")

SOURCE = "executor"


# ------------------------------------------------------------------------------ pipe messages


@dataclass(frozen=True)
class StartMotion:
    execution_id: int
    plan: Any  # StreamSpec


@dataclass(frozen=True)
class MotionCommand:
    """stop / pause / resume, answered by a CommandAck with the same token."""

    action: str
    token: int
    reason: str = ""


@dataclass(frozen=True)
class Shutdown:
    pass


@dataclass(frozen=True)
class WorkerReady:
    zid: str
    listen: tuple[str, ...]
    scheduler: str = ""  # e.g. "SCHED_FIFO 40", or "SCHED_OTHER (why)"


@dataclass(frozen=True)
class WorkerFailed:
    message: str


@dataclass(frozen=True)
class CommandAck:
    token: int
    accepted: bool
    reason: str = ""
    stop_duration: float = 0.0


@dataclass(frozen=True)
class MotionUpdate:
    """Progress (``phase`` approach / skill / stopping / paused) or the final outcome."""

    execution_id: int
    kind: str  # "started", "progress", "paused", "resumed", "stopping", "ended"
    phase: str
    time: float  # seconds of motion so far (setpoint time since start)
    q: tuple[float, ...]
    stats: dict[str, float | int]
    outcome: str = ""  # for "ended": finished / stopped / failed
    reason: str = ""
    details: dict[str, str] = field(default_factory=dict)


def decode_joint_state(payload: bytes, received_at: float) -> JointFeedback:
    """A JointState payload as JointFeedback (raises ValueError when malformed)."""
    message = pb.JointState()
    try:
        message.ParseFromString(payload)
    except Exception as error:  # protobuf raises its own DecodeError type
        raise ValueError(str(error)) from error
    # fromiter: a third of np.array's cost on a repeated field (this runs every control cycle).
    n = len(message.q)
    q = np.fromiter(message.q, float, n)
    n_qd = len(message.qd)
    qd = np.fromiter(message.qd, float, n_qd) if n_qd else np.zeros(n)
    return JointFeedback(
        q=q,
        qd=qd,
        stamp=message.time,
        received_at=received_at,
        names=tuple(message.joint_names),
    )


# ------------------------------------------------------------------------------ control process


@dataclass(frozen=True)
class ControlSettings:
    """Everything the control process needs, picklable (it is spawned, not forked)."""

    zenoh: ZenohSection
    connect: tuple[str, ...]
    prefix: str
    rate_hz: float
    stale_feedback_s: float
    joint_names: tuple[str, ...]
    limits: Any  # robot.limits.JointLimits
    spin_s: float = 0.0001
    progress_interval_s: float = 0.05
    # SCHED_FIFO priority where allowed; 0: normal scheduling ([robot] realtime_priority).
    realtime_priority: int = 0
    collect_interval_s: float = 0.02  # young-generation GC between cycles, this often


def control_process_main(settings: ControlSettings, conn: multiprocessing.connection.Connection):
    """Entry point of the spawned control process."""
    import gc

    from skillcell.service.learner import exit_with_parent

    # Until the worker serves (it then sees the service's end on its pipe and stops the robot
    # itself), a SIGKILLed service must not leave this process behind: the imports, numba's
    # warm-up and a Zenoh connect timeout take many seconds on a loaded machine.
    serving = threading.Event()
    exit_with_parent(multiprocessing.parent_process().pid, until=serving)  # type: ignore[union-attr]

    import zenoh

    from skillcell.robot.otg import warm_up
    from skillcell.service.control_loop import enter_realtime
    from skillcell.service.zenoh_config import worker_config

    # Before the session opens, so its I/O threads (they send the setpoints) inherit the class.
    scheduler = enter_realtime(settings.realtime_priority).label
    warm_up()  # numba kernels loaded now, not in the first cycles of a motion
    try:
        session = zenoh.open(worker_config(settings.zenoh, list(settings.connect) or None))
    except Exception as error:  # report instead of dying silently
        conn.send(WorkerFailed(f"control process cannot open Zenoh: {error}"))
        return
    with session:
        worker = ControlWorker(session, settings, conn, scheduler)
        serving.set()
        gc.freeze()  # the start-up heap is never scanned again (see PacedLoop collect_every)
        # The service decides when to stop: Ctrl-C to the process group must not kill the
        # loop mid-motion, and SIGTERM (e.g. to the whole group) ends with a jerk-limited stop.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, worker.request_shutdown)
        try:
            worker.serve()
        finally:
            worker.close()


class MotionRun:
    """One motion in the control process, around ``robot.otg.SetpointStream``.

    ``update()`` advances one control period and leaves the setpoint in ``q``, ``qd``, ``qdd``;
    ``phase`` is approach / skill / stopping / paused; ``done`` once at rest for good, with
    ``outcome`` finished / stopped / failed.
    """

    def __init__(
        self, execution_id: int, spec: StreamSpec, start: JointFeedback, settings: ControlSettings
    ) -> None:
        from skillcell.robot.otg import SetpointStream
        from skillcell.service.control_loop import PacedLoop

        self.execution_id = execution_id
        self.limits = spec.limits
        self.loop = PacedLoop(
            settings.rate_hz,
            spin_s=settings.spin_s,
            collect_every=max(1, round(settings.collect_interval_s * settings.rate_hz)),
        )
        # The driver's velocity only when it really moves: noise must not shape the approach.
        qd = start.qd if float(np.max(np.abs(start.qd))) > 1e-3 else None
        self.stream = SetpointStream(
            spec.reference, spec.limits, start.q, qd, spec.approach_fraction
        )
        self.n_samples = int(spec.reference.q.shape[0])
        self.q = start.q.copy()
        self.qd = np.zeros_like(self.q)
        self.qdd = np.zeros_like(self.q)
        self.elapsed = 0.0
        self.progress = 0.0
        self.done = False
        self.outcome = ""
        self.reason = ""
        self.max_tracking_error = 0.0
        self.phase = "approach"
        self._stop_reason = ""

    @property
    def stopping(self) -> bool:
        return self.phase == "stopping" or self.done

    def update(self) -> None:
        setpoint = self.stream.update()
        self.q, self.qd, self.qdd = setpoint.q, setpoint.qd, setpoint.qdd
        self.elapsed = setpoint.time
        self.progress = setpoint.progress
        self.phase = "paused" if setpoint.paused and setpoint.at_rest else setpoint.phase.value
        if setpoint.done and not self.done:
            error = setpoint.error
            if error:
                self._end("failed", error)
            elif self._stop_reason:
                self._end("stopped", self._stop_reason)
            else:
                self._end("finished")

    def stop(self, reason: str) -> float:
        """Begin a jerk-limited stop; returns the time to standstill."""
        if self.done:
            return 0.0
        duration = stop_duration(self.q, self.qd, self.qdd, self.limits)
        if not self._stop_reason:
            self._stop_reason = reason
        self.stream.request_stop(reason)
        self.phase = "stopping"
        return duration

    def pause(self) -> tuple[bool, str]:
        ack = self.stream.pause()
        return ack.accepted, ack.reason

    def resume(self) -> tuple[bool, str]:
        ack = self.stream.resume()
        return ack.accepted, ack.reason

    def fail(self, reason: str) -> None:
        self._end("failed", reason)

    def _end(self, outcome: str, reason: str = "") -> None:
        self.done = True
        self.outcome = outcome
        self.reason = reason

    def details(self) -> dict[str, str]:
        return {
            "max_tracking_error_rad": f"{self.max_tracking_error:.6f}",
            "skill_progress": f"{self.progress:.4f}",
            "skill_samples": str(self.n_samples),
        }


class ControlWorker:
    """The control process: idle until a StartMotion, then one paced loop per motion."""

    IDLE_POLL_S = 0.01
    SIGNAL_GRACE_S = 1.0

    def __init__(self, session, settings: ControlSettings, conn, scheduler: str = "") -> None:
        import zenoh

        self.session = session
        self.settings = settings
        self.conn = conn
        keys = Keys(settings.prefix)
        self.publisher = session.declare_publisher(
            keys.robot_setpoint,
            encoding=codec.encoding_for(pb.JointSetpoint),
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        self.monitor = FeedbackMonitor(
            settings.stale_feedback_s, n_joints=len(settings.joint_names)
        )
        self.feedback = RobotFeedback(
            session, keys.robot_state, self.monitor, decode_joint_state, polled=True
        )
        self.message = pb.JointSetpoint(joint_names=settings.joint_names)
        self.sequence = 0
        self.origin = time.perf_counter()
        self.clock_time = 0.0  # setpoint time, continuous across motions
        self.shutdown_requested = False
        self.signalled_at = 0.0
        self.service_gone = False
        listen = (
            tuple(str(loc) for loc in session.info.locators())
            if hasattr(session.info, "locators")
            else ()
        )
        conn.send(WorkerReady(str(session.zid()), listen, scheduler))

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.feedback.close()
            self.publisher.undeclare()

    def send(self, message: Any) -> None:
        """To the service; once the pipe broke (the service died) nothing more is sent."""
        if self.service_gone:
            return
        try:
            self.conn.send(message)
        except (EOFError, OSError):
            self.service_gone = True

    def request_shutdown(self, *_args: object) -> None:
        """SIGTERM: a running motion stops jerk-limited; then the process ends, after waiting
        a moment for the service's own Shutdown (a SIGTERM to the whole process group reaches
        the service too, and it must not see its control process vanish first)."""
        self.shutdown_requested = True
        self.signalled_at = time.monotonic()

    def serve(self) -> None:
        conn = self.conn
        while True:
            if self.shutdown_requested and (
                time.monotonic() - self.signalled_at > self.SIGNAL_GRACE_S
            ):
                return
            try:
                if not conn.poll(self.IDLE_POLL_S):
                    self.feedback.poll()
                    continue
                command = conn.recv()
            except (EOFError, OSError):  # ConnectionResetError, BrokenPipeError...
                return  # the service went away
            if isinstance(command, Shutdown):
                return
            if isinstance(command, StartMotion):
                self.run_motion(command)
                if self.shutdown_requested and not self.signalled_at:
                    return  # a Shutdown command during the motion
            elif isinstance(command, MotionCommand):
                # Nothing moves: stop is trivially done, pause/resume make no sense.
                accepted = command.action == "stop"
                self.send(CommandAck(command.token, accepted, "" if accepted else "no motion"))

    def fresh_start_state(self) -> JointFeedback | None:
        """A robot state that arrived after now (the ring holds an old one maybe)."""
        self.feedback.poll()
        before = time.perf_counter()
        deadline = before + self.settings.stale_feedback_s
        while time.perf_counter() < deadline:
            self.feedback.poll()
            latest = self.monitor.latest()
            if latest is not None and latest.received_at >= before:
                return latest
            time.sleep(0.0005)
        return None

    def send_update(self, run: MotionRun, kind: str, **extra: Any) -> None:
        self.send(
            MotionUpdate(
                execution_id=run.execution_id,
                kind=kind,
                phase=run.phase,
                time=run.elapsed,
                q=tuple(run.q.tolist()),
                stats=run.loop.stats.as_dict(),
                **extra,
            )
        )

    def send_failed_start(self, command: StartMotion, reason: str) -> None:
        """An execution that ended before its first setpoint."""
        self.send(
            MotionUpdate(
                command.execution_id, "ended", "approach", 0.0, (), {},
                outcome="failed", reason=reason,
            )
        )  # fmt: skip

    def run_motion(self, command: StartMotion) -> None:
        settings = self.settings
        start = self.fresh_start_state()
        if start is None:
            self.send_failed_start(
                command,
                "robot state unknown to the control loop: no JointState within "
                f"{settings.stale_feedback_s * 1e3:.0f} ms",
            )
            return
        try:
            run = MotionRun(command.execution_id, command.plan, start, settings)
        except ValueError as error:
            self.send_failed_start(command, str(error))
            return
        self.send_update(run, "started")
        conn, feedback, monitor, publisher = self.conn, self.feedback, self.monitor, self.publisher
        message = self.message
        period = run.loop.period_s
        progress_every = max(1, round(settings.progress_interval_s * settings.rate_hz))
        clock = time.perf_counter
        base_time = self.clock_time

        last_seen = [monitor.latest()]
        previous_q = [run.q]

        def cycle(index: int) -> bool:
            feedback.poll()
            latest = monitor.latest()
            if latest is not last_seen[0] and latest is not None:
                # Measured vs the setpoint sent one cycle earlier (the driver's latency).
                last_seen[0] = latest
                difference = latest.q - previous_q[0]
                error = max(float(difference.max()), -float(difference.min()))
                if error > run.max_tracking_error:
                    run.max_tracking_error = error
            if not run.stopping and monitor.is_stale(clock()):
                age = monitor.age(clock())
                reason = (
                    f"robot feedback stale ({age * 1e3:.0f} ms > "
                    f"{settings.stale_feedback_s * 1e3:.0f} ms)"
                )
                run.stop(reason)
                self.send_update(run, "stopping", reason=reason)
            try:
                while not self.service_gone and conn.poll():
                    self.handle_command(run, conn.recv())
            except (EOFError, OSError):  # the service died: stop, nobody to obey any more
                self.service_gone = True
                self.shutdown_requested = True
            if self.shutdown_requested and not run.stopping:
                run.stop("the service is shutting down")
            run.update()
            message.sequence = self.sequence
            message.time = base_time + index * period
            message.q[:] = run.q.tolist()
            message.qd[:] = run.qd.tolist()
            message.qdd[:] = run.qdd.tolist()
            publisher.put(message.SerializeToString())
            previous_q[0] = run.q
            self.sequence += 1
            if index % progress_every == 0:
                self.send_update(run, "progress")
            return not run.done

        try:
            run.loop.run(cycle)
        except Exception as error:  # a bug must not leave the robot without an outcome
            log.exception("control loop failed")
            run.fail(f"control loop error: {type(error).__name__}: {error}")
        self.clock_time = base_time + (run.loop.stats.cycles + 1) * period
        self.send_update(
            run, "ended", outcome=run.outcome, reason=run.reason, details=run.details()
        )

    def handle_command(self, run: MotionRun, command: Any) -> None:
        if isinstance(command, MotionCommand):
            if command.action == "stop":
                duration = run.stop(command.reason or "stop requested")
                self.send(CommandAck(command.token, True, stop_duration=duration))
                self.send_update(run, "stopping", reason=run.reason)
            elif command.action == "pause":
                ok, reason = run.pause()
                self.send(CommandAck(command.token, ok, reason))
                if ok:
                    self.send_update(run, "paused")
            elif command.action == "resume":
                ok, reason = run.resume()
                self.send(CommandAck(command.token, ok, reason))
                if ok:
                    self.send_update(run, "resumed")
        elif isinstance(command, StartMotion):
            self.send(
                MotionUpdate(
                    command.execution_id,
                    "ended",
                    "approach",
                    0.0,
                    (),
                    {},
                    outcome="failed",
                    reason="another execution is running",
                )
            )
        elif isinstance(command, Shutdown):
            self.shutdown_requested = True
            run.stop("the service is shutting down")


# ------------------------------------------------------------------------------ robot glue


def pause_key(keys: Keys) -> str:
    """Old name of ``keys.robot_pause``, kept until service/commands/stop.py and
    tests/reliability use the key from proto/keys.py."""
    return keys.robot_pause


def resume_key(keys: Keys) -> str:
    """Old name of ``keys.robot_resume`` (see :func:`pause_key`)."""
    return keys.robot_resume


def load_calibration(config: Config, calibration_type):
    """The cell calibration: the configured TOML file, else the robot's default layout."""
    import tomllib
    from pathlib import Path

    if not config.robot.calibration:
        return calibration_type.default(config.robot.name)
    path = Path(config.robot.calibration).expanduser()
    with path.open("rb") as handle:
        return calibration_type.from_dict(tomllib.load(handle), config.robot.name)


def executor_limits(robot, config: Config):
    """The limits setpoints are planned and streamed with: the robot's limits scaled down by
    the config's ``[limits]`` (never above the robot's, so the driver's check holds)."""
    from skillcell.robot.limits import JointLimits

    hard = JointLimits.for_robot(robot)
    section = config.limits
    return JointLimits(
        hard.lower,
        hard.upper,
        hard.velocity * section.velocity_scale,
        np.minimum(hard.acceleration, section.max_acceleration) * section.acceleration_scale,
        np.minimum(hard.jerk, section.max_jerk),
        position_margin=max(hard.position_margin, section.position_margin_rad),
        planning_fraction=hard.planning_fraction,
    )


# ------------------------------------------------------------------------------ planning


@dataclass(frozen=True)
class PlanFailure:
    """Why a skill cannot be executed (and where, for an unreachable waypoint)."""

    reason: str
    waypoint: int | None = None
    pose: pb.Pose | None = None


@dataclass(frozen=True, eq=False)
class StreamSpec:
    """What the control process needs to build ``robot.otg.SetpointStream`` (small, picklable:
    the MotionPlan itself holds Pinocchio models)."""

    reference: Any  # robot.otg.JointReference
    limits: Any  # robot.limits.JointLimits
    approach_fraction: float


@dataclass(frozen=True, eq=False)
class PlannedExecution:
    stream: StreamSpec
    duration: float  # approach + skill
    approach_duration: float
    n_waypoints: int
    summary: dict[str, Any]


def plan_execution(trajectory, robot, calibration, limits, q_start, speed_scale, rate_hz):
    """``robot.plan.plan_motion`` from ``q_start``: PlannedExecution or PlanFailure."""
    from skillcell.robot.plan import PlanError, plan_motion

    plan = plan_motion(
        trajectory,
        robot,
        calibration,
        np.asarray(q_start, dtype=float),
        speed_scale,
        limits=limits,
        rate_hz=rate_hz,
    )
    if isinstance(plan, PlanError):
        pose = None
        if plan.position is not None:
            x, y, z = plan.position
            pose = pb.Pose(position=pb.Vector3(x=x, y=y, z=z))
            if plan.quaternion is not None:
                qx, qy, qz, qw = plan.quaternion
                pose.orientation.CopyFrom(pb.Quaternion(x=qx, y=qy, z=qz, w=qw))
        return PlanFailure(f"{plan.kind}: {plan.reason}", plan.index, pose)
    return PlannedExecution(
        stream=StreamSpec(plan.reference, plan.limits, plan.approach_fraction),
        duration=plan.duration,
        approach_duration=plan.approach_duration,
        n_waypoints=int(plan.joint_path.q.shape[0]),
        summary=plan.summary(),
    )


def stop_duration(q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, limits) -> float:
    """Seconds a jerk-limited stop from this state takes (ruckig velocity interface)."""
    import ruckig

    n = q.shape[0]
    inp = ruckig.InputParameter(n)
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.current_position, inp.current_velocity = q.tolist(), qd.tolist()
    inp.current_acceleration = qdd.tolist()
    inp.target_velocity, inp.target_acceleration = [0.0] * n, [0.0] * n
    inp.max_velocity = limits.velocity.tolist()
    inp.max_acceleration = limits.acceleration.tolist()
    inp.max_jerk = limits.jerk.tolist()
    trajectory = ruckig.Trajectory(n)
    try:
        ruckig.Ruckig(n).calculate(inp, trajectory)
    except ruckig.RuckigError:
        return 0.0
    return float(trajectory.duration)


def open_preview(robot, config: Config, events):
    """The meshcat preview from robot/ (bound to the configured host), or None without it."""
    try:
        from skillcell.robot.preview import Preview
    except ImportError:
        events.warning(
            SOURCE,
            "executor.preview_unavailable",
            "robot.preview is not available: running without a preview",
        )
        return None
    try:
        preview = Preview(robot, host=config.preview.host, port=config.preview.port)
    except Exception as error:  # the preview is optional: never fail the service for it
        events.warning(SOURCE, "executor.preview_unavailable", f"preview not started: {error}")
        return None
    host = config.preview.host
    try:
        loopback = ipaddress.ip_address(socket.gethostbyname(host)).is_loopback
    except (OSError, ValueError):
        loopback = False
    if loopback:
        message = f"preview at {preview.url} (bound to {host}: this machine only)"
        events.info(SOURCE, "executor.preview_started", message, url=preview.url, host=host)
        log.info(message)
    else:
        message = (
            f"preview at {preview.url} is bound to {host}: reachable from the network, "
            "without authentication"
        )
        events.warning(SOURCE, "executor.preview_started", message, url=preview.url, host=host)
        log.warning(message)
    return preview


def _loopback_form(endpoint: str) -> str:
    """``proto/host:port[...]`` with an unspecified (all-interfaces) host replaced by loopback:
    a service listening on every interface is reachable on loopback."""
    proto, sep, rest = endpoint.partition("/")
    host, colon, tail = rest.rpartition(":")
    bare = host.strip("[]")
    try:
        unspecified = ipaddress.ip_address(bare).is_unspecified
    except ValueError:
        return endpoint
    if not (sep and colon and unspecified):
        return endpoint
    loopback = "[::1]" if ":" in bare else "127.0.0.1"
    return f"{proto}/{loopback}:{tail}"


# ------------------------------------------------------------------------------ service side


@dataclass
class Execution:
    """One execute request, from planning to its outcome."""

    id: int
    skill: str
    version: int
    speed_scale: float
    state: str = "planning"  # planning / approach / skill / stopping / paused / ended
    cancelled: str = ""  # set by a stop during planning
    planned_duration: float = 0.0
    approach_duration: float = 0.0
    planning_s: float = 0.0
    progress_time: float = 0.0
    outcome: str = ""
    reason: str = ""
    details: dict[str, str] = field(default_factory=dict)
    stats: dict[str, float | int] = field(default_factory=dict)
    reported_missed: int = 0
    ended_at: float = 0.0


class Executor:
    """The executor component: queryables, planning, the control process, events, preview."""

    name = "executor"
    PREVIEW_INTERVAL_S = 0.04  # preview follows the setpoints at <= 25 Hz
    PROGRESS_EVENT_INTERVAL_S = 1.0
    CONTROL_START_TIMEOUT_S = 30.0
    CLOSE_STOP_TIMEOUT_S = 1.2  # for the jerk-limited stop of a motion, within serve's 2 s

    def __init__(self) -> None:
        self._ctx = None
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._active: Execution | None = None
        self._last: Execution | None = None
        self._ids = itertools.count(1)
        self._tokens = itertools.count(1)
        self._pending: dict[int, tuple[Any, str, Execution | None]] = {}
        self._worker_ready = threading.Event()
        self._worker_error = ""
        self._scheduler = ""  # the control process's, as it reported when ready
        self._closing = False
        self._preview = None
        self._last_preview = 0.0
        self._last_progress_event = 0.0
        self.executions = 0

    # --- life cycle -----------------------------------------------------------------------

    def start(self, ctx) -> None:
        from skillcell.robot.calibration import CellCalibration
        from skillcell.robot.model import RobotModel

        self._ctx = ctx
        config: Config = ctx.config
        keys = ctx.keys
        self.robot = RobotModel.load(config.robot.name)
        self.calibration = load_calibration(config, CellCalibration)
        self.limits = executor_limits(self.robot, config)
        self.monitor = FeedbackMonitor(
            config.robot.stale_feedback_ms / 1e3, n_joints=self.robot.n_joints
        )
        self.feedback = RobotFeedback(
            ctx.session, keys.robot_state, self.monitor, decode_joint_state
        )
        settings = ControlSettings(
            zenoh=config.zenoh,
            connect=tuple(self._service_endpoints(ctx)),
            prefix=keys.prefix,
            rate_hz=config.robot.control_rate_hz,
            stale_feedback_s=config.robot.stale_feedback_ms / 1e3,
            joint_names=self.robot.joint_names,
            limits=self.limits,
            realtime_priority=config.robot.realtime_priority,
        )
        spawn = multiprocessing.get_context("spawn")
        self._conn, child_conn = spawn.Pipe()
        self._process = spawn.Process(
            target=control_process_main,
            args=(settings, child_conn),
            name="skillcell-control",
            daemon=True,
        )
        self._process.start()
        child_conn.close()
        self._reader = threading.Thread(
            target=self._read_worker, name="executor-reader", daemon=True
        )
        self._reader.start()
        ctx.declare_queryable(keys.execute_any, self._on_execute, source=SOURCE)
        ctx.declare_queryable(keys.robot_stop, self._on_stop, source=SOURCE)
        ctx.declare_queryable(keys.robot_pause, self._on_pause, source=SOURCE)
        ctx.declare_queryable(keys.robot_resume, self._on_resume, source=SOURCE)
        if config.preview.enabled:
            self._preview = open_preview(self.robot, config, ctx.events)

    def _service_endpoints(self, ctx) -> list[str]:
        """Where the control process connects: the service's own listeners (loopback form)."""
        return [_loopback_form(endpoint) for endpoint in ctx.listen_endpoints]

    def close(self) -> None:
        self._closing = True
        with self._lock:
            moving = self._active is not None
        with contextlib.suppress(Exception):
            self._send(Shutdown())
        # A motion ends with a jerk-limited stop in the control process: give it time.
        self._process.join(timeout=self.CLOSE_STOP_TIMEOUT_S if moving else 0.4)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(timeout=0.5)
        with contextlib.suppress(Exception):
            self._conn.close()
        self._reader.join(timeout=0.5)
        self.feedback.close()
        if self._preview is not None:
            with contextlib.suppress(Exception):
                self._preview.close()

    def _send(self, message: Any) -> None:
        with self._send_lock:
            self._conn.send(message)

    # --- queries --------------------------------------------------------------------------

    def _reject(self, request, reason: str, kind: str = "execution.rejected", **extra: Any):
        self._ctx.events.warning(SOURCE, kind, reason, key=request.key)
        reply = pb.ExecuteReply(accepted=False, reason=reason)
        for name, value in extra.items():
            if name == "failing_pose":
                reply.failing_pose.CopyFrom(value)
            else:
                setattr(reply, name, value)
        return reply

    def _on_execute(self, request):
        from skillcell.service.node import bad_request
        from skillcell.service.store import NotFoundError

        ctx = self._ctx
        skill = ctx.keys.skill_of_key(request.key, "execute")
        if skill is None or not request.is_concrete:
            raise bad_request("execute needs one concrete key <prefix>/skills/<name>/execute")
        message = request.message(pb.ExecuteRequest)
        speed = message.speed_scale or ctx.config.robot.speed_scale
        if not (np.isfinite(speed) and 0.0 < speed <= 1.0):
            return self._reject(request, f"speed_scale must be in (0, 1], got {speed}")
        if message.robot and message.robot != self.robot.name:
            return self._reject(
                request, f"this cell drives robot {self.robot.name!r}, not {message.robot!r}"
            )
        if not self._worker_ready.is_set():
            return self._reject(
                request, self._worker_error or "the control loop process is not ready yet"
            )
        version = message.version if message.HasField("version") else None
        with self._lock:
            if self._active is not None:
                active = self._active
                return self._reject(
                    request,
                    f"another execution is running (#{active.id}, skill {active.skill!r}, "
                    f"{active.state})",
                )
            self.feedback.poll()
            start = self.monitor.fresh()
            if start is None:
                age = self.monitor.age()
                when = "never received" if age is None else f"last one {age * 1e3:.0f} ms ago"
                return self._reject(
                    request,
                    f"robot state unknown: no fresh JointState on {ctx.keys.robot_state} ({when})",
                )
            try:
                record, learned = ctx.store.load_skill(skill, version)
            except NotFoundError as error:
                return self._reject(request, str(error))
            execution = Execution(next(self._ids), skill, record.version, speed)
            self._active = execution
            self.executions += 1
        request.defer()
        threading.Thread(
            target=self._plan_and_start,
            args=(request, execution, learned.trajectory, start),
            name=f"executor-plan-{execution.id}",
            daemon=True,
        ).start()
        return None

    def _plan_and_start(self, request, execution: Execution, trajectory, start) -> None:
        ctx = self._ctx
        began = time.perf_counter()
        try:
            result = plan_execution(
                trajectory,
                self.robot,
                self.calibration,
                self.limits,
                start.q,
                execution.speed_scale,
                ctx.config.robot.control_rate_hz,
            )
        except Exception as error:  # a planner bug: reject with the reason, keep serving
            log.exception("planning failed")
            result = PlanFailure(f"planning error: {type(error).__name__}: {error}")
        execution.planning_s = time.perf_counter() - began
        if isinstance(result, PlanFailure):
            self._finish_without_motion(execution)
            extra = {}
            if result.waypoint is not None:
                extra["failing_waypoint"] = result.waypoint
                extra["failing_pose"] = result.pose
            request.reply(self._reject(request, result.reason, **extra))
            return
        plan = result
        execution.planned_duration = plan.duration
        execution.approach_duration = plan.approach_duration
        if execution.cancelled:
            self._finish_without_motion(execution)
            request.reply(self._reject(request, f"stopped before motion: {execution.cancelled}"))
            return
        if self._preview is not None:
            with contextlib.suppress(Exception):
                self._preview.show_plan(plan)
        ctx.events.info(
            SOURCE,
            "execution.planned",
            f"skill {execution.skill!r} v{execution.version}: {plan.duration:.2f} s planned "
            f"(approach {plan.approach_duration:.2f} s), planning took "
            f"{execution.planning_s * 1e3:.0f} ms",
            execution=execution.id,
            skill=execution.skill,
            version=execution.version,
            planned_duration=f"{plan.duration:.4f}",
            speed_scale=execution.speed_scale,
            planning_ms=f"{execution.planning_s * 1e3:.1f}",
            waypoints=plan.n_waypoints,
            warnings="; ".join(plan.summary.get("warnings", [])),
        )
        try:
            self._send(StartMotion(execution.id, plan.stream))
        except (OSError, EOFError, ValueError) as error:
            self._finish_without_motion(execution)
            request.reply(self._reject(request, f"control loop unavailable: {error}"))
            return
        request.reply(
            pb.ExecuteReply(
                accepted=True, planned_duration=plan.duration, version=execution.version
            )
        )

    def _finish_without_motion(self, execution: Execution) -> None:
        with self._lock:
            execution.state = "ended"
            execution.outcome = "rejected"
            execution.ended_at = time.time()
            if self._active is execution:
                self._active = None

    def _motion_command(self, request, action: str, reply_type, reason: str = ""):
        with self._lock:
            active = self._active
            if active is not None and active.state == "planning":
                if action == "stop":
                    active.cancelled = reason or "stop requested"
                    return reply_type(accepted=True, reason="execution cancelled before motion")
                return reply_type(accepted=False, reason="the execution is still planning")
            token = next(self._tokens)
            request.defer()
            self._pending[token] = (request, action, active)
        try:
            self._send(MotionCommand(action, token, reason))
        except (OSError, EOFError, ValueError) as error:
            with self._lock:
                self._pending.pop(token, None)
            request.reply(reply_type(accepted=False, reason=f"control loop unavailable: {error}"))
        return None

    def _on_stop(self, request):
        message = request.message(pb.StopRequest)
        if message.robot and message.robot != self.robot.name:
            return pb.StopReply(accepted=False, reason=f"this cell drives {self.robot.name!r}")
        return self._motion_command(
            request, "stop", pb.StopReply, message.reason or "stop requested"
        )

    def _on_pause(self, request):
        request.message(pb.StopRequest)  # validates the payload when there is one
        return self._motion_command(request, "pause", pb.StopReply)

    def _on_resume(self, request):
        request.message(pb.StopRequest)
        return self._motion_command(request, "resume", pb.StopReply)

    # --- control process messages ---------------------------------------------------------

    def _read_worker(self) -> None:
        """Reader thread: the control process's ready message, then its acks and updates.

        The pipe breaking (EOFError; OSError such as ConnectionResetError or BrokenPipeError,
        or "handle is closed" once :meth:`close` closed our end) ends the thread quietly at
        shutdown; otherwise it means the control process died, which is reported.
        """
        try:
            if self._wait_for_worker():
                self._read_messages()
        except (EOFError, OSError):
            pass
        if self._closing:
            return
        ready = self._worker_ready.is_set()
        self._worker_ready.clear()
        if not ready and self._worker_error:
            return  # start-up failure, already reported
        self._worker_error = (
            "the control loop process exited"
            if ready
            else "the control loop process exited before it was ready"
        )
        self._ctx.events.error(
            SOURCE,
            "executor.control_failed",
            self._worker_error,
            exitcode=self._process.exitcode,
        )
        with self._lock:
            active, self._active = self._active, None
        if active is not None:
            active.outcome, active.reason = "failed", self._worker_error
        self._ctx.cpu_reservation.release_all()

    def _wait_for_worker(self) -> bool:
        """Until WorkerReady (True) or WorkerFailed / no start in time (False, reported)."""
        ctx = self._ctx
        deadline = time.monotonic() + self.CONTROL_START_TIMEOUT_S
        while not self._closing:
            if not self._conn.poll(0.2):
                if time.monotonic() > deadline or not self._process.is_alive():
                    self._worker_error = "the control loop process did not start"
                    ctx.events.error(SOURCE, "executor.control_failed", self._worker_error)
                    return False
                continue
            first = self._conn.recv()
            if isinstance(first, WorkerFailed):
                self._worker_error = first.message
                ctx.events.error(SOURCE, "executor.control_failed", first.message)
                return False
            if isinstance(first, WorkerReady):
                self._scheduler = first.scheduler
                self._worker_ready.set()
                ctx.events.info(
                    SOURCE,
                    "executor.ready",
                    f"control loop process ready (pid {self._process.pid})",
                    pid=self._process.pid,
                    zid=first.zid,
                    scheduler=first.scheduler,
                    rate_hz=ctx.config.robot.control_rate_hz,
                )
                return True
        return False

    def _read_messages(self) -> None:
        while True:
            message = self._conn.recv()  # EOFError / OSError when the pipe closes
            try:
                self._dispatch(message)
            except Exception:  # never lose the reader
                log.exception("executor: handling %r failed", type(message).__name__)

    def _dispatch(self, message: Any) -> None:
        if isinstance(message, CommandAck):
            self._on_ack(message)
        elif isinstance(message, MotionUpdate):
            self._on_update(message)

    def _on_ack(self, ack: CommandAck) -> None:
        with self._lock:
            pending = self._pending.pop(ack.token, None)
        if pending is None:
            return
        request, action, execution = pending
        if action == "stop":
            reason = ack.reason or ("stopping" if execution is not None else "no motion")
            request.reply(
                pb.StopReply(accepted=ack.accepted, stop_duration=ack.stop_duration, reason=reason)
            )
        else:
            request.reply(pb.StopReply(accepted=ack.accepted, reason=ack.reason))
            if ack.accepted and execution is not None:
                self._ctx.events.info(
                    SOURCE,
                    f"execution.{action}d",
                    f"execution #{execution.id} {action}d",
                    execution=execution.id,
                )

    def _execution(self, execution_id: int) -> Execution | None:
        with self._lock:
            active = self._active
        return active if active is not None and active.id == execution_id else None

    def _on_update(self, update: MotionUpdate) -> None:
        ctx = self._ctx
        execution = self._execution(update.execution_id)
        if execution is None:
            return
        previous_phase = execution.state
        execution.state = update.phase
        execution.progress_time = update.time
        execution.stats = dict(update.stats)
        common = {"execution": execution.id, "skill": execution.skill}
        missed = int(update.stats.get("missed_cycles", 0))
        if missed > execution.reported_missed:
            ctx.events.warning(
                SOURCE,
                "execution.missed_cycles",
                f"control loop missed {missed - execution.reported_missed} cycle(s) "
                f"(total {missed}, max lateness {update.stats.get('max_lateness_ms', 0):.2f} ms)",
                **common,
                missed_cycles=missed,
            )
            execution.reported_missed = missed
        if update.q:
            self._follow(update.q)
        if update.kind == "started":
            ctx.cpu_reservation.hold(execution.id)  # learning moves off the reserved CPUs
            ctx.events.info(
                SOURCE,
                "execution.started",
                f"execution #{execution.id}: approach then skill {execution.skill!r}",
                **common,
                planned_duration=f"{execution.planned_duration:.4f}",
            )
        elif update.kind == "progress":
            if update.phase != previous_phase:
                ctx.events.info(
                    SOURCE,
                    "execution.phase",
                    f"execution #{execution.id}: {update.phase}",
                    **common,
                    phase=update.phase,
                )
            now = time.monotonic()
            if now - self._last_progress_event >= self.PROGRESS_EVENT_INTERVAL_S:
                self._last_progress_event = now
                fraction = (
                    update.time / execution.planned_duration
                    if (execution.planned_duration > 0)
                    else 0.0
                )
                ctx.events.info(
                    SOURCE,
                    "execution.progress",
                    f"execution #{execution.id}: {update.phase} {update.time:.1f} s / "
                    f"{execution.planned_duration:.1f} s",
                    **common,
                    phase=update.phase,
                    time=f"{update.time:.3f}",
                    fraction=f"{min(fraction, 1.0):.3f}",
                )
        elif update.kind == "stopping":
            ctx.events.warning(
                SOURCE,
                "execution.stopping",
                f"execution #{execution.id}: jerk-limited stop: {update.reason}",
                **common,
                reason=update.reason,
            )
        elif update.kind in ("paused", "resumed"):
            ctx.events.info(
                SOURCE,
                f"execution.{update.kind}",
                f"execution #{execution.id} {update.kind}",
                **common,
            )
        elif update.kind == "ended":
            ctx.cpu_reservation.release(execution.id)
            execution.outcome = update.outcome
            execution.reason = update.reason
            execution.details = dict(update.details)
            execution.ended_at = time.time()
            details = {
                **common,
                "outcome": update.outcome,
                "planned_duration": f"{execution.planned_duration:.4f}",
                "executed_duration": f"{update.time:.4f}",
                **update.details,
                **{k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in update.stats.items()},
            }
            text = f"execution #{execution.id} {update.outcome} after {update.time:.2f} s" + (
                f": {update.reason}" if update.reason else ""
            )
            if update.outcome == "finished":
                ctx.events.info(SOURCE, "execution.finished", text, **details)
            elif update.outcome == "stopped":
                ctx.events.warning(
                    SOURCE, "execution.stopped", text, reason=update.reason, **details
                )
            else:
                ctx.events.error(SOURCE, "execution.failed", text, reason=update.reason, **details)
            with self._lock:
                if self._active is execution:
                    self._active = None
                self._last = execution

    def _follow(self, q: tuple[float, ...]) -> None:
        if self._preview is None:
            return
        now = time.monotonic()
        if now - self._last_preview < self.PREVIEW_INTERVAL_S:
            return
        self._last_preview = now
        with contextlib.suppress(Exception):
            self._preview.follow(np.asarray(q))

    # --- status ---------------------------------------------------------------------------

    def contribute_status(self, status: pb.ServiceStatus) -> None:
        component = status.components.add(name=self.name)
        details = component.details
        details["robot"] = self.robot.name
        details["control_rate_hz"] = f"{self._ctx.config.robot.control_rate_hz:g}"
        details["control_process"] = (
            f"pid {self._process.pid}"
            if self._worker_ready.is_set()
            else (self._worker_error or "starting")
        )
        if self._scheduler:
            details["control_scheduler"] = self._scheduler
        self.feedback.poll()
        age = self.monitor.age()
        details["robot_feedback"] = "never" if age is None else f"{age * 1e3:.0f} ms ago"
        details["executions"] = str(self.executions)
        with self._lock:
            active, last = self._active, self._last
        details["state"] = "idle" if active is None else f"#{active.id} {active.state}"
        if last is not None:
            details["last_outcome"] = f"#{last.id} {last.skill} {last.outcome} {last.reason}"
        if self._preview is not None:
            details["preview"] = getattr(self._preview, "url", "")
