"""The executor's service side: the component, its queryables, and the control process it runs.

The non-real-time half of the executor, as ros2_control's executor spins the non-real-time
side beside the real-time thread: :class:`Executor` answers ``execute``, ``robot/stop``,
``robot/pause`` and ``robot/resume``, plans in a worker thread (:mod:`.planning`), spawns the
control process (:mod:`.control`) once at start and talks to it over the pipe
(:mod:`.pipe`), turns its updates into Events, drives the preview (:mod:`.live_preview`) and
reports status. Nothing here runs in the control loop; a slow query or plan never delays a
setpoint.
"""

from __future__ import annotations

import itertools
import logging
import multiprocessing
import os
import threading
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import zenoh

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.calibration.component import current_calibration
from skillcell.service.executor.control import control_process_main
from skillcell.service.executor.feedback import (
    FeedbackMonitor,
    RobotFeedback,
    decode_joint_state,
    watch_driver,
)
from skillcell.service.executor.live_preview import ExecutionPreview, open_preview
from skillcell.service.executor.pipe import (
    CommandAck,
    ControlSettings,
    ExecutionState,
    FeedbackCounts,
    MotionAction,
    MotionCommand,
    MotionUpdate,
    Outcome,
    Shutdown,
    StartMotion,
    StreamSpec,
    UpdateKind,
    WorkerFailed,
    WorkerReady,
)
from skillcell.service.executor.planning import (
    PlanFailure,
    configured_limits,
    plan_execution,
    planned_joint_motion,
)
from skillcell.service.executor.recording import ExecutionRecorder
from skillcell.service.node.config import Config
from skillcell.service.node.context import Request, ServiceContext, bad_request
from skillcell.service.node.events import RateLimiter, cut
from skillcell.service.node.zenoh_config import loopback_form
from skillcell.service.storage.store import NotFoundError

log = logging.getLogger("skillcell")

SOURCE = "executor"
MOVE_SKILL = "<move>"  # the Execution.skill of a point-to-point move (robot/move)
MOVE_FRACTION = 0.3  # default share of the limits a move uses


def trusting_monitor(
    config: Config, n_joints: int, joint_names: tuple[str, ...]
) -> FeedbackMonitor:
    """The robot-state monitor with the configured driver and plausibility bounds."""
    robot = config.robot
    return FeedbackMonitor(
        robot.stale_feedback_ms / 1e3,
        n_joints=n_joints,
        driver_id=robot.driver_id,
        joint_names=tuple(joint_names),
        max_jump_rad=robot.max_state_jump_rad,
        foreign_hold_s=robot.foreign_hold_ms / 1e3,
    )


def fault_refusal(fault: str) -> str:
    """Why no motion starts after the driver's last state named a fault of the robot."""
    return (
        f"the robot stopped itself: {fault} (the driver's last state): clear it at the robot, "
        "then start the driver again"
    )


@dataclass
class Execution:
    """One execute request, from planning to its outcome."""

    id: int
    skill: str
    version: int
    speed_scale: float
    state: ExecutionState = ExecutionState.PLANNING
    cancelled: str = ""  # set by a stop during planning
    planned_duration: float = 0.0
    approach_duration: float = 0.0
    planning_s: float = 0.0
    progress_time: float = 0.0
    outcome: Outcome | None = None
    reason: str = ""
    details: dict[str, str] = field(default_factory=dict)
    stats: dict[str, float | int] = field(default_factory=dict)
    reported_missed: int = 0
    ended_at: float = 0.0
    calibration_version: int = 0  # the stored cell calibration planned with (0: configured)


