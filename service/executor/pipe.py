"""What crosses the pipe between the executor's two processes, and the states they share.

The service side sends :class:`StartMotion`, :class:`MotionCommand` and :class:`Shutdown`; the
control process answers :class:`WorkerReady` (or :class:`WorkerFailed`) once, then a
:class:`CommandAck` per command, :class:`MotionUpdate` s while a motion runs and
:class:`FeedbackCounts` now and then. Everything here
is small and picklable: the control process is spawned, not forked, and a :class:`StreamSpec`
carries what ``robot.otg.SetpointStream`` needs instead of the plan with its Pinocchio models.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from skillcell.service.node.config import ZenohSection


class ExecutionState(StrEnum):
    """Where an execution is: planned in the service, then phases of the control loop."""

    PLANNING = "planning"  # service side: IK and limits, before any setpoint
    APPROACH = "approach"  # to the path start
    SKILL = "skill"  # along the skill's reference
    STOPPING = "stopping"  # a jerk-limited stop
    PAUSED = "paused"  # held at rest on the path
    DONE = "done"  # the last setpoint, at rest
    ENDED = "ended"  # service side: the outcome is known


class Outcome(StrEnum):
    FINISHED = "finished"
    STOPPED = "stopped"
    FAILED = "failed"
    REJECTED = "rejected"  # service side: never reached the control loop


class MotionAction(StrEnum):
    STOP = "stop"
    PAUSE = "pause"
    RESUME = "resume"


class UpdateKind(StrEnum):
    STARTED = "started"
    PROGRESS = "progress"
    PAUSED = "paused"
    RESUMED = "resumed"
    STOPPING = "stopping"
    ENDED = "ended"


@dataclass(frozen=True, eq=False)
class ProcessSchedule:
    """The skill's process signal on the reference time line (what the control loop publishes
    on ``<prefix>/robot/io``), built by :func:`.planning.process_schedule`.

    Attributes
    ----------
    switch_times : array, shape (n_switches,)
        Reference times (s) of the switches, increasing.
    switch_on : array of bool, shape (n_switches,)
    level : array, shape (n_samples,)
        The level at each reference sample (the control rate); 0 where off.
    lead_s : float
        Each switch is published this much (real time) ahead of its point.
    """

    switch_times: Any  # numpy arrays; Any: no numpy import on this side of the pipe types
    switch_on: Any
    level: Any
    lead_s: float = 0.0


@dataclass(frozen=True, eq=False)
class StreamSpec:
    """What the control process needs to build ``robot.otg.SetpointStream`` (small, picklable:
    the MotionPlan itself holds Pinocchio models)."""

    reference: Any  # robot.otg.JointReference
    limits: Any  # robot.limits.JointLimits
    approach_fraction: float
    process: ProcessSchedule | None = None  # the skill's process signal, when it has one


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
    # Diagnosis: a folder where each motion's per-cycle trace is saved (SKILLCELL_CYCLE_TRACE).
    trace_dir: str = ""
    # The robot state's trust checks ([robot] driver_id ..., see feedback.FeedbackMonitor).
    driver_id: str = "sim"
    foreign_hold_s: float = 1.0
    max_state_jump_rad: float = 0.2
    start_confirm_samples: int = 5
    start_tolerance_rad: float = 0.05
    max_tracking_error_rad: float = 0.15


# ------------------------------------------------------------------------------ service → control


@dataclass(frozen=True)
class StartMotion:
    execution_id: int
    plan: StreamSpec


@dataclass(frozen=True)
class MotionCommand:
    """stop / pause / resume, answered by a CommandAck with the same token."""

    action: MotionAction
    token: int
    reason: str = ""


@dataclass(frozen=True)
class Shutdown:
    pass


# ------------------------------------------------------------------------------ control → service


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
class FeedbackCounts:
    """The control process's robot-state counts (received, refused by reason, foreign, lost)
    and the foreign senders' ids, sent about once a second while idle and after a motion."""

    counts: dict[str, int]
    foreign_ids: dict[str, int]
    last_error: str = ""


@dataclass(frozen=True)
class MotionUpdate:
    """Progress (``phase`` approach / skill / stopping / paused / done) or the final outcome."""

    execution_id: int
    kind: UpdateKind
    phase: ExecutionState
    time: float  # seconds of motion so far (setpoint time since start)
    q: tuple[float, ...]
    stats: dict[str, float | int]
    outcome: Outcome | None = None  # for ENDED
    reason: str = ""
    details: dict[str, str] = field(default_factory=dict)
