"""Every skill execution recorded to an MCAP file in the data folder, as it runs.

The executor's service side (not real-time, :mod:`.component`) calls :meth:`ExecutionRecorder.begin`
once the execution is planned and :meth:`ExecutionRecorder.end` with its outcome. In between, the
service's own Zenoh session takes what goes over the wire: the control process's ``JointSetpoint``
s, the robot driver's ``JointState`` s and the service's ``Event`` s. Nothing is added to the
control process or its loop: the setpoints are the ones it published, seen from the service's
session.

Per sample, a Zenoh callback only notes the arrival time and the payload bytes in a deque (no
decoding, no file, no lock; nothing while no execution records: the callback returns at once)
and a writer thread writes them, as they are, to the file: a field added to a message reaches
the file without a change here. The deque is bounded: were the writer to fall that far behind,
samples would be dropped and counted, never block a Zenoh thread (the control process's BLOCK
publisher would then wait on the service). A FIFO channel handler would block when full, a ring
channel drop silently.

Clock: log and publish times are the arrival in the service (Unix nanoseconds), the one clock the
setpoints (executor clock), robot states (robot clock) and events (Unix) share; each message keeps
its own stamp. The skill's learned trajectory and key points are written at
:meth:`ExecutionRecorder.begin` on their own time line from the recording's start.

Foxglove (``[foxglove] record``, :mod:`skillcell.service.files.foxglove`): the writer thread,
not the callbacks, also turns what it writes into Foxglove's schemas: at the start the cell's
frames, the robot's look, the skill's path, key points, planned TCP path and demonstrations; then
the robot's frames by forward kinematics and the joints by name (at most ``record_rate_hz``), the
executed TCP trace, every Event as a Log; all on the same arrival clock.

Files: ``<data>/<folder>/<UTC start>-e<execution>-<skill>.mcap``, written as ``.part`` and
renamed once finished (a crash leaves ``.part``, renamed ``-incomplete.mcap`` at the next
start: readable without its summary). Retention (``[recording]``): after each recording and at
start, files older than ``max_age_days`` go, then the oldest until at most ``max_total_mb`` is
left; one file takes at most ``max_file_mb``.
"""

from __future__ import annotations

import collections
import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from google.protobuf.message import DecodeError

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.files import foxglove as fx
from skillcell.service.files import mcap_writer as mw
from skillcell.service.files.mcap_export import ExportSummary, write_foxglove, write_skill
from skillcell.service.files.recordings import PART, SUFFIX, apply_retention

if TYPE_CHECKING:
    from skillcell.service.node.config import RecordingSection
    from skillcell.service.node.context import ServiceContext

log = logging.getLogger("skillcell")

SOURCE = "recording"
INCOMPLETE = "-incomplete"
MAX_QUEUED = 1 << 17  # samples waiting for the writer (~2 min of a 500 Hz robot, both ways)
WRITE_INTERVAL_S = 0.05
_STOP = object()


@dataclass
class _Open:
    """The recording being written (writer-thread state)."""

    execution: int
    name: str
    part: Path
    writer: mw.ProtobufMcapWriter
    info: dict[str, Any]
    counts: collections.Counter[str] = field(default_factory=collections.Counter)
    started_ns: int = 0  # begin() time, Unix ns
    n_over_size: int = 0
    finish_at: float = 0.0  # monotonic; 0 while the execution runs
    scene: fx.CellScene | None = None  # Foxglove channels: none unless [foxglove] record
    due: dict[str, int] = field(default_factory=dict)  # topic -> next Foxglove message, ns
    n_not_drawn: int = 0  # payloads without a Foxglove form (a state without its joints)


