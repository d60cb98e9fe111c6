"""Export demonstrations, skills and recorded executions from the data folder as MCAP files.

What goes in (docs/recording.md has the table):

- a demonstration: its ``Demo`` record once on ``/demos/<id>`` and every stored sample as a
  ``TrackerSample`` on ``/demos/<id>/pose``, log time = the sample's tracker time stamp (the
  clock it was recorded in; a demo whose stamps are negative is shifted to start at 0, and the
  metadata says by how much);
- a skill: the whole ``Skill`` message (summary, learn report, trajectory, key points) once on
  ``/skills/<name>``, the learned trajectory as one ``TrackerSample`` per sample on
  ``/skills/<name>/trajectory`` and the key points likewise on ``/skills/<name>/keypoints``,
  log time = the trajectory's own time line (seconds from its start), and by default the
  demonstrations it was learned from;
- an execution: no export, the MCAP file :mod:`skillcell.service.executor.recording` wrote while it
  ran (:mod:`.recordings`).

The store holds samples as rows of floats (:mod:`skillcell.service.storage.samples`);
:func:`sample_message` is the one place that turns a row into a ``TrackerSample`` (a column added to
the rows is added there).
"""

from __future__ import annotations

import io
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.files import mcap_writer as mw
from skillcell.service.files.foxglove import CellScene
from skillcell.service.storage.records import demo_message, skill_message
from skillcell.service.storage.samples import (
    N_COLUMNS,
    PROCESS_LEVEL,
    PROCESS_ON,
    QUALITY,
    QW,
    QX,
    T,
    X,
    Z,
)
from skillcell.service.storage.store import NotFoundError, Store

MEDIA_TYPE = "application/mcap"  # the Zenoh encoding of an export reply


class ExportError(ValueError):
    """Nothing to export, or an export that cannot be made (message for people)."""


@dataclass
class ExportSummary:
    """What a file holds: messages per topic, and notes (a skipped demo, a time shift)."""

    topics: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def n_messages(self) -> int:
        return sum(self.topics.values())


def sample_message(row: np.ndarray, tool: str, sequence: int) -> pb.TrackerSample:
    """One stored sample row (``samples.COLUMNS``, NaN for absent) as a TrackerSample."""
    message = pb.TrackerSample(time=float(row[T]), tool=tool, sequence=sequence)
    message.position.x, message.position.y, message.position.z = (float(v) for v in row[X : Z + 1])
    quaternion = row[QX : QW + 1]
    if np.isfinite(quaternion).all():
        o = message.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in quaternion)
    if math.isfinite(row[QUALITY]):
        message.quality = float(row[QUALITY])
    # The process signal, where it was recorded (absent: "not recorded", as in the store).
    if math.isfinite(row[PROCESS_ON]):
        message.process_on = bool(row[PROCESS_ON])
    if math.isfinite(row[PROCESS_LEVEL]):
        message.process_level = float(row[PROCESS_LEVEL])
    return message


def _count(summary: ExportSummary, topic: str, n: int = 1) -> None:
    summary.topics[topic] = summary.topics.get(topic, 0) + n


def write_demo(
    writer: mw.ProtobufMcapWriter,
    store: Store,
    demo_id: int,
    summary: ExportSummary,
    from_zero: bool = False,
) -> int:
    """A demo's record and samples (NotFoundError for an unknown id); its first log time.

    ``from_zero``: log times from 0 at its first sample (a skill's file: one time line for the
    skill and its demos); else the tracker's clock, shifted to 0 only where it is negative.
    """
    record = store.get_demo(demo_id)
    rows = store.demo_samples(demo_id)
    shift = 0.0
    if from_zero and rows.shape[0]:
        shift = -float(rows[0, T])
        summary.notes.append(
            f"demo {demo_id}: log times from its first sample (tracker time {rows[0, T]:.9g} s)"
        )
    elif rows.shape[0] and rows[0, T] < 0:
        shift = -float(rows[0, T])
        summary.notes.append(
            f"demo {demo_id}: tracker times start at {rows[0, T]:g} s; log times shifted by "
            f"+{shift:g} s (the messages keep the tracker's)"
        )
    first_ns = mw.to_ns(float(rows[0, T]) + shift) if rows.shape[0] else 0
    topic = mw.TOPIC_DEMO.format(id=demo_id)
    writer.write(topic, demo_message(record), first_ns)
    _count(summary, topic)
    pose_topic = mw.TOPIC_DEMO_POSE.format(id=demo_id)
    for sequence, row in enumerate(rows):
        writer.write(
            pose_topic, sample_message(row, record.tool, sequence), mw.to_ns(row[T] + shift)
        )
    _count(summary, pose_topic, rows.shape[0])
    return first_ns


def write_foxglove(
    writer: mw.ProtobufMcapWriter,
    scene: CellScene,
    store: Store,
    time_ns: int,
    summary: ExportSummary,
    *,
    skill: str = "",
    version: int | None = None,
    demo_ids: Sequence[int] = (),
) -> None:
    """A file's Foxglove channels at ``time_ns`` (:mod:`.foxglove`): the cell's frames, the
    robot's look and its home pose, the demonstrations as lines, the skill's path, key points
    and planned TCP path. A demo no longer stored is left out (the notes say so)."""
    robot = scene.robot
    items = [
        scene.static_frames(time_ns),
        scene.robot_look(time_ns),
        scene.robot_frames(robot.joint_names, robot.home, time_ns),
    ]
    demos = []
    for demo_id in demo_ids:
        try:
            demos.append((str(demo_id), store.demo_samples(demo_id)[:, X : Z + 1]))
        except NotFoundError:
            summary.notes.append(f"demo {demo_id} is no longer stored: not drawn")
    if demos:
        items.append(scene.demonstrations(demos, time_ns))
    if skill:
        record = store.get_skill(skill, version)
        items += scene.skill(skill, store.get_trajectory(skill, record.version), time_ns)
    for topic, message in items:
        writer.write(topic, message, time_ns)
        _count(summary, topic)
    summary.notes.extend(scene.notes)


