"""Store records as wire messages: demos, skill summaries, learn reports, trajectories.

The recorder replies with :func:`demo_message`, the learner with :func:`report_message`, the
library with all of them: the conversions sit below the three components, not in one of them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from google.protobuf import json_format

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.store import DemoRecord, SkillRecord

if TYPE_CHECKING:
    from skillcell.learning.skill import GeneralizedTrajectory

_STATE_ENUM = {
    "recording": pb.RECORDING,
    "complete": pb.COMPLETE,
    "incomplete": pb.INCOMPLETE,
    "discarded": pb.DISCARDED,
}


def demo_message(record: DemoRecord) -> pb.Demo:
    quality = pb.DemoQuality()
    json_format.ParseDict(record.quality, quality, ignore_unknown_fields=True)
    return pb.Demo(
        id=record.id,
        skill=record.skill,
        tool=record.tool,
        state=_STATE_ENUM[record.state],
        started=record.started,
        ended=record.ended,
        n_samples=record.n_samples,
        duration=record.duration,
        quality=quality,
        note=record.note,
    )


def summary_message(record: SkillRecord) -> pb.SkillSummary:
    return pb.SkillSummary(
        name=record.name,
        version=record.version,
        created=record.created,
        demo_ids=list(record.demo_ids),
        features=record.features,
        crf_mean=record.crf_mean,
        crf_std=record.crf_std,
        n_versions=record.n_versions,
        duration=record.duration,
        n_keypoints=record.n_keypoints,
    )


def report_message(record: SkillRecord) -> pb.LearnReport:
    report = record.report
    message = pb.LearnReport(
        skill=record.name,
        version=record.version,
        features=report.features,
        n_demos=report.n_demos,
        n_keypoints=report.n_keypoints,
        n_states=report.n_states,
        crf=pb.ClassificationRate(
            per_demo=list(report.crf.per_demo), mean=report.crf.mean, std=report.crf.std
        ),
        reference_demo=report.reference_demo,
        demo_ids=list(record.demo_ids),
        warnings=list(report.warnings),
        task=record.task,
        n_clusters=report.n_clusters,
        placed_keypoints=report.placed_keypoints,
        process_demos=report.process_demos,
        process_spread_mm=report.process_spread_mm,
    )
    for switch in report.process_switches:
        message.process_switches.add(
            on=switch.on,
            time=switch.time,
            path_mm=switch.path_mm,
            spread_mm=switch.spread_mm,
            n_demos=switch.n_demos,
        )
    # Report indices count the demos given (record.demo_ids, when the record has them all).
    ids = record.demo_ids
    used_ids = [ids[i] for i in report.learned_from if i < len(ids)]
    message.used_demo_ids.extend(used_ids)
    if report.reference_demo < len(used_ids):
        message.reference_demo_id = used_ids[report.reference_demo]
    for excluded in report.excluded_demos:
        message.excluded_demos.add(
            demo_id=ids[excluded.index] if excluded.index < len(ids) else 0,
            name=excluded.name,
            distance=excluded.distance,
            reason=excluded.reason,
        )
    if report.hmm is not None:
        message.hmm.CopyFrom(
            pb.ClassificationRate(
                per_demo=list(report.hmm.per_demo), mean=report.hmm.mean, std=report.hmm.std
            )
        )
    # Per-demo fields follow the demos learned from, not every demo given.
    for demo_id, times in zip(used_ids, report.keypoint_times, strict=False):
        message.keypoints.add(demo_id=demo_id, times=list(times))
    for step, seconds in report.seconds.items():
        message.seconds[step] = float(seconds)
    return message


def excluded_summary(report: pb.LearnReport) -> str:
    """The excluded demos for people: ``demo 5 (id 5): why; ...``."""
    return "; ".join(
        f"{e.name or 'demo'} (id {e.demo_id}): {e.reason}" for e in report.excluded_demos
    )


def trajectory_messages(trajectory: GeneralizedTrajectory) -> tuple[pb.Trajectory, pb.KeyPoints]:
    path = pb.Trajectory(
        times=trajectory.times.tolist(),
        positions=trajectory.positions.ravel().tolist(),
        orientations=[]
        if trajectory.orientations is None
        else trajectory.orientations.ravel().tolist(),
    )
    keypoints = pb.KeyPoints(
        times=trajectory.keypoint_times.tolist(),
        positions=trajectory.keypoint_positions.ravel().tolist(),
    )
    return path, keypoints


def process_summary(report: pb.LearnReport) -> str:
    """The learned process signal for people (empty without one)."""
    if not report.process_switches:
        return ""
    n_on = sum(1 for s in report.process_switches if s.on)
    return (
        f"process signal from {report.process_demos} demos: {n_on} strokes "
        f"({len(report.process_switches)} switches), spread across demos up to "
        f"{report.process_spread_mm:.1f} mm along the path"
    )
