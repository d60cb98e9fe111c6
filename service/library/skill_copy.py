"""Copying a skill version from one cell's library into another's, planned there first.

Key (see proto/keys.py and docs/deployment.md): ``<prefix>/skills/<name>/copy`` on the TARGET
cell, SkillCopyRequest → SkillCopyReply. The request carries the skill as the source answers
``skills/<name>?trajectory=true`` (summary, report, trajectory, key points) and its provenance
(source cell and version, the source's calibration);
:func:`skillcell.service.client.skill_copy.copy_between` is the client side that reads the
source and asks the target, over one session through the plant's router.

A skill's trajectory is in the workpiece frame: the tracker frame the demonstrations were
recorded in (``robot.calibration``: ``base_T_tcp = base_T_tracker · placement · tracker_T_tool ·
tool_T_tcp``). The copy keeps it as it is; the target plans it with *its* newest calibration
(``base_T_tracker``) and *its* configured placement, tool and TCP frames, from its robot's home
posture, with its own joint limits, and refuses it (naming the first unreachable sample, its time,
the key points around it and its pose in the target's base frame) when it cannot execute it. An
accepted copy is stored as a new version with its provenance
(:mod:`skillcell.service.storage.provenance`) in the same transaction.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import TYPE_CHECKING

import numpy as np

from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import InvalidNameError, check_name, check_skill_name
from skillcell.service.calibration.component import current_calibration
from skillcell.service.node.context import bad_request
from skillcell.service.node.events import cut
from skillcell.service.storage.provenance import ProvenanceTable, copied_from
from skillcell.service.storage.records import report_from_message, trajectory_from_messages

if TYPE_CHECKING:
    from skillcell.learning.skill import GeneralizedTrajectory
    from skillcell.service.executor.planning import PlanFailure
    from skillcell.service.node.context import Request, ServiceContext

log = logging.getLogger("skillcell")

SOURCE = "skill_copy"


def failing_segment(trajectory: GeneralizedTrajectory, time_s: float) -> str:
    """``key points i-j`` around ``time_s`` (``before key point 0`` / ``after key point n``)."""
    keypoints = np.asarray(trajectory.keypoint_times, dtype=float)
    if keypoints.size == 0:
        return "no key points"
    after = int(np.searchsorted(keypoints, time_s, side="right"))
    if after == 0:
        return "before key point 0"
    if after >= keypoints.size:
        return f"after key point {keypoints.size - 1}"
    return f"key points {after - 1}-{after}"


def refusal(trajectory: GeneralizedTrajectory, failure: PlanFailure) -> pb.SkillCopyReply:
    """The reply for a plan that failed, naming the unreachable part when there is one."""
    reply = pb.SkillCopyReply(accepted=False, reason=failure.reason)
    if failure.waypoint is None:
        return reply
    index = min(max(failure.waypoint, 0), len(trajectory.times) - 1)
    time_s = float(trajectory.times[index] - trajectory.times[0])
    segment = failing_segment(trajectory, float(trajectory.times[index]))
    reply.failing_waypoint = failure.waypoint
    reply.failing_time = time_s
    reply.failing_segment = segment
    where = f"sample {failure.waypoint} at {time_s:.2f} s ({segment})"
    if failure.pose is not None:
        reply.failing_pose.CopyFrom(failure.pose)
        p = failure.pose.position
        where += f", TCP target ({p.x:.3f}, {p.y:.3f}, {p.z:.3f}) m in this cell's base frame"
    reply.reason = f"cannot reach {where}: {failure.reason}"
    return reply


class SkillCopier:
    """Component: the ``skills/<name>/copy`` queryable of the target cell."""

    name = SOURCE

    def start(self, ctx: ServiceContext) -> None:
        from skillcell.robot.calibration import CellCalibration
        from skillcell.robot.model import RobotModel
        from skillcell.service.executor.planning import configured_limits

        self._ctx = ctx
        config = ctx.config
        self.robot = RobotModel.load(config.robot.name)
        self.calibration = CellCalibration.load(config.robot.calibration, config.robot.name)
        self.limits = configured_limits(self.robot, config.limits)
        self.table = ProvenanceTable(ctx.store)
        self._lock = threading.Lock()  # one copy planned at a time
        self.copies = 0
        ctx.declare_queryable(ctx.keys.copy_any, self._on_copy, source=SOURCE)

    def close(self) -> None:
        """Nothing to stop: planning threads answer or find the session closed."""

    def _on_copy(self, request: Request) -> None:
        name = self._ctx.keys.skill_of_key(request.key, "copy")
        if name is None or not request.is_concrete:
            raise bad_request("copy needs one concrete key <prefix>/skills/<name>/copy")
        try:  # the one validator every entry point that names a skill uses
            check_skill_name(name)
        except InvalidNameError as error:
            raise bad_request(cut(str(error), 200)) from error
        message = request.message(pb.SkillCopyRequest)
        provenance = message.provenance
        try:
            check_name("cell", provenance.source_cell)
        except ValueError as error:
            raise bad_request(f"provenance.source_cell: {error}") from error
        if provenance.source_cell == self._ctx.config.service.cell:
            raise bad_request(f"the skill is already in cell {provenance.source_cell}")
        try:
            trajectory = trajectory_from_messages(
                message.skill.trajectory, message.skill.keypoints, message.skill.report
            )
            report, demo_ids = report_from_message(message.skill.report)
        except ValueError as error:
            raise bad_request(f"skill {name}: {error}") from error
        request.defer()
        threading.Thread(
            target=self._plan_and_store,
            args=(request, name, message, trajectory, report, demo_ids),
            name=f"skill-copy-{name}",
            daemon=True,
        ).start()

    def _plan_and_store(
        self, request: Request, name, message, trajectory, report, demo_ids
    ) -> None:
        try:
            reply = self._copy(name, message, trajectory, report, demo_ids)
        except Exception as error:  # a bug: answer with the reason, keep serving
            log.exception("skill copy failed")
            self._ctx.events.error(
                SOURCE, "skill.copy_failed", f"copy of {name} failed: {error}", skill=name
            )
            request.error(
                pb.ErrorReply.INTERNAL, f"internal error: {type(error).__name__}: {error}"
            )
            return
        request.reply(reply)

    def _copy(self, name, message, trajectory, report, demo_ids) -> pb.SkillCopyReply:
        from skillcell.learning.skill import Skill
        from skillcell.service.executor.planning import PlanFailure, plan_execution

        ctx = self._ctx
        provenance = pb.SkillProvenance()
        provenance.CopyFrom(message.provenance)
        provenance.copied = time.time()
        origin = copied_from(provenance)
        with self._lock:
            calibration, calibration_version = current_calibration(ctx.store, self.calibration)
            plan = plan_execution(
                trajectory,
                self.robot,
                calibration,
                self.limits,
                self.robot.home,
                ctx.config.robot.speed_scale,
                ctx.config.robot.control_rate_hz,
            )
            if isinstance(plan, PlanFailure):
                reply = refusal(trajectory, plan)
                reply.calibration_version = calibration_version
                ctx.events.warning(
                    SOURCE,
                    "skill.copy_refused",
                    f"copy of {name} from {origin} refused: {reply.reason}",
                    skill=name,
                    source_cell=provenance.source_cell,
                )
                return reply
            reply = pb.SkillCopyReply(
                accepted=True,
                calibration_version=calibration_version,
                planned_duration=plan.duration,
            )
            if message.dry_run:
                return reply
            reply.version = ctx.store.store_skill(
                name,
                Skill(trajectory, report),
                demo_ids=demo_ids,
                task=message.skill.report.task,
                also=lambda con, version: ProvenanceTable.insert(con, name, version, provenance),
            )
        self.copies += 1
        ctx.events.info(
            SOURCE,
            "skill.copied",
            f"skill {name} v{reply.version} copied from {origin} (planned {plan.duration:.2f} s "
            f"with calibration {calibration_version or 'configured'})",
            skill=name,
            version=reply.version,
            source_cell=provenance.source_cell,
            source_version=provenance.source_version,
        )
        return reply

    def contribute_status(self, status: pb.ServiceStatus) -> None:
        component = status.components.add(name=self.name)
        component.details["copies"] = str(self.copies)
