"""The executor's control process: the real-time side (what runs SCHED_FIFO).

Spawned once when the service starts (:func:`control_process_main`), it owns its own Zenoh
session, the declared setpoint publisher (congestion control BLOCK, express, REAL_TIME priority)
and a polled robot-state subscriber, and runs ``robot.otg.SetpointStream`` on a
:class:`~skillcell.service.runtime.paced_loop.PacedLoop`, one setpoint per cycle, as ros2_control's
node runs read / update / write on its real-time thread. It talks to the service side
(:mod:`.component`) over a pipe only: commands in, progress and outcomes out (:mod:`.pipe`).

Real-time rules, and where each piece stands:

- **Set-up, not real-time** (before the loop): :func:`control_process_main` (scheduling class,
  numba warm-up, session, ``gc.freeze``), :class:`ControlWorker` construction, :class:`MotionRun`
  construction (the ruckig stream and the stop planner are built there), the idle wait between
  motions.
- **Real-time, never blocks** (inside a cycle, see ``ControlWorker.run_motion``):
  :class:`MotionCycle` (``read`` / ``update`` / ``write``, after its construction),
  :meth:`MotionRun.update`, :meth:`MotionRun.stop` / ``pause`` / ``resume``, the process
  command (:meth:`.process_io.ProcessOutput.update`: ``<prefix>/robot/io``, off first on a stop
  or a pause),
  :meth:`ControlWorker.handle_command`, :meth:`ControlWorker.send`. The robot state is read from a
  one-slot ring channel (``poll``, no Zenoh callback takes the GIL mid-cycle), commands with a
  non-blocking ``conn.poll()``, the garbage collector runs between cycles only, and the pipe
  messages sent from a cycle are small (a progress update every 50 ms). Planning, learning,
  SQLite and queries never run in this process.

Its session is a Zenoh client of the service (``zenoh_config.worker_config``): the service
routes every setpoint to the driver and every robot state back, and its access control sees them.
"""

from __future__ import annotations

import logging
import math
import multiprocessing.connection
import signal
import threading
import time
from typing import Any

import numpy as np

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import Keys
from skillcell.service.executor.feedback import (
    FeedbackMonitor,
    JointFeedback,
    RobotFeedback,
    decode_joint_state,
    watch_driver,
)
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
from skillcell.service.executor.process_io import ProcessOutput

log = logging.getLogger("skillcell")

# ``robot.otg.Phase`` (a StrEnum: its members hash as their values) as the execution's state; a
# table, as this runs every cycle, and no import of robot.otg in the service process.
STATE_OF_PHASE = {
    state.value: state
    for state in (
        ExecutionState.APPROACH,
        ExecutionState.SKILL,
        ExecutionState.STOPPING,
        ExecutionState.DONE,
    )
}


