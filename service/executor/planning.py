"""Planning glue of the executor's service side: a stored skill to what the control process runs.

:func:`plan_execution` calls ``robot.plan.plan_motion`` (IK of the whole path, limits and
continuity verified, the approach) in the service's planning thread and keeps what crosses the
pipe (:class:`~.pipe.StreamSpec`), or says why the skill cannot run (:class:`PlanFailure`,
with the unreachable pose as a wire message). Not real-time; never runs in the control process.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.executor.pipe import ProcessSchedule, StreamSpec

if TYPE_CHECKING:
    from skillcell.learning.skill import GeneralizedTrajectory, ProcessProfile
    from skillcell.robot.calibration import CellCalibration
    from skillcell.robot.limits import JointLimits
    from skillcell.robot.model import RobotModel
    from skillcell.service.node.config import LimitsSection


@dataclass(frozen=True)
class PlanFailure:
    """Why a skill cannot be executed (and where, for an unreachable waypoint)."""

    reason: str
    waypoint: int | None = None
    pose: pb.Pose | None = None


@dataclass(frozen=True, eq=False)
class PlannedExecution:
    stream: StreamSpec
    duration: float  # approach + skill
    approach_duration: float
    n_waypoints: int
    summary: dict[str, Any]


def configured_limits(robot: RobotModel, section: LimitsSection) -> JointLimits:
    """The robot's joint limits derated by the ``[limits]`` section: what setpoints may use."""
    from skillcell.robot.limits import JointLimits

    return JointLimits.for_robot(robot).derated(
        velocity_scale=section.velocity_scale,
        acceleration_scale=section.acceleration_scale,
        max_acceleration=section.max_acceleration,
        max_jerk=section.max_jerk,
        position_margin=section.position_margin_rad,
    )


def plan_execution(
    trajectory: GeneralizedTrajectory,
    robot: RobotModel,
    calibration: CellCalibration,
    limits: JointLimits,
    q_start: np.ndarray,
    speed_scale: float,
    rate_hz: float,
    process_lead_s: float = 0.0,
) -> PlannedExecution | PlanFailure:
    """``robot.plan.plan_motion`` from ``q_start``: PlannedExecution or PlanFailure; with the
    trajectory's process signal on the reference time line (:func:`process_schedule`)."""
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
    schedule = None
    if trajectory.process is not None:
        schedule = process_schedule(
            trajectory.process,
            trajectory.times,
            plan.waypoint_times,
            plan.timing.waypoint_times,
            plan.reference.q.shape[0],
            rate_hz,
            process_lead_s,
        )
    return PlannedExecution(
        stream=StreamSpec(plan.reference, plan.limits, plan.approach_fraction, schedule),
        duration=plan.duration,
        approach_duration=plan.approach_duration,
        n_waypoints=int(plan.joint_path.q.shape[0]),
        summary=plan.summary(),
    )


def planned_joint_motion(
    spec: StreamSpec, q_start: np.ndarray, max_approach_s: float = 60.0
) -> np.ndarray:
    """The joints the control process will command, approach then skill (for the preview).

    The approach is the one ``robot.otg.SetpointStream`` generates online from ``q_start``
    (run here until it reaches the skill, at most ``max_approach_s``); the skill is the
    reference itself. Returns an array of shape (n_samples, n_joints) at the control rate.
    """
    from skillcell.robot.otg import Phase, SetpointStream

    stream = SetpointStream(
        spec.reference, spec.limits, np.asarray(q_start, dtype=float), None,
        spec.approach_fraction,
    )  # fmt: skip
    approach = [np.asarray(q_start, dtype=float)]
    for _ in range(int(max_approach_s * spec.reference.rate_hz)):
        setpoint = stream.update()
        if setpoint.phase != Phase.APPROACH or setpoint.done:
            break
        approach.append(setpoint.q)
    return np.concatenate([np.array(approach), spec.reference.q])


def process_schedule(
    process: ProcessProfile,
    trajectory_times: np.ndarray,
    waypoint_times: np.ndarray,
    reference_waypoint_times: np.ndarray,
    n_samples: int,
    rate_hz: float,
    lead_s: float,
) -> ProcessSchedule:
    """The learned process signal moved from the trajectory's time line onto the reference's.

    The time parametrization maps each IK waypoint's trajectory time (``waypoint_times``) to
    the real time it is reached (``reference_waypoint_times``), slowdowns included; the switch
    times follow that map, and the level is sampled at each of the ``n_samples`` reference
    samples (``rate_hz``).
    """
    switch = np.interp(process.switch_times, waypoint_times, reference_waypoint_times)
    reference_t = np.arange(n_samples) / rate_hz
    at = np.interp(reference_t, reference_waypoint_times, waypoint_times)
    # The level of the trajectory sample at or before (held, not interpolated: across a switch
    # an interpolated level would publish a half level for a cycle).
    sample = np.clip(np.searchsorted(trajectory_times, at, side="right") - 1, 0, None)
    level = np.asarray(process.level)[np.minimum(sample, len(process.level) - 1)]
    on = process.on_at(at)
    return ProcessSchedule(
        switch_times=switch,
        switch_on=np.asarray(process.switch_on, dtype=bool),
        level=np.where(on, level, 0.0),
        lead_s=float(lead_s),
    )