def write_skill(
    writer: mw.ProtobufMcapWriter,
    store: Store,
    name: str,
    version: int | None,
    summary: ExportSummary,
    origin_ns: int = 0,
) -> tuple[int, ...]:
    """A skill version's Skill message, trajectory and key points; the demo ids it names.

    Log times are ``origin_ns`` plus the trajectory's own time line.
    """
    record = store.get_skill(name, version)
    message = skill_message(store, record, with_trajectory=True)
    trajectory = store.get_trajectory(name, record.version)
    topic = mw.TOPIC_SKILL.format(name=name)
    writer.write(topic, message, origin_ns)
    _count(summary, topic)
    times = np.asarray(trajectory.times, dtype=float)
    positions = np.asarray(trajectory.positions, dtype=float)
    orientations = trajectory.orientations
    rows = np.full((times.shape[0], N_COLUMNS), np.nan)
    rows[:, T], rows[:, X : Z + 1] = times, positions
    if orientations is not None:
        rows[:, QX : QW + 1] = orientations
    if trajectory.process is not None:  # the learned signal rides on the trajectory's samples
        rows[:, PROCESS_ON] = trajectory.process.on_at(times)
        rows[:, PROCESS_LEVEL] = trajectory.process.level
    _write_rows(writer, mw.TOPIC_SKILL_TRAJECTORY.format(name=name), rows, name, origin_ns, summary)
    keypoints = np.full((len(trajectory.keypoint_times), N_COLUMNS), np.nan)
    keypoints[:, T] = trajectory.keypoint_times
    keypoints[:, X : Z + 1] = trajectory.keypoint_positions
    _write_rows(
        writer, mw.TOPIC_SKILL_KEYPOINTS.format(name=name), keypoints, name, origin_ns, summary
    )
    return record.demo_ids


def _write_rows(writer, topic: str, rows: np.ndarray, tool: str, origin_ns: int, summary):
    for sequence, row in enumerate(rows):
        writer.write(topic, sample_message(row, tool, sequence), origin_ns + mw.to_ns(row[T]))
    _count(summary, topic, rows.shape[0])


@dataclass(frozen=True)
class ExportRequest:
    """What to export: demos by id, a skill's demos, a skill (with its demos), an execution."""

    demo_ids: tuple[int, ...] = ()
    demos_of: str = ""  # every demo of this skill in ``state``
    state: str = "complete"
    skill: str = ""
    version: int | None = None
    with_demos: bool = True  # a skill's file also holds the demos it was learned from
    execution: str = ""  # a recording's name, or "latest"

    def describe(self) -> str:
        if self.execution:
            return f"execution {self.execution}"
        if self.skill:
            version = "latest" if self.version is None else f"v{self.version}"
            return f"skill {self.skill} {version}"
        if self.demos_of:
            return f"{self.state} demos of {self.demos_of}"
        return "demos " + ", ".join(str(i) for i in self.demo_ids)


def export(
    store: Store,
    request: ExportRequest,
    output: str | Path | IO[bytes],
    scene: CellScene | None = None,
) -> ExportSummary:
    """Write the MCAP file ``request`` asks for; ExportError / NotFoundError when impossible.

    With a ``scene``, the file also carries the Foxglove channels (:func:`write_foxglove`).
    One clock per file: a skill's file is on the skill's time line from 0, its demos too (each
    from 0 at its first sample); a file of demos only on the tracker's clock.
    An execution is no export: its recording is the file (:func:`.recordings.find_recording`).
    """
    if request.execution:
        raise ExportError("an execution's recording is a file of its own: see recordings.py")
    summary = ExportSummary()
    writer = mw.ProtobufMcapWriter(output)
    try:
        demo_ids = list(request.demo_ids)
        if request.demos_of:
            demo_ids += [d.id for d in store.list_demos(request.demos_of, request.state)]
            if not demo_ids:
                raise ExportError(f"skill {request.demos_of!r} has no {request.state} demos")
        learned_from: Sequence[int] = ()
        from_zero = bool(request.skill)
        if request.skill:
            learned_from = write_skill(writer, store, request.skill, request.version, summary)
        starts = [write_demo(writer, store, d, summary, from_zero) for d in demo_ids]
        written = list(demo_ids)
        if request.with_demos:
            for demo_id in learned_from:
                if demo_id in demo_ids:
                    continue
                try:
                    starts.append(write_demo(writer, store, demo_id, summary, from_zero))
                    written.append(demo_id)
                except NotFoundError:
                    summary.notes.append(f"demo {demo_id} (learned from) is no longer stored")
        if not summary.topics:
            raise ExportError(
                "nothing to export: name demos, a skill's demos, a skill or an execution"
            )
        if scene is not None:
            origin = 0 if request.skill else min(starts, default=0)
            write_foxglove(
                writer,
                scene,
                store,
                origin,
                summary,
                skill=request.skill,
                version=request.version,
                demo_ids=written,
            )
        writer.metadata(
            {
                "export": request.describe(),
                "created": f"{time.time():.3f}",
                "notes": summary.notes,
                "topics": summary.topics,
            }
        )
    finally:
        writer.finish()
    return summary


def export_bytes(
    store: Store, request: ExportRequest, scene: CellScene | None = None
) -> tuple[bytes, ExportSummary]:
    """The file as bytes (for the remote export)."""
    buffer = io.BytesIO()
    summary = export(store, request, buffer, scene)
    return buffer.getvalue(), summary