def control_process_main(settings: ControlSettings, conn: multiprocessing.connection.Connection):
    """Entry point of the spawned control process."""
    import gc

    from skillcell.service.runtime.lifetime import exit_with_parent

    # Until the worker serves (it then sees the service's end on its pipe and stops the robot
    # itself), a SIGKILLed service must not leave this process behind: the imports, numba's
    # warm-up and a Zenoh connect timeout take many seconds on a loaded machine.
    serving = threading.Event()
    exit_with_parent(multiprocessing.parent_process().pid, until=serving)  # type: ignore[union-attr]

    import zenoh

    from skillcell.robot.otg import warm_up
    from skillcell.service.node.zenoh_config import worker_config
    from skillcell.service.runtime.scheduling import enter_realtime

    # numba kernels loaded now, not in the first cycles of a motion, and before the real-time
    # class: ~0.2-0.3 s of CPU at SCHED_FIFO would hold off every other real-time loop of the
    # machine (sim-robot, a driver, another cell's control loop) on its CPU meanwhile.
    warm_up()
    # Before the session opens, so its I/O threads (they send the setpoints) inherit the class.
    scheduler = enter_realtime(settings.realtime_priority).label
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
    ``phase`` is an :class:`ExecutionState` (approach / skill / stopping / paused / done);
    ``done`` once at rest for good, with ``outcome`` finished / stopped / failed.

    Construction is set-up (not real-time: it builds the ruckig stream and the stop planner);
    :meth:`update`, :meth:`stop`, :meth:`pause`, :meth:`resume` and :meth:`fail` are real-time:
    called inside a cycle, they never block and allocate only the setpoint's arrays.
    """

    def __init__(
        self, execution_id: int, spec: StreamSpec, start: JointFeedback, settings: ControlSettings
    ) -> None:
        from skillcell.robot.otg import SetpointStream
        from skillcell.robot.stop import StopPlanner
        from skillcell.service.runtime.paced_loop import PacedLoop, new_trace

        self.execution_id = execution_id
        self.limits = spec.limits
        self._stop = StopPlanner(spec.limits)  # set up here, not in the cycle that stops
        trace = None
        if settings.trace_dir:  # diagnosis: every cycle's timing, saved when the motion ends
            seconds = spec.reference.duration + 60.0  # approach, stops and pauses
            trace = new_trace(int(seconds * settings.rate_hz))
        self.loop = PacedLoop(
            settings.rate_hz,
            spin_s=settings.spin_s,
            collect_every=max(1, round(settings.collect_interval_s * settings.rate_hz)),
            trace=trace,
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
        self.outcome: Outcome | None = None
        self.reason = ""
        self.max_tracking_error = 0.0
        self.phase = ExecutionState.APPROACH
        self.reference_time = 0.0
        self._stop_reason = ""
        self.put_trace: np.ndarray | None = None  # diagnosis only (trace_dir)

    @property
    def stopping(self) -> bool:
        return self.phase == ExecutionState.STOPPING or self.done

    def update(self) -> None:
        setpoint = self.stream.update()
        self.q, self.qd, self.qdd = setpoint.q, setpoint.qd, setpoint.qdd
        self.elapsed = setpoint.time
        self.progress = setpoint.progress
        self.reference_time = setpoint.reference_time
        self.phase = (
            ExecutionState.PAUSED
            if setpoint.paused and setpoint.at_rest
            else STATE_OF_PHASE[setpoint.phase]
        )
        if setpoint.done and not self.done:
            error = setpoint.error
            if error:
                self._end(Outcome.FAILED, error)
            elif self._stop_reason:
                self._end(Outcome.STOPPED, self._stop_reason)
            else:
                self._end(Outcome.FINISHED)

    def stop(self, reason: str) -> float:
        """Begin a jerk-limited stop; returns the time to standstill."""
        if self.done:
            return 0.0
        duration = self._stop.duration(self.q, self.qd, self.qdd)
        if not self._stop_reason:
            self._stop_reason = reason
        self.stream.request_stop(reason)
        self.phase = ExecutionState.STOPPING
        return duration

    def process_off_reason(self) -> str:
        """Why the process must be off now whatever the schedule says (real-time): a stop or
        a pause under way; empty otherwise."""
        if self._stop_reason:
            return self._stop_reason
        if self.done and self.outcome == Outcome.FAILED:
            return self.reason or "failed"
        if self.stream.paused:
            return "paused"
        return ""

    def pause(self) -> tuple[bool, str]:
        ack = self.stream.pause()
        return ack.accepted, ack.reason

    def resume(self) -> tuple[bool, str]:
        ack = self.stream.resume()
        return ack.accepted, ack.reason

    def fail(self, reason: str) -> None:
        self._end(Outcome.FAILED, reason)

    def _end(self, outcome: Outcome, reason: str = "") -> None:
        self.done = True
        self.outcome = outcome
        self.reason = reason

    def details(self) -> dict[str, str]:
        return {
            "max_tracking_error_rad": f"{self.max_tracking_error:.6f}",
            "skill_progress": f"{self.progress:.4f}",
            "skill_samples": str(self.n_samples),
        }


def tracking_error(recent_q: np.ndarray, n_recent: int, measured: np.ndarray) -> tuple[int, float]:
    """The worst joint and its error between ``measured`` and the nearest recent setpoint.

    Parameters
    ----------
    recent_q : array, shape (window, n_joints)
        A ring of the last setpoints sent (``n_recent % window`` is the next slot).
    n_recent : int
        Setpoints written into the ring so far (>= 1); only the first ``n_recent`` rows are
        valid while it fills.
    measured : array, shape (n_joints,)
        The robot's measured joint positions.

    Returns
    -------
    joint : int
        The joint of the largest difference to the nearest setpoint ("nearest": the one whose
        largest joint difference is smallest, one instant of the command, not a mix).
    error : float
        That difference, rad.
    """
    sent = recent_q[: min(n_recent, recent_q.shape[0])]
    differences = np.abs(sent - measured)
    nearest = differences[int(np.argmin(differences.max(axis=1)))]
    joint = int(np.argmax(nearest))
    return joint, float(nearest[joint])


class MotionCycle:
    """One motion's control cycle, shaped like a ros2_control controller: :meth:`read` the
    robot state and the commands, :meth:`update` the setpoint stream, :meth:`write` the
    setpoint; calling the object runs the three (what ``PacedLoop.run`` calls each cycle).

    Construction is set-up (not real-time: it allocates the trace buffer). :meth:`read`,
    :meth:`update`, :meth:`write` and ``__call__`` are real-time: they never block, and the
    state they keep between cycles (the last state seen, the last setpoint sent) is rebound,
    never grown.
    """

    def __init__(self, worker: ControlWorker, run: MotionRun, process: ProcessOutput) -> None:
        self.worker = worker
        self.run = run
        self.process = process
        self.settings = worker.settings
        self.period = run.loop.period_s
        self.base_time = worker.clock_time  # setpoint time continues across motions
        self.progress_every = max(
            1, round(self.settings.progress_interval_s * self.settings.rate_hz)
        )
        self.put_trace = None if run.loop.trace is None else np.zeros(run.loop.trace.shape[0])
        run.put_trace = self.put_trace
        self.last_seen = worker.monitor.latest()
        # The setpoints sent within the stale-feedback bound: a state may answer any of them
        # (a ring, preallocated: the cycle never allocates it again).
        window = max(2, math.ceil(self.settings.stale_feedback_s * self.settings.rate_hz) + 1)
        self.recent_q = np.empty((window, run.q.shape[0]))
        self.recent_q[0] = run.q
        self.n_recent = 1
        self.started_at = time.perf_counter()  # foreign states from now on stop the motion
        self.tracking_bound = self.settings.max_tracking_error_rad

    def __call__(self, index: int) -> bool:
        """One cycle (real-time): read, update, write; False once the motion is done."""
        self.read()
        self.update(index)
        self.write(index)
        return not self.run.done

    def read(self) -> None:
        """The robot state (tracking error, staleness) and the service's commands."""
        worker, run, monitor = self.worker, self.run, self.worker.monitor
        worker.feedback.poll()
        latest = monitor.latest()
        if latest is not self.last_seen and latest is not None:
            self.last_seen = latest
            if latest.fault and not run.stopping:
                self.stop(f"the robot stopped itself: {latest.fault}")
            self.track(latest.q)
        if not run.stopping:
            self.check_trust()
        now = time.perf_counter()
        if not run.stopping and monitor.is_stale(now):
            age = monitor.age(now)
            reason = (
                f"robot feedback stale ({age * 1e3:.0f} ms > "
                f"{self.settings.stale_feedback_s * 1e3:.0f} ms)"
            )
            self.stop(reason)
        conn = worker.conn
        try:
            while not worker.service_gone and conn.poll():
                worker.handle_command(run, conn.recv())
        except (EOFError, OSError):  # the service died: stop, nobody to obey any more
            worker.service_gone = True
            worker.shutdown_requested = True

    def track(self, measured: np.ndarray) -> None:
        """The tracking error: measured vs the nearest of the setpoints sent within the
        stale-feedback bound (:func:`tracking_error`), so that a round trip (setpoint out,
        state back) up to that long is taken for latency, not for an error of the robot;
        above ``max_tracking_error_rad`` on any joint, a jerk-limited stop. A robot that
        stops following falls behind every recent setpoint within that bound."""
        run = self.run
        joint, worst = tracking_error(self.recent_q, self.n_recent, measured)
        if worst > run.max_tracking_error:
            run.max_tracking_error = worst
        if worst > self.tracking_bound and not run.stopping:
            self.stop(
                f"tracking error {worst:.4f} rad on joint {self.settings.joint_names[joint]} "
                f"above {self.tracking_bound:g} rad"
            )

    def check_trust(self) -> None:
        """Another publisher heard on the robot's keys since the motion began: a jerk-limited
        stop."""
        monitor = self.worker.monitor
        foreign_at = monitor.last_foreign_at
        if foreign_at is not None and foreign_at >= self.started_at:
            self.stop(f"robot state not trusted: {monitor.disagreeing() or monitor.last_error}")
        # A driver whose token went has its states refused: the stale watchdog stops then.

    def stop(self, reason: str) -> None:
        self.run.stop(reason)
        self.worker.send_update(self.run, UpdateKind.STOPPING, reason=reason)

    def update(self, index: int) -> None:
        """The next setpoint, and the process command of the same cycle."""
        worker, run, process = self.worker, self.run, self.process
        if worker.shutdown_requested and not run.stopping:
            run.stop("the service is shutting down")
        run.update()
        if process.schedule is not None:  # the process first: "off" goes before the stop
            process.update(
                in_skill=run.phase == ExecutionState.SKILL,
                off_reason=run.process_off_reason(),
                tau=run.reference_time,
                sigma=run.stream.time_scale,
                sequence=worker.sequence,
                time_s=self.base_time + index * self.period,
            )

    def write(self, index: int) -> None:
        """Publish the setpoint; a progress update every ``progress_interval_s``."""
        worker, run = self.worker, self.run
        message = worker.message
        message.sequence = worker.sequence
        message.time = self.base_time + index * self.period
        message.q[:] = run.q.tolist()
        message.qd[:] = run.qd.tolist()
        message.qdd[:] = run.qdd.tolist()
        put_trace = self.put_trace
        if put_trace is None:
            worker.publisher.put(message.SerializeToString())
        else:  # diagnosis: how long the put (congestion control BLOCK) takes
            began = time.perf_counter()
            worker.publisher.put(message.SerializeToString())
            if index < put_trace.shape[0]:
                put_trace[index] = time.perf_counter() - began
        self.recent_q[self.n_recent % self.recent_q.shape[0]] = run.q
        self.n_recent += 1
        worker.sequence += 1
        if index % self.progress_every == 0:
            worker.send_update(run, UpdateKind.PROGRESS)