class ExecutionRecorder:
    """Records executions to MCAP files (the executor's service side owns one).

    Parameters
    ----------
    ctx : ServiceContext
        For the session (subscribers), the store (the skill's trajectory), the keys and events.
    section : RecordingSection
        ``[recording]`` of the config.
    """

    def __init__(self, ctx: ServiceContext, section: RecordingSection) -> None:
        self._ctx = ctx
        self._section = section
        self.folder = ctx.config.data_dir / section.folder
        self._samples: collections.deque[tuple[int, str, bytes]] = collections.deque()
        self._commands: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._capturing = False
        self._open: _Open | None = None
        self.n_dropped = 0
        self.n_recorded = 0
        self.last_error = ""
        self.last_file = ""
        self._thread: threading.Thread | None = None
        self._scene: fx.CellScene | None = None  # built at the first recording (robot model)

    # --- life cycle (service side) ---------------------------------------------------------
    def start(self) -> None:
        """Prepare the folder and subscribe; a folder that cannot be used disables recording
        (error Event and status say why), it does not stop the service."""
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            for part in self.folder.glob(f"*{PART}"):  # left by a crash: readable, no summary
                stem = part.name[: -len(SUFFIX + PART)]
                part.rename(part.with_name(f"{stem}{INCOMPLETE}{SUFFIX}"))
            self._retention()
        except OSError as error:
            self._failed(f"execution recording disabled: cannot use {self.folder}", error)
            return
        keys = self._ctx.keys
        for key, topic in (
            (keys.robot_setpoint, mw.TOPIC_SETPOINT),
            (keys.robot_state, mw.TOPIC_STATE),
            (keys.robot_io, mw.TOPIC_PROCESS),
            (keys.events, mw.TOPIC_EVENTS),
        ):
            self._ctx.declare_subscriber(key, self._callback(topic), source="recording")
        self._thread = threading.Thread(target=self._run, name="execution-recorder", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Finish the open recording (its outcome unknown if the execution still runs)."""
        if self._thread is None:
            return
        self._commands.put(_STOP)
        self._thread.join(timeout=1.0)
        self._thread = None

    def _callback(self, topic: str) -> Callable[[Any], None]:
        samples = self._samples

        def on_sample(sample: Any) -> None:  # the stream's thread: nothing but the deque
            if not self._capturing:
                return
            if len(samples) >= MAX_QUEUED:
                self.n_dropped += 1
                return
            samples.append((time.time_ns(), topic, sample.payload.to_bytes()))

        return on_sample

    # --- the executor's calls ---------------------------------------------------------------
    def begin(self, execution: int, skill: str, version: int, info: dict[str, Any]) -> None:
        """An execution is planned: start a file (capture starts now)."""
        if self._thread is None:
            return  # disabled (see start) or closed
        self._capturing = True
        self._commands.put(("begin", execution, skill, version, dict(info), time.time()))

    def end(self, execution: int, info: dict[str, Any]) -> None:
        """The execution ended (``info``: outcome, reason, stats): finish its file after the
        messages still in flight (``linger_s``)."""
        if self._thread is None:
            return
        self._commands.put(("end", execution, dict(info)))

    # --- writer thread ----------------------------------------------------------------------
    def _run(self) -> None:
        if self._ctx.config.foxglove.record:
            try:  # once, before any execution: the robot model and meshes take ~0.5 s
                self._foxglove_scene()
            except Exception as error:  # recordings go on with our own channels, said once
                self._failed("execution recordings without Foxglove channels", error)
        while True:
            try:
                command = self._commands.get(timeout=WRITE_INTERVAL_S)
            except queue.Empty:
                command = None
            try:
                self._write_pending()
                if command is _STOP:
                    self._finish(interrupted=True)
                    return
                if command is not None:
                    self._handle(command)
                current = self._open
                if (
                    current is not None
                    and current.finish_at
                    and time.monotonic() >= current.finish_at
                ):
                    self._write_pending()
                    self._finish()
            except Exception as error:  # keep the writer alive; say why with the traceback
                self._abandon(error)

    def _handle(self, command: tuple) -> None:
        if command[0] == "begin":
            _, execution, skill, version, info, started = command
            if self._open is not None:
                self._finish()
                self._capturing = True  # the new execution's capture goes on
            self._start_file(execution, skill, version, info, started)
        elif command[0] == "end":
            _, execution, info = command
            current = self._open
            if current is not None and current.execution == execution:
                current.info.update(info)
                current.finish_at = time.monotonic() + self._section.linger_s

    def _start_file(
        self, execution: int, skill: str, version: int, info: dict[str, Any], started: float
    ) -> None:
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(started))
        name = f"{stamp}-e{execution}-{skill}"
        part = self.folder / f"{name}{SUFFIX}{PART}"
        writer = mw.ProtobufMcapWriter(part)
        current = _Open(execution, name, part, writer, info, started_ns=round(started * 1e9))
        current.info.update(
            {"execution": execution, "skill": skill, "version": version, "started": started}
        )
        self._open = current
        summary = ExportSummary()
        started_ns = current.started_ns
        demo_ids: tuple[int, ...] = ()
        try:
            demo_ids = write_skill(writer, self._ctx.store, skill, version, summary, started_ns)
        except Exception as error:  # the recording goes on without the trajectory
            self._failed(f"recording {name}: the skill's trajectory is not in it", error)
        if self._scene is not None:  # built at start ([foxglove] record, and it could be)
            try:
                current.scene = self._foxglove_scene()
                write_foxglove(
                    writer,
                    current.scene,
                    self._ctx.store,
                    started_ns,
                    summary,
                    skill=skill,
                    version=version,
                    demo_ids=demo_ids,
                )
            except Exception as error:  # the recording goes on with our own channels
                current.scene = None
                self._failed(f"recording {name}: no Foxglove channels", error)
        current.counts.update(summary.topics)

    def _foxglove_scene(self) -> fx.CellScene:
        """The scene (robot and meshes built once) with the calibration in use now."""
        from skillcell.service.executor.foxglove_live import cell_calibration, cell_scene

        if self._scene is None:
            self._scene = cell_scene(self._ctx.config, self._ctx.store)
        else:
            self._scene.calibration = cell_calibration(self._ctx.config, self._ctx.store)
        self._scene.reset_trace()
        return self._scene

    def _write_foxglove(self, current: _Open, topic: str, payload: bytes, arrived: int) -> None:
        """The Foxglove messages of one written payload (thinned before decoding)."""
        scene = current.scene
        assert scene is not None
        if topic == mw.TOPIC_EVENTS:
            items = [(fx.TOPIC_LOG, fx.log_message(pb.Event.FromString(payload), arrived))]
        elif topic in (mw.TOPIC_STATE, mw.TOPIC_SETPOINT):
            if arrived < current.due.get(topic, 0):
                return
            rate = self._ctx.config.foxglove.record_rate_hz
            current.due[topic] = arrived + (round(1e9 / rate) if rate > 0 else 0)
            try:
                if topic == mw.TOPIC_STATE:
                    items = scene.state(pb.JointState.FromString(payload), arrived)
                else:
                    items = [scene.setpoint(pb.JointSetpoint.FromString(payload), arrived)]
            except (ValueError, DecodeError):  # kept on our own channel, counted, not drawn
                current.n_not_drawn += 1
                return
        else:
            return
        for fox_topic, message in items:
            current.writer.write(fox_topic, message, arrived)
            current.counts[fox_topic] += 1

    def _write_pending(self) -> None:
        current = self._open
        samples = self._samples
        limit = self._section.max_file_mb * 1e6
        types = {
            mw.TOPIC_SETPOINT: pb.JointSetpoint,
            mw.TOPIC_STATE: pb.JointState,
            mw.TOPIC_PROCESS: pb.ProcessCommand,
            mw.TOPIC_EVENTS: pb.Event,
        }
        if current is None:
            if not self._capturing:
                samples.clear()  # late ones after a recording's end: nobody's
            return  # else captured since begin(), for the file its command opens
        writer, counts, started = current.writer, current.counts, current.started_ns
        over = writer.bytes_written > limit
        n = 0
        while samples:
            arrived, topic, payload = samples.popleft()
            if arrived < started:
                continue  # before this execution's begin(): a previous one's late samples
            if over:
                current.n_over_size += 1
                continue
            writer.write(topic, payload, arrived, message_type=types[topic])
            counts[topic] += 1
            if current.scene is not None:
                self._write_foxglove(current, topic, payload, arrived)
            n += 1
            if n % 1024 == 0:
                over = writer.bytes_written > limit

    def _finish(self, interrupted: bool = False) -> None:
        current, self._open = self._open, None
        self._capturing = False
        if current is None:
            return
        if current.scene is not None:
            chunk = current.scene.trace(time.time_ns(), flush=True)
            if chunk is not None:
                current.writer.write(*chunk, time.time_ns())
                current.counts[chunk[0]] += 1
        if interrupted and "outcome" not in current.info:
            current.info["outcome"] = "unknown: the service stopped while recording"
        current.info.update(
            topics=dict(current.counts),
            dropped=self.n_dropped,
            over_size=current.n_over_size,
            not_drawn=current.n_not_drawn,
            finished=f"{time.time():.3f}",
        )
        current.writer.metadata(current.info)
        current.writer.finish()
        final = current.part.with_name(f"{current.name}{SUFFIX}")
        current.part.rename(final)
        self.n_recorded += 1
        self.last_file = final.name
        self._retention()

    def _abandon(self, error: Exception) -> None:
        """A failed write: the open recording stays a ``.part`` file; the writer goes on."""
        current, self._open = self._open, None
        self._capturing = False
        name = current.name if current is not None else "(none open)"
        self._failed(f"recording {name} failed and was abandoned", error)

    def _retention(self) -> None:
        section = self._section
        deleted = apply_retention(
            self.folder, section.max_total_mb * 1e6, section.max_age_days * 86400.0
        )
        if deleted:
            log.info("recording: retention deleted %d file(s): %s", len(deleted), deleted)

    def _failed(self, what: str, error: Exception) -> None:
        self.last_error = f"{type(error).__name__}: {error}"
        log.exception(what)
        self._ctx.events.error(
            SOURCE, "recording.failed", self._ctx.config.hide_paths(f"{what}: {self.last_error}")
        )

    def contribute_status(self, details: dict[str, str] | Any) -> None:
        """Fill the executor's status details."""
        details["recording"] = self._ctx.config.hide_paths(
            f"{self.folder} ({self.n_recorded} recorded"
            + (f", last {self.last_file}" if self.last_file else "")
            + (f", {self.n_dropped} samples dropped" if self.n_dropped else "")
            + (f", last error {self.last_error}" if self.last_error else "")
            + ")"
        )
