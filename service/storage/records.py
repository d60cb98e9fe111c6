"""Store records as wire messages: demos, skill summaries, learn reports, trajectories.

The recorder replies with :func:`demo_message`, the learner with :func:`report_message`, the
library with all of them: the conversions sit below the three components, not in one of them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from google.protobuf import json_format

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.storage.provenance import ProvenanceTable, copied_from
from skillcell.service.storage.store import DemoRecord, SkillRecord, Store

if TYPE_CHECKING:
    from skillcell.learning.skill import GeneralizedTrajectory, LearnReport, ProcessProfile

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
        process_level=[] if trajectory.process is None else trajectory.process.level.tolist(),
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


def report_from_message(message: pb.LearnReport) -> tuple[LearnReport, list[int]]:
    """A wire report back as the learning report and the demo ids it indexes (for a skill
    copied from another cell; the inverse of :func:`report_message`)."""
    from skillcell.learning.skill import ExcludedDemo, FeatureSetScore, LearnReport, ProcessSwitch

    demo_ids = [int(i) for i in message.demo_ids]
    position = {demo_id: i for i, demo_id in enumerate(demo_ids)}
    used = tuple(position[i] for i in message.used_demo_ids if i in position)
    report = LearnReport(
        features=message.features,
        n_demos=int(message.n_demos),
        n_keypoints=int(message.n_keypoints),
        n_states=int(message.n_states),
        crf=FeatureSetScore(tuple(message.crf.per_demo)),
        hmm=FeatureSetScore(tuple(message.hmm.per_demo)) if message.HasField("hmm") else None,
        reference_demo=int(message.reference_demo),
        keypoint_times=tuple(tuple(k.times) for k in message.keypoints),
        seconds=dict(message.seconds),
        warnings=tuple(message.warnings),
        used_demos=used,
        excluded_demos=tuple(
            ExcludedDemo(position.get(e.demo_id, 0), e.name, e.distance, e.reason)
            for e in message.excluded_demos
        ),
        n_clusters=int(message.n_clusters),
        placed_keypoints=int(message.placed_keypoints),
        process_switches=tuple(
            ProcessSwitch(bool(s.on), s.time, s.path_mm, s.spread_mm, int(s.n_demos))
            for s in message.process_switches
        ),
        process_demos=int(message.process_demos),
    )
    return report, demo_ids


def trajectory_from_messages(
    path: pb.Trajectory, keypoints: pb.KeyPoints, report: pb.LearnReport | None = None
) -> GeneralizedTrajectory:
    """The inverse of :func:`trajectory_messages`, the process signal from ``path``'s levels
    and ``report``'s switching points; ValueError for inconsistent lengths or values that are
    not finite."""
    import numpy as np

    from skillcell.learning.skill import GeneralizedTrajectory

    times = np.asarray(path.times, dtype=float)
    n = times.size
    positions = np.asarray(path.positions, dtype=float)
    orientations = np.asarray(path.orientations, dtype=float)
    kp_times = np.asarray(keypoints.times, dtype=float)
    kp_positions = np.asarray(keypoints.positions, dtype=float)
    if n < 2 or positions.size != 3 * n or orientations.size not in (0, 4 * n):
        raise ValueError(
            f"a trajectory needs at least 2 samples with 3 position (and 0 or 4 orientation) "
            f"values each: {n} times, {positions.size} positions, {orientations.size} "
            "orientation values"
        )
    if kp_positions.size != 3 * kp_times.size:
        raise ValueError(
            f"key points: {kp_times.size} times but {kp_positions.size} position values"
        )
    arrays = (times, positions, orientations, kp_times, kp_positions)
    if not all(np.all(np.isfinite(a)) for a in arrays):
        raise ValueError("the trajectory has values that are not finite")
    if np.any(np.diff(times) <= 0):
        raise ValueError("the trajectory's times do not increase")
    return GeneralizedTrajectory(
        times=times,
        positions=positions.reshape(n, 3),
        orientations=orientations.reshape(n, 4) if orientations.size else None,
        keypoint_times=kp_times,
        keypoint_positions=kp_positions.reshape(-1, 3),
        process=_process_from_messages(path, report, n),
    )


def _process_from_messages(
    path: pb.Trajectory, report: pb.LearnReport | None, n: int
) -> ProcessProfile | None:
    """The learned process signal of a wire skill (None without one); ValueError when the
    levels and the switching points do not go together."""
    import numpy as np

    from skillcell.learning.skill import ProcessProfile

    level = np.asarray(path.process_level, dtype=float)
    switches = list(report.process_switches) if report is not None else []
    if not level.size and not switches:
        return None
    if level.size != n or not switches:
        raise ValueError(
            f"the process signal needs a level per trajectory sample and its switching points: "
            f"{level.size} levels for {n} samples, {len(switches)} switches"
        )
    times = np.array([s.time for s in switches])
    if not (np.all(np.isfinite(level)) and np.all((level >= 0) & (level <= 1))):
        raise ValueError("the process levels must be within 0..1")
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        raise ValueError("the process switching times must be finite and increasing")
    return ProcessProfile(
        switch_times=times,
        switch_on=np.array([bool(s.on) for s in switches]),
        level=level,
        switch_path=np.array([s.path_mm for s in switches]) / 1e3,
        spread=np.array([s.spread_mm for s in switches]) / 1e3,
        n_demos=np.array([int(s.n_demos) for s in switches]),
        n_signal_demos=int(report.process_demos),
    )


def skill_message(store: Store, record: SkillRecord, with_trajectory: bool) -> pb.Skill:
    """A stored skill version as the wire message: summary, report, provenance where it was
    copied, and the trajectory with its key points when asked."""
    message = pb.Skill(summary=summary_message(record), report=report_message(record))
    provenance = ProvenanceTable(store, create=False).get(record.name, record.version)
    if provenance is not None:
        message.provenance.CopyFrom(provenance)
        message.summary.copied_from = copied_from(provenance)
    if with_trajectory:
        path, keypoints = trajectory_messages(store.get_trajectory(record.name, record.version))
        message.trajectory.CopyFrom(path)
        message.keypoints.CopyFrom(keypoints)
    return message