class ControlWorker:
    """The control process: idle until a StartMotion, then one paced loop per motion.

    Not real-time: construction, :meth:`serve` (the idle wait between motions),
    :meth:`fresh_start_state`, the set-up at the top of :meth:`run_motion` and
    :meth:`finish_motion` after the loop. Real-time: the :class:`MotionCycle` that
    :meth:`run_motion` runs, :meth:`handle_command` and :meth:`send_update` / :meth:`send`,
    which it calls. A send puts a small message into the pipe that the service's
    reader thread drains all the time; it would block only if that reader stalled with the pipe
    buffer full (64 KiB on Linux: seconds of progress updates).
    """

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
            settings.stale_feedback_s,
            n_joints=len(settings.joint_names),
            driver_id=settings.driver_id,
            joint_names=tuple(settings.joint_names),
            max_jump_rad=settings.max_state_jump_rad,
            foreign_hold_s=settings.foreign_hold_s,
        )
        self.feedback = RobotFeedback(
            session, keys.robot_state, self.monitor, decode_joint_state, polled=True
        )
        self.driver_watch = watch_driver(
            session, keys.alive_driver(settings.driver_id), self.monitor
        )
        self.reference_q: np.ndarray | None = None  # the last setpoint commanded, at rest
        # The tool's process command (spray gun, valve), from the same cycle as the setpoints.
        self.io_publisher = session.declare_publisher(
            keys.robot_io,
            encoding=codec.encoding_for(pb.ProcessCommand),
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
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
        """Undeclare the subscriber and the publisher; a failure of one is logged with its
        traceback and the other is still undeclared (the session closes after this anyway)."""
        import zenoh

        for what, undeclare in (
            ("the driver's liveliness subscriber", self.driver_watch.undeclare),
            ("the robot-state subscriber", self.feedback.close),
            ("the setpoint publisher", self.publisher.undeclare),
            ("the process publisher", self.io_publisher.undeclare),
        ):
            try:
                undeclare()
            except zenoh.ZError:
                log.exception("control process: undeclaring %s failed", what)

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

    COUNTS_INTERVAL_S = 1.0

    def send_counts(self) -> None:
        """The robot-state counts to the service (not real-time: idle or after a motion)."""
        monitor = self.monitor
        self.send(FeedbackCounts(monitor.counts(), dict(monitor.foreign_ids), monitor.last_error))
        self.counts_sent_at = time.monotonic()

    def serve(self) -> None:
        conn = self.conn
        self.counts_sent_at = 0.0
        while True:
            if time.monotonic() - self.counts_sent_at > self.COUNTS_INTERVAL_S:
                self.send_counts()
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
                accepted = command.action == MotionAction.STOP
                self.send(CommandAck(command.token, accepted, "" if accepted else "no motion"))

    def fresh_start_state(self) -> tuple[JointFeedback | None, str]:
        """The state a motion starts from, or None and why (set-up, not real-time).

        A state of the driver that arrived after now and ends a run of
        ``start_confirm_samples`` consecutive states of it (none refused or lost in between),
        while nobody else speaks on the robot's keys, within ``start_tolerance_rad`` of the
        last state commanded or seen at rest. A robot never commanded nor seen at rest (moved
        by another commander since this process started) does not start.
        """
        settings, monitor = self.settings, self.monitor
        self.feedback.poll()
        reference = monitor.rest_q if monitor.rest_q is not None else self.reference_q
        before = time.perf_counter()
        # The driver may run slower than the control loop: 100 Hz at least.
        deadline = before + settings.stale_feedback_s + settings.start_confirm_samples * 0.01
        confirmed = False
        while True:  # the deadline is checked after a poll: a process descheduled past it
            # (a loaded 2-core PC) still looks at the states that arrived meanwhile
            now = time.perf_counter()
            self.feedback.poll()
            untrusted = monitor.disagreeing()
            if untrusted:
                return None, f"robot state not trusted: {untrusted}"
            latest = monitor.latest()
            confirmed = (
                latest is not None
                and latest.received_at >= before
                and monitor.streak >= settings.start_confirm_samples
            )
            if reference is None:  # nothing commanded yet: wait to see the robot at rest
                reference = monitor.rest_q
            if confirmed and reference is not None:
                return latest, self._start_distance_problem(latest, reference)
            if now >= deadline:
                break
            time.sleep(0.0005)
        if confirmed:
            return None, (
                "robot not seen at rest since the control process started (moving under "
                f"another commander?): still for {monitor.REST_HOLD_S * 1e3:.0f} ms needed"
            )
        refused = f"; last refused: {monitor.last_error}" if monitor.last_error else ""
        return None, (
            f"robot state not confirmed: {monitor.streak} consecutive state(s) of driver "
            f"{settings.driver_id!r} within {(deadline - before) * 1e3:.0f} ms, "
            f"{settings.start_confirm_samples} needed{refused}"
        )

    def _start_distance_problem(self, start: JointFeedback, reference: np.ndarray | None) -> str:
        """Why ``start`` is too far from the last state commanded or seen at rest ('' if not)."""
        if reference is None:
            return ""
        difference = np.abs(start.q - reference)
        joint = int(np.argmax(difference))
        if difference[joint] <= self.settings.start_tolerance_rad:
            return ""
        return (
            f"robot state {difference[joint]:.3f} rad from the last state commanded or seen at "
            f"rest on joint {self.settings.joint_names[joint]} (at most "
            f"{self.settings.start_tolerance_rad:g} rad)"
        )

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
                command.execution_id, UpdateKind.ENDED, ExecutionState.APPROACH, 0.0, (), {},
                outcome=Outcome.FAILED, reason=reason,
            )
        )  # fmt: skip

    def run_motion(self, command: StartMotion) -> None:
        """One motion: set up (not real-time), then the paced loop until the motion is done."""
        settings = self.settings
        start, problem = self.fresh_start_state()
        if start is None or problem:
            self.send_failed_start(command, problem)
            return
        try:
            run = MotionRun(command.execution_id, command.plan, start, settings)
        except ValueError as error:
            self.send_failed_start(command, str(error))
            return
        self.send_update(run, UpdateKind.STARTED)
        process = ProcessOutput(command.plan.process, self.io_publisher, settings.rate_hz)
        cycle = MotionCycle(self, run, process)
        try:
            run.loop.run(cycle)
        except Exception as error:  # a bug must not leave the robot without an outcome
            log.exception("control loop failed")
            run.fail(f"control loop error: {type(error).__name__}: {error}")
        self.finish_motion(run, process, cycle.base_time)

    def finish_motion(self, run: MotionRun, process: ProcessOutput, base_time: float) -> None:
        """After the loop (not real-time): the process off, the clock on, the outcome out."""
        period = run.loop.period_s
        if process.on:  # whatever ended the motion, the process ends off
            try:
                process.update(
                    in_skill=False,
                    off_reason=run.process_off_reason() or "motion ended",
                    tau=run.reference_time,
                    sigma=0.0,
                    sequence=self.sequence,
                    time_s=base_time + run.loop.stats.cycles * period,
                )
            except Exception:  # the outcome must still reach the service
                log.exception("control process: the final process off was not published")
        self.clock_time = base_time + (run.loop.stats.cycles + 1) * period
        self.reference_q = run.q
        self.monitor.rest_q = None  # rest states seen from now on replace the commanded one
        if run.loop.trace is not None:
            self.save_trace(run)
        self.send_update(
            run, UpdateKind.ENDED, outcome=run.outcome, reason=run.reason, details=run.details()
        )
        self.send_counts()

    def save_trace(self, run: MotionRun) -> None:
        """The motion's cycle trace as ``<trace_dir>/cycles-<pid>-<execution>.npy`` (diagnosis;
        after the loop, not real-time)."""
        import os
        from pathlib import Path

        path = Path(self.settings.trace_dir) / f"cycles-{os.getpid()}-{run.execution_id}.npy"
        try:
            cycles = run.loop.stats.cycles
            trace = run.loop.trace[:cycles]
            np.save(path, np.column_stack([trace, run.put_trace[:cycles]]))
        except OSError:
            log.exception("control process: the cycle trace was not saved to %s", path)

    def handle_command(self, run: MotionRun, command: Any) -> None:
        """A command that arrived during a motion (real-time: called from the cycle)."""
        if isinstance(command, MotionCommand):
            if command.action == MotionAction.STOP:
                duration = run.stop(command.reason or "stop requested")
                self.send(CommandAck(command.token, True, stop_duration=duration))
                self.send_update(run, UpdateKind.STOPPING, reason=run.reason)
            elif command.action == MotionAction.PAUSE:
                ok, reason = run.pause()
                self.send(CommandAck(command.token, ok, reason))
                if ok:
                    self.send_update(run, UpdateKind.PAUSED)
            elif command.action == MotionAction.RESUME:
                ok, reason = run.resume()
                self.send(CommandAck(command.token, ok, reason))
                if ok:
                    self.send_update(run, UpdateKind.RESUMED)
        elif isinstance(command, StartMotion):
            self.send(
                MotionUpdate(
                    command.execution_id,
                    UpdateKind.ENDED,
                    ExecutionState.APPROACH,
                    0.0,
                    (),
                    {},
                    outcome=Outcome.FAILED,
                    reason="another execution is running",
                )
            )
        elif isinstance(command, Shutdown):
            self.shutdown_requested = True
            run.stop("the service is shutting down")