class Executor:
    """The executor component: queryables, planning, the control process, events, preview."""

    name = "executor"
    PREVIEW_INTERVAL_S = 0.04  # preview follows the setpoints at <= 25 Hz
    PROGRESS_EVENT_INTERVAL_S = 1.0
    CONTROL_START_TIMEOUT_S = 30.0
    CLOSE_STOP_TIMEOUT_S = 1.2  # for the jerk-limited stop of a motion, within serve's 2 s
    READER_DRAIN_TIMEOUT_S = 0.5  # for the last updates after the control process exited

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
        self._preview: ExecutionPreview | None = None
        self._last_preview = 0.0
        self._last_progress_event = 0.0
        self._recording: ExecutionRecorder | None = None
        self._foreign_events = RateLimiter(1.0)
        self._control_counts: FeedbackCounts | None = None  # the control process's view
        self.executions = 0

    # --- life cycle -----------------------------------------------------------------------

    def start(self, ctx: ServiceContext) -> None:
        from skillcell.robot.calibration import CellCalibration
        from skillcell.robot.model import RobotModel

        self._ctx = ctx
        config: Config = ctx.config
        keys = ctx.keys
        self.robot = RobotModel.load(config.robot.name)
        self.calibration = CellCalibration.load(config.robot.calibration, config.robot.name)
        self.limits = configured_limits(self.robot, config.limits)
        self.monitor = trusting_monitor(config, self.robot.n_joints, self.robot.joint_names)
        # Declared through the context, which undeclares it with the queryables.
        self.feedback = RobotFeedback(
            ctx, keys.robot_state, self.monitor, decode_joint_state, on_foreign=self._on_foreign
        )
        self._driver_watch = watch_driver(
            ctx.session, keys.alive_driver(config.robot.driver_id), self.monitor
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
            trace_dir=os.environ.get("SKILLCELL_CYCLE_TRACE", ""),
            driver_id=config.robot.driver_id,
            foreign_hold_s=config.robot.foreign_hold_ms / 1e3,
            max_state_jump_rad=config.robot.max_state_jump_rad,
            start_confirm_samples=config.robot.start_confirm_samples,
            start_tolerance_rad=config.robot.start_tolerance_rad,
            max_tracking_error_rad=config.robot.max_tracking_error_rad,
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
        if config.recording.enabled:  # MCAP files of the executions (execution_recording.py)
            self._recording = ExecutionRecorder(ctx, config.recording)
            self._recording.start()
        ctx.declare_queryable(keys.execute_any, self._on_execute, source=SOURCE)
        ctx.declare_queryable(keys.robot_stop, self._on_stop, source=SOURCE)
        ctx.declare_queryable(keys.robot_pause, self._on_pause, source=SOURCE)
        ctx.declare_queryable(keys.robot_resume, self._on_resume, source=SOURCE)
        ctx.declare_queryable(keys.robot_move, self._on_move, source=SOURCE)
        if config.preview.enabled:
            self._preview = open_preview(
                self.robot, config, ctx.events, SOURCE, calibration=self.calibration
            )

    def _service_endpoints(self, ctx: ServiceContext) -> list[str]:
        """Where the control process connects: the service's own listeners (loopback form)."""
        return [loopback_form(endpoint) for endpoint in ctx.listen_endpoints]

    def _on_foreign(self, driver_id: str) -> None:
        """A state from another publisher than the driver (the feedback's thread): an ERROR
        Event, at most one a second, with how many were held back."""
        allowed, held = self._foreign_events.allow("foreign")
        if not allowed:
            return
        self._ctx.events.error(
            SOURCE,
            "robot.foreign_state",
            f"a JointState on {self._ctx.keys.robot_state} from {cut(driver_id or '<no id>')!r}, "
            f"not the configured driver {self.monitor.driver_id!r}: ignored, and no motion "
            "starts or goes on meanwhile",
            driver_id=cut(driver_id),
            total=self.monitor.foreign,
            not_reported_since_last=held,
        )

    def close(self) -> None:
        self._closing = True
        try:
            self._driver_watch.undeclare()
        except zenoh.ZError as error:
            log.warning("executor: undeclaring the driver watch failed: %s", error)
        with self._lock:
            moving = self._active is not None
        try:
            self._send(Shutdown())
        except (OSError, EOFError, ValueError) as error:  # the control process is gone already
            log.warning("executor: Shutdown not sent to the control process: %s", error)
        # A motion ends with a jerk-limited stop in the control process: give it time.
        self._process.join(timeout=self.CLOSE_STOP_TIMEOUT_S if moving else 0.4)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(timeout=0.5)
        # The control process is gone: the reader drains its last updates (the execution's
        # end Event) up to the pipe's EOF before our end is closed; closing first lost the
        # `execution.stopped` of a motion stopped by SIGTERM (test_integration_demo_signals).
        self._reader.join(timeout=self.READER_DRAIN_TIMEOUT_S)
        try:
            self._conn.close()
        except OSError as error:
            log.warning("executor: closing the pipe failed: %s", error)
        self._reader.join(timeout=0.5)
        if self._recording is not None:
            self._recording.close()
        if self._preview is not None:
            self._preview.close()  # reports its own failure

    def _send(self, message: Any) -> None:
        with self._send_lock:
            self._conn.send(message)

    # --- queries --------------------------------------------------------------------------

    def _reject(
        self, request: Request, reason: str, kind: str = "execution.rejected", **extra: Any
    ):
        self._ctx.events.warning(SOURCE, kind, reason, key=request.key)
        reply = pb.ExecuteReply(accepted=False, reason=reason)
        for name, value in extra.items():
            if name == "failing_pose":
                reply.failing_pose.CopyFrom(value)
            else:
                setattr(reply, name, value)
        return reply

    def _on_execute(self, request: Request):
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
            fault = self.monitor.robot_fault()
            if fault:
                return self._reject(request, fault_refusal(fault))
            start = self.monitor.fresh()
            if start is None:  # (the driver's states only: without its token there are none)
                age = self.monitor.age()
                when = "never received" if age is None else f"last one {age * 1e3:.0f} ms ago"
                return self._reject(
                    request,
                    f"robot state unknown: no fresh JointState on {ctx.keys.robot_state} ({when})",
                )
            untrusted = self.monitor.disagreeing()
            if untrusted:
                return self._reject(request, f"robot state not trusted: {untrusted}")
            try:
                record, learned = ctx.store.load_skill(skill, version)
            except NotFoundError as error:
                return self._reject(request, str(error))
            execution = Execution(next(self._ids), skill, record.version, speed)
            self._active = execution
            self.executions += 1
            ctx.skills_in_use.hold((skill, record.version))  # not deleted under the motion
        request.defer()
        threading.Thread(
            target=self._plan_and_start,
            args=(request, execution, record, learned.trajectory, start),
            name=f"executor-plan-{execution.id}",
            daemon=True,
        ).start()
        return None

    def _plan_and_start(
        self, request: Request, execution: Execution, record, trajectory, start
    ) -> None:
        """Planning thread: plan, then (unless refused or cancelled) show, announce, start."""
        result = self._plan(execution, trajectory, start)
        if isinstance(result, PlanFailure):
            self._refuse_plan(request, execution, result)
            return
        plan = result
        execution.planned_duration = plan.duration
        execution.approach_duration = plan.approach_duration
        if execution.cancelled:
            self._finish_without_motion(execution)
            request.reply(self._reject(request, f"stopped before motion: {execution.cancelled}"))
            return
        if self._preview is not None:
            self._show_execution(record, trajectory, plan, start.q)
        if self._recording is not None:
            self._recording.begin(
                execution.id,
                execution.skill,
                execution.version,
                {"planned_duration": plan.duration, "speed_scale": execution.speed_scale},
            )
        self._tell_planned(execution, plan)
        self._start_motion(request, execution, plan)

    def _plan(self, execution: Execution, trajectory, start):
        """The motion plan from ``start`` with the current calibration, or a PlanFailure."""
        ctx = self._ctx
        began = time.perf_counter()
        try:
            calibration, execution.calibration_version = current_calibration(
                ctx.store, self.calibration
            )
            result = plan_execution(
                trajectory,
                self.robot,
                calibration,
                self.limits,
                start.q,
                execution.speed_scale,
                ctx.config.robot.control_rate_hz,
                ctx.config.robot.process_lead_ms / 1e3,
            )
        except Exception as error:  # a planner bug: reject with the reason, keep serving
            log.exception("planning failed")
            result = PlanFailure(f"planning error: {type(error).__name__}: {error}")
        execution.planning_s = time.perf_counter() - began
        return result

    def _refuse_plan(self, request: Request, execution: Execution, failure: PlanFailure) -> None:
        self._finish_without_motion(execution)
        extra = {}
        if failure.waypoint is not None:
            extra["failing_waypoint"] = failure.waypoint
            extra["failing_pose"] = failure.pose
        request.reply(self._reject(request, failure.reason, **extra))

    def _tell_planned(self, execution: Execution, plan) -> None:
        """The ``execution.planned`` Event: durations, planning time, warnings."""
        robot = self._ctx.config.robot
        self._ctx.events.info(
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
            calibration_version=execution.calibration_version,
            process_switches=0
            if plan.stream.process is None
            else len(plan.stream.process.switch_times),
            process_lead_ms=robot.process_lead_ms,
        )

    def _start_motion(self, request: Request, execution: Execution, plan) -> None:
        """Hand the plan to the control process and answer the execute request."""
        try:
            self._send(StartMotion(execution.id, plan.stream))
        except (OSError, EOFError, ValueError) as error:
            self._finish_without_motion(execution)
            request.reply(self._reject(request, f"control loop unavailable: {error}"))
            return
        request.reply(
            pb.ExecuteReply(
                accepted=True,
                planned_duration=plan.duration,
                version=execution.version,
                calibration_version=execution.calibration_version,
            )
        )

    def _on_move(self, request: Request):
        """``robot/move``: a point-to-point joint move (:mod:`skillcell.robot.joint_move`), run
        by the control process like a skill's approach; answered once the motion has started."""
        from skillcell.robot.joint_move import plan_joint_move
        from skillcell.robot.plan import PlanError

        if not request.is_concrete:
            raise bad_request(f"{request.key}: a move needs the concrete key, no wildcards")
        message = request.message(pb.MoveRequest)
        fraction = message.speed_fraction or MOVE_FRACTION
        if message.robot and message.robot != self.robot.name:
            return self._reject(request, f"this cell drives robot {self.robot.name!r}")
        if not self._worker_ready.is_set():
            return self._reject(request, self._worker_error or "the control loop is not ready")
        with self._lock:
            if self._active is not None:
                return self._reject(request, f"another execution is running (#{self._active.id})")
            self.feedback.poll()
            fault = self.monitor.robot_fault()
            if fault:
                return self._reject(request, fault_refusal(fault))
            start = self.monitor.fresh()
            if start is None:
                return self._reject(request, "robot state unknown: no fresh JointState")
            untrusted = self.monitor.disagreeing()
            if untrusted:
                return self._reject(request, f"robot state not trusted: {untrusted}")
            rate = self._ctx.config.robot.control_rate_hz
            move = plan_joint_move(start.q, np.array(message.q), self.limits, fraction, rate)
            if isinstance(move, PlanError):
                return self._reject(request, f"{move.kind}: {move.reason}")
            execution = Execution(next(self._ids), MOVE_SKILL, 0, fraction)
            execution.planned_duration = move.duration
            execution.approach_duration = move.duration
            self._active = execution
            self.executions += 1
        try:
            self._send(StartMotion(execution.id, StreamSpec(move.reference, self.limits, fraction)))
        except (OSError, EOFError, ValueError) as error:
            self._finish_without_motion(execution)
            return self._reject(request, f"control loop unavailable: {error}")
        return pb.ExecuteReply(accepted=True, planned_duration=move.duration)

    def _show_execution(self, record, trajectory, plan, q_start: np.ndarray) -> None:
        """The execution's scene in the preview, before its first setpoint (planning thread).

        Loading the demos or computing the planned motion may fail like drawing them: each is
        reported as a preview failure (log and Event with the traceback), never silently.
        """
        preview = self._preview
        try:
            demos = [self._ctx.store.load_demonstration(i) for i in record.demo_ids]
            planned = planned_joint_motion(plan.stream, q_start)
        except Exception as error:  # optional: the execution goes on, the failure is told
            preview.failed("preparing the execution's scene", error)
            return
        preview.show_execution(record.task, demos, trajectory, planned)

    def _finish_without_motion(self, execution: Execution) -> None:
        with self._lock:
            execution.state = ExecutionState.ENDED
            execution.outcome = Outcome.REJECTED
            execution.ended_at = time.time()
            if self._active is execution:
                self._active = None
        self._record_end(execution)

    def _record_end(self, execution: Execution) -> None:
        """The skill version free to delete again; tell the recorder the outcome (it ignores
        executions it does not record)."""
        self._ctx.skills_in_use.release((execution.skill, execution.version))
        if self._recording is not None:
            self._recording.end(
                execution.id,
                {"outcome": str(execution.outcome), "reason": execution.reason,
                 "stats": execution.stats, "details": execution.details},
            )  # fmt: skip

    def _motion_command(
        self, request: Request, action: MotionAction, reply_type: type, reason: str = ""
    ) -> Any:
        with self._lock:
            active = self._active
            if active is not None and active.state == ExecutionState.PLANNING:
                if action == MotionAction.STOP:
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

    def _on_stop(self, request: Request):
        message = request.message(pb.StopRequest)
        if message.robot and message.robot != self.robot.name:
            return pb.StopReply(accepted=False, reason=f"this cell drives {self.robot.name!r}")
        return self._motion_command(
            request, MotionAction.STOP, pb.StopReply, message.reason or "stop requested"
        )

    def _on_pause(self, request: Request):
        request.message(pb.StopRequest)  # validates the payload when there is one
        return self._motion_command(request, MotionAction.PAUSE, pb.StopReply)

    def _on_resume(self, request: Request):
        request.message(pb.StopRequest)
        return self._motion_command(request, MotionAction.RESUME, pb.StopReply)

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
            active.outcome, active.reason = Outcome.FAILED, self._worker_error
            self._record_end(active)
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
        elif isinstance(message, FeedbackCounts):
            self._control_counts = message

    def _on_ack(self, ack: CommandAck) -> None:
        with self._lock:
            pending = self._pending.pop(ack.token, None)
        if pending is None:
            return
        request, action, execution = pending
        if action == MotionAction.STOP:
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

    # An update's kind → the handler that tells it (Events, CPU reservation); the bookkeeping
    # every update shares is in _on_update.
    _UPDATE_HANDLERS: ClassVar[dict[UpdateKind, str]] = {
        UpdateKind.STARTED: "_told_started",
        UpdateKind.PROGRESS: "_told_progress",
        UpdateKind.STOPPING: "_told_stopping",
        UpdateKind.PAUSED: "_told_paused_or_resumed",
        UpdateKind.RESUMED: "_told_paused_or_resumed",
        UpdateKind.ENDED: "_told_ended",
    }

    def _on_update(self, update: MotionUpdate) -> None:
        """One update of the control process: the execution's state, then its handler."""
        execution = self._execution(update.execution_id)
        if execution is None:
            return
        previous_phase = execution.state
        execution.state = update.phase
        execution.progress_time = update.time
        execution.stats = dict(update.stats)
        self._tell_missed_cycles(execution, update)
        if update.q:
            self._follow(update.q)
        handler = self._UPDATE_HANDLERS.get(update.kind)
        if handler is not None:
            getattr(self, handler)(execution, update, previous_phase)

    @staticmethod
    def _common(execution: Execution) -> dict[str, Any]:
        """The fields every execution Event carries."""
        return {"execution": execution.id, "skill": execution.skill}

    def _tell_missed_cycles(self, execution: Execution, update: MotionUpdate) -> None:
        missed = int(update.stats.get("missed_cycles", 0))
        if missed <= execution.reported_missed:
            return
        self._ctx.events.warning(
            SOURCE,
            "execution.missed_cycles",
            f"control loop missed {missed - execution.reported_missed} cycle(s) "
            f"(total {missed}, max lateness {update.stats.get('max_lateness_ms', 0):.2f} ms)",
            **self._common(execution),
            missed_cycles=missed,
        )
        execution.reported_missed = missed

    def _told_started(self, execution: Execution, update: MotionUpdate, _previous) -> None:
        self._ctx.cpu_reservation.hold(execution.id)  # learning moves off the reserved CPUs
        self._ctx.events.info(
            SOURCE,
            "execution.started",
            f"execution #{execution.id}: approach then skill {execution.skill!r}",
            **self._common(execution),
            planned_duration=f"{execution.planned_duration:.4f}",
        )

    def _told_progress(self, execution: Execution, update: MotionUpdate, previous) -> None:
        events, common = self._ctx.events, self._common(execution)
        if update.phase != previous:
            events.info(
                SOURCE,
                "execution.phase",
                f"execution #{execution.id}: {update.phase}",
                **common,
                phase=update.phase,
            )
        now = time.monotonic()
        if now - self._last_progress_event < self.PROGRESS_EVENT_INTERVAL_S:
            return
        self._last_progress_event = now
        planned = execution.planned_duration
        fraction = update.time / planned if planned > 0 else 0.0
        events.info(
            SOURCE,
            "execution.progress",
            f"execution #{execution.id}: {update.phase} {update.time:.1f} s / {planned:.1f} s",
            **common,
            phase=update.phase,
            time=f"{update.time:.3f}",
            fraction=f"{min(fraction, 1.0):.3f}",
        )

    def _told_stopping(self, execution: Execution, update: MotionUpdate, _previous) -> None:
        self._ctx.events.warning(
            SOURCE,
            "execution.stopping",
            f"execution #{execution.id}: jerk-limited stop: {update.reason}",
            **self._common(execution),
            reason=update.reason,
        )

    def _told_paused_or_resumed(
        self, execution: Execution, update: MotionUpdate, _previous
    ) -> None:
        self._ctx.events.info(
            SOURCE,
            f"execution.{update.kind}",
            f"execution #{execution.id} {update.kind}",
            **self._common(execution),
        )

    def _told_ended(self, execution: Execution, update: MotionUpdate, _previous) -> None:
        self._ctx.cpu_reservation.release(execution.id)
        execution.outcome = update.outcome
        execution.reason = update.reason
        execution.details = dict(update.details)
        execution.ended_at = time.time()
        self._tell_outcome(execution, update)
        with self._lock:
            if self._active is execution:
                self._active = None
            self._last = execution
        self._record_end(execution)

    def _tell_outcome(self, execution: Execution, update: MotionUpdate) -> None:
        """The outcome's Event: finished (info), stopped (warning) or failed (error)."""
        events = self._ctx.events
        details = {
            **self._common(execution),
            "outcome": update.outcome,
            "planned_duration": f"{execution.planned_duration:.4f}",
            "executed_duration": f"{update.time:.4f}",
            **update.details,
            **{k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in update.stats.items()},
        }
        text = f"execution #{execution.id} {update.outcome} after {update.time:.2f} s" + (
            f": {update.reason}" if update.reason else ""
        )
        if update.outcome == Outcome.FINISHED:
            events.info(SOURCE, "execution.finished", text, **details)
        elif update.outcome == Outcome.STOPPED:
            events.warning(SOURCE, "execution.stopped", text, reason=update.reason, **details)
        else:
            events.error(SOURCE, "execution.failed", text, reason=update.reason, **details)

    def _follow(self, q: tuple[float, ...]) -> None:
        if self._preview is None:
            return
        now = time.monotonic()
        if now - self._last_preview < self.PREVIEW_INTERVAL_S:
            return
        self._last_preview = now
        # The measured robot: the newest state of the trusted driver, read where the executor
        # already receives every state (no second subscription decoding each one).
        self.feedback.poll()
        latest = self.monitor.latest()
        measured = None if latest is None else latest.q
        self._preview.follow(np.asarray(q), measured)  # reports its own failures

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
        details["robot_driver"] = self.monitor.driver_id or ""
        details["robot_state_trust"] = self.monitor.disagreeing() or "ok"
        details["robot_fault"] = self.monitor.robot_fault() or "none"
        # The control process sees every state (the service decodes only the newest when
        # asked): its counts, and the foreign senders the service itself heard.
        control = self._control_counts
        counts = self.monitor.counts() if control is None else control.counts
        details["robot_state_counts"] = ", ".join(f"{k} {v}" for k, v in counts.items())
        if control is not None and control.last_error:
            details["robot_state_last_refused"] = cut(control.last_error, 200)
        foreign = self.monitor.foreign_ids
        if foreign:
            details["robot_state_foreign"] = ", ".join(
                f"{cut(k, 40)!r}: {v}" for k, v in list(foreign.items())
            )
        details["executions"] = str(self.executions)
        with self._lock:
            active, last = self._active, self._last
        details["state"] = (
            "idle" if active is None else f"#{active.id} {active.skill} {active.state}"
        )
        if last is not None:
            details["last_outcome"] = f"#{last.id} {last.skill} {last.outcome} {last.reason}"
        if self._preview is not None:
            details["preview"] = getattr(self._preview, "url", "")
        if self._recording is not None:
            self._recording.contribute_status(details)
