"""Records tracker streams into demonstrations.

``<prefix>/demos/record`` (RecordRequest START / STOP / DISCARD for a skill and tool) opens and
closes a recording; while one is open, the tool's samples from ``<prefix>/tracker/<tool>/pose``
are validated and appended to the store. Zenoh queues the samples in its own FIFO channel and the
record queryable's callback queues the commands; one writer thread drains both (no callback
touches SQLite). A STOP is handled after every sample that arrived before it. Samples reach
disk every ``recorder.flush_interval_s`` or ``recorder.flush_samples`` samples, one transaction
per batch.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import zenoh

from proto import codec
from proto import skillcell_pb2 as pb
from proto.keys import InvalidNameError, check_name, check_skill_name
from service.config import RecorderSection
from service.events import RateLimiter
from service.library import demo_message
from service.node import ServiceError, bad_request
from service.store import SampleBatch, SampleRow, Store

if TYPE_CHECKING:
    from service.node import Request, ServiceContext

MAX_GAPS_LISTED = 50
FIFO_CAPACITY = 1 << 16
DRAIN_BURST = 2000       # samples taken from the FIFO before looking at commands again
IDLE_POLL_S = 0.002      # how often an idle writer looks at the FIFO
DRAIN_BEFORE_STOP_S = 0.5  # at shutdown
PROGRESS_INTERVAL_S = 1.0
_STOP = object()


@dataclass
class SampleCheck:
    """Validation of one tracker sample against the recording's history."""

    row: SampleRow | None  # None when rejected
    reason: str = ""       # rejection reason, or "" when valid
    gap: float = 0.0       # seconds since the previous valid sample when it is a gap


@dataclass
class Recording:
    """One open recording (writer-thread state)."""

    demo_id: int
    skill: str
    tool: str
    limits: RecorderSection
    n_valid: int = 0
    first_time: float = math.nan
    last_time: float = math.nan
    n_received: int = 0
    n_missing_orientation: int = 0
    reasons: Counter[str] = field(default_factory=Counter)
    n_duplicate: int = 0
    n_out_of_order: int = 0
    n_invalid: int = 0
    gaps: list[tuple[float, float]] = field(default_factory=list)
    n_gaps: int = 0
    max_gap: float = 0.0
    last_row: SampleRow | None = None  # the row accept() just kept
    # When the demo's counters/quality were last written (monotonic seconds).
    progress_written: float = 0.0
    # A STOP/DISCARD waiting for samples up to its end_time: (request, message, deadline).
    stopping: tuple[Request, pb.RecordRequest, float] | None = None

    @property
    def n_rejected(self) -> int:
        return self.n_invalid + self.n_duplicate + self.n_out_of_order

    @property
    def duration(self) -> float:
        return 0.0 if self.n_valid == 0 else self.last_time - self.first_time

    def check(self, sample: pb.TrackerSample) -> SampleCheck:
        """Validate ``sample``; a valid one becomes the next row."""
        t = sample.time
        if not math.isfinite(t):
            return SampleCheck(None, "non-finite time stamp")
        if not sample.HasField("position"):
            return SampleCheck(None, "missing position")
        p = sample.position
        x, y, z = p.x, p.y, p.z
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return SampleCheck(None, "non-finite position")
        if math.sqrt(x * x + y * y + z * z) >= self.limits.max_position_m:
            return SampleCheck(
                None, f"position beyond {self.limits.max_position_m:g} m (wrong units?)"
            )
        quat: tuple[Any, Any, Any, Any] = (None, None, None, None)
        if sample.HasField("orientation"):
            q = sample.orientation
            norm = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
            if not math.isfinite(norm):
                return SampleCheck(None, "non-finite orientation")
            if norm < 1e-3:
                return SampleCheck(None, "zero quaternion")
            quat = (q.x / norm, q.y / norm, q.z / norm, q.w / norm)
        if self.n_valid:
            dt = t - self.last_time
            if dt == 0:
                return SampleCheck(None, "duplicate time stamp")
            if dt < 0:
                return SampleCheck(None, "time stamp before the previous sample")
        quality = sample.quality if sample.HasField("quality") else None
        row = (self.demo_id, self.n_valid, t, x, y, z, *quat, quality)
        gap = 0.0
        if self.n_valid:
            dt = t - self.last_time
            if dt > self.limits.gap_factor / self.limits.nominal_rate_hz:
                gap = dt
        return SampleCheck(row, "", gap)

    def accept(self, sample: pb.TrackerSample) -> str:
        """Count and keep ``sample`` if valid; return the rejection reason or ""."""
        self.n_received += 1
        result = self.check(sample)
        if result.row is None:
            self.reject(result.reason)
            return result.reason
        if result.gap:
            self.n_gaps += 1
            self.max_gap = max(self.max_gap, result.gap)
            if len(self.gaps) < MAX_GAPS_LISTED:
                self.gaps.append((self.last_time, result.gap))
        if result.row[6] is None:
            self.n_missing_orientation += 1
        if self.n_valid == 0:
            self.first_time = sample.time
        self.last_time = sample.time
        self.n_valid += 1
        self.last_row = result.row
        return ""

    def reject(self, reason: str) -> None:
        self.reasons[reason] += 1
        if reason == "duplicate time stamp":
            self.n_duplicate += 1
        elif reason == "time stamp before the previous sample":
            self.n_out_of_order += 1
        else:
            self.n_invalid += 1

    def quality(self, note: str = "") -> dict[str, Any]:
        """Fields of DemoQuality (proto JSON names)."""
        return {
            "n_received": self.n_received,
            "n_invalid": self.n_invalid,
            "n_duplicate": self.n_duplicate,
            "n_out_of_order": self.n_out_of_order,
            "n_gaps": self.n_gaps,
            "max_gap": self.max_gap,
            "gaps": [{"start": s, "duration": d} for s, d in self.gaps],
            "reasons": dict(self.reasons),
            "n_missing_orientation": self.n_missing_orientation,
            "note": note,
        }


class Recorder:
    """Component: the record queryable, the tracker subscriber and the writer thread."""

    name = "recorder"

    def __init__(self) -> None:
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._recordings: dict[str, Recording] = {}  # writer thread owns it
        self._stopping: dict[str, Recording] = {}  # the ones waiting for in-flight samples
        self._rows: list[SampleRow] = []  # accepted rows not yet on disk
        self._dirty: dict[int, Recording] = {}  # recordings with rows since their last progress
        self._thread: threading.Thread | None = None
        self._rate = RateLimiter(1.0)
        self.n_received = 0
        self.n_ignored = 0
        self.n_flushes = 0

    # --- life cycle -------------------------------------------------------------------------
    def start(self, ctx: ServiceContext) -> None:
        self._ctx = ctx
        self._store: Store = ctx.store
        self._limits = ctx.config.recorder
        head = f"{ctx.keys.prefix}/tracker/"
        self._head_len = len(head)
        # Samples wait in Zenoh's own FIFO (no Python per sample on Zenoh's threads, no GIL
        # hand-over per sample); when it is full, Zenoh applies back-pressure instead of dropping.
        self._samples = ctx.declare_subscriber(
            ctx.keys.tracker_pose_all, zenoh.handlers.FifoChannel(FIFO_CAPACITY)
        )
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._thread.start()
        ctx.declare_queryable(ctx.keys.record, self._on_record, source=self.name)

    def close(self) -> None:
        if self._thread is None:
            return
        self._queue.put(_STOP)
        self._thread.join(timeout=1.5)
        self._thread = None

    def contribute_status(self, status: pb.ServiceStatus) -> None:
        for recording in list(self._recordings.values()):
            status.recordings.add(
                tool=recording.tool,
                skill=recording.skill,
                demo_id=recording.demo_id,
                n_samples=recording.n_valid,
                n_rejected=recording.n_rejected,
            )
        component = status.components.add(name=self.name)
        component.details["samples_received"] = str(self.n_received)
        component.details["samples_ignored"] = str(self.n_ignored)
        component.details["command_queue_depth"] = str(self._queue.qsize())
        component.details["flushes"] = str(self.n_flushes)

    # --- Zenoh callbacks (fast: no SQLite, no decoding) ------------------------------------

    def _on_record(self, request: Request) -> None:
        if not request.is_concrete:
            raise bad_request("record requests need the concrete key, no wildcards")
        message = request.message(pb.RecordRequest)
        try:
            check_name("tool", message.tool)
            if message.action == pb.RecordRequest.START:
                check_skill_name(message.skill)
        except InvalidNameError as exc:
            raise bad_request(str(exc)) from exc
        if message.action not in (
            pb.RecordRequest.START, pb.RecordRequest.STOP, pb.RecordRequest.DISCARD
        ):
            raise bad_request("RecordRequest.action must be START, STOP or DISCARD")
        self._queue.put((None, request.defer(), message))

    # --- writer thread ----------------------------------------------------------------------
    def _run(self) -> None:
        """Writer loop: commands from the queue, samples from Zenoh's FIFO, batches to disk.

        A START is handled at once (samples sent after its reply are recorded); a STOP or
        DISCARD first takes every sample already in the FIFO (they arrived before it).
        """
        batch_size = self._limits.flush_samples
        self._pending = 0
        self._deadline = math.inf
        self._caught_up = True
        while True:
            taken = self._drain(DRAIN_BURST)
            # A backlog means samples that came before a parked STOP may still be in the FIFO.
            self._caught_up = taken < DRAIN_BURST
            if not self._caught_up:
                self._extend_stop_deadlines()
            elif self._finish_due_stops():  # checked right after a drain only
                self._pending = 0
            wake = min([self._deadline if self._pending else math.inf, *self._stop_deadlines()])
            timeout = 0.0 if taken else IDLE_POLL_S
            if wake != math.inf:
                timeout = min(timeout, max(0.0, wake - time.monotonic()))
            try:
                item = self._queue.get(timeout=timeout) if timeout else self._queue.get_nowait()
            except queue.Empty:
                item = None
            if item is _STOP:
                self._drain(None, time.monotonic() + DRAIN_BEFORE_STOP_S)
                self._flush()
                self._shutdown_recordings()
                return
            if item is not None:
                _, request, message = item
                try:
                    if self._flush():
                        self._pending = 0
                    self._command(request, message)
                except Exception as exc:  # keep the writer alive whatever happens
                    self._ctx.events.error(
                        self.name, "record.internal_error", f"{type(exc).__name__}: {exc}"
                    )
            due = self._pending >= batch_size or time.monotonic() >= self._deadline
            if self._pending and due and self._flush():
                self._pending = 0

    def _drain(self, limit: int | None, until: float = math.inf) -> int:
        """Take samples from the FIFO: at most ``limit``, or until empty or ``until``."""
        taken = 0
        try_recv = self._samples.try_recv
        batch_size = self._limits.flush_samples
        while limit is None or taken < limit:
            sample = try_recv()
            if sample is None:
                break
            taken += 1
            self.n_received += 1
            try:
                key = str(sample.key_expr)
                tool = key[self._head_len : -5]  # "<prefix>/tracker/<tool>/pose"
                if tool not in self._recordings:
                    self.n_ignored += 1
                    continue
                if self._sample(tool, sample.payload.to_bytes(), str(sample.encoding)):
                    if self._pending == 0:
                        self._deadline = time.monotonic() + self._limits.flush_interval_s
                    self._pending += 1
                    if self._pending >= batch_size and self._flush():
                        self._pending = 0
            except Exception as exc:  # keep the writer alive whatever happens
                self._ctx.events.error(
                    self.name, "record.internal_error", f"{type(exc).__name__}: {exc}"
                )
            if until != math.inf and taken % 256 == 0 and time.monotonic() > until:
                break
        return taken

    def _extend_stop_deadlines(self) -> None:
        later = time.monotonic() + self._limits.stop_grace_s
        for recording in self._stopping.values():
            if recording.stopping is not None:
                request, message, deadline = recording.stopping
                recording.stopping = (request, message, max(deadline, later))

    def _stop_deadlines(self) -> list[float]:
        return [r.stopping[2] for r in self._stopping.values() if r.stopping is not None]

    def _finish_due_stops(self) -> bool:
        """Finish recordings whose STOP waited long enough or got its last sample."""
        now = time.monotonic()
        if not self._stopping:
            return False
        caught_up = self._caught_up
        due = [
            r for r in self._stopping.values()
            if r.stopping is not None
            and (
                (r.stopping[1].end_time > 0 and r.last_time >= r.stopping[1].end_time)
                or (caught_up and now >= r.stopping[2])
            )
        ]
        if not due:
            return False
        self._flush()
        for recording in due:
            assert recording.stopping is not None
            request, message, _ = recording.stopping
            self._reply(request, lambda m=message: self._finish_recording(m))
        return True

    def _sample(self, tool: str, payload: bytes, encoding: str) -> bool:
        """Handle one sample; True when a row was added."""
        recording = self._recordings.get(tool)
        if recording is None:
            self.n_ignored += 1
            return False
        try:
            sample = codec.decode(payload, encoding, pb.TrackerSample)
        except codec.CodecError as exc:
            recording.n_received += 1
            recording.reject("undecodable payload")
            self._warn_rejected(recording, f"undecodable payload: {exc}")
            return False
        reason = recording.accept(sample)
        if reason:
            self._warn_rejected(recording, reason)
            self._dirty[recording.demo_id] = recording
            return False
        self._rows.append(recording.last_row)  # type: ignore[arg-type]
        self._dirty[recording.demo_id] = recording
        return True

    def _warn_rejected(self, recording: Recording, reason: str) -> None:
        allowed, held = self._rate.allow(f"reject/{recording.tool}")
        if allowed:
            self._ctx.events.warning(
                self.name,
                "record.sample_rejected",
                f"tool {recording.tool}: sample rejected: {reason}",
                tool=recording.tool,
                demo_id=recording.demo_id,
                reason=reason,
                n_rejected=recording.n_rejected,
                held_back=held,
            )

    def _flush(self) -> bool:
        """Write pending rows in one transaction; False if it failed (rows kept for a retry).

        A demo's counters and quality are rewritten at most once per
        PROGRESS_INTERVAL_S (they are recomputed from the samples after a crash anyway).
        """
        now = time.monotonic()
        batch = SampleBatch(rows=self._rows)
        for demo_id, recording in list(self._dirty.items()):
            if now - recording.progress_written >= PROGRESS_INTERVAL_S:
                batch.progress[demo_id] = (
                    recording.n_valid, recording.duration, recording.quality()
                )
        if not batch.rows and not batch.progress:
            return True
        try:
            self._store.write_batch(batch)
        except Exception as exc:  # keep the rows: retried at the next flush
            self._ctx.events.error(
                self.name, "record.write_failed", f"samples not written yet: {exc}"
            )
            return False
        self._rows = []
        for demo_id in batch.progress:
            self._dirty.pop(demo_id).progress_written = now
        self.n_flushes += 1
        return True

    def _command(self, request: Request, message: pb.RecordRequest) -> None:
        if message.action == pb.RecordRequest.START:
            self._reply(request, lambda: self._start_recording(message))
            return
        recording = self._recordings.get(message.tool)
        if recording is not None and recording.stopping is None:
            # Finish once the FIFO holds nothing older than the STOP; with an end_time, wait
            # (up to stop_grace_s once caught up) for that last sample, which may be in flight.
            end_time = message.end_time
            if not (end_time > 0 and recording.last_time >= end_time):
                grace = self._limits.stop_grace_s if end_time > 0 else 0.0
                recording.stopping = (request, message, time.monotonic() + grace)
                self._stopping[recording.tool] = recording
                return
        self._reply(request, lambda: self._finish_recording(message))

    def _reply(self, request: Request, action: Callable[[], pb.RecordReply]) -> None:
        try:
            reply = action()
        except ServiceError as exc:
            request.error(exc.code, exc.message, **exc.details)
            return
        except Exception as exc:
            request.error(pb.ErrorReply.INTERNAL, f"{type(exc).__name__}: {exc}")
            raise
        request.reply(reply)

    def _start_recording(self, message: pb.RecordRequest) -> pb.RecordReply:
        current = self._recordings.get(message.tool)
        if current is not None:
            raise ServiceError(
                pb.ErrorReply.BUSY,
                f"tool {message.tool} is already recording demo {current.demo_id} for skill "
                f"{current.skill}; stop or discard it first",
                demo_id=current.demo_id,
            )
        demo_id = self._store.create_demo(message.skill, message.tool, message.note)
        recording = Recording(demo_id, message.skill, message.tool, self._limits)
        self._recordings[message.tool] = recording
        self._ctx.events.info(
            self.name, "record.started",
            f"recording demo {demo_id} of {message.skill} with tool {message.tool}",
            demo_id=demo_id, skill=message.skill, tool=message.tool,
        )
        return pb.RecordReply(
            accepted=True,
            demo_id=demo_id,
            state=pb.RECORDING,
            demo=demo_message(self._store.get_demo(demo_id)),
            message=f"recording demo {demo_id}",
        )

    def _finish_recording(self, message: pb.RecordRequest) -> pb.RecordReply:
        recording = self._recordings.get(message.tool)
        if recording is None:
            raise ServiceError(
                pb.ErrorReply.NOT_FOUND, f"tool {message.tool} is not recording"
            )
        if recording.stopping is not None and recording.stopping[1] is not message:
            raise ServiceError(
                pb.ErrorReply.BUSY, f"tool {message.tool}: a stop is already under way"
            )
        if message.skill and message.skill != recording.skill:
            raise ServiceError(
                pb.ErrorReply.BAD_REQUEST,
                f"tool {message.tool} records skill {recording.skill}, not {message.skill}",
            )
        discard = message.action == pb.RecordRequest.DISCARD
        note = ""
        if discard:
            state = "discarded"
        elif recording.n_valid < 2:
            state = "incomplete"
            note = f"too few valid samples ({recording.n_valid}); a demo needs at least 2"
        else:
            state = "complete"
        self._end(recording, state, note)
        demo = self._store.get_demo(recording.demo_id)
        counts = (
            f"{recording.n_valid} samples, {recording.n_rejected} rejected, "
            f"{recording.n_gaps} gaps"
        )
        self._ctx.events.info(
            self.name, f"record.{state}",
            f"demo {recording.demo_id} of {recording.skill} {state}: {counts}",
            demo_id=recording.demo_id, skill=recording.skill, tool=recording.tool,
            n_samples=recording.n_valid, n_rejected=recording.n_rejected,
            n_gaps=recording.n_gaps,
        )
        return pb.RecordReply(
            accepted=True,
            demo_id=recording.demo_id,
            state=demo_message(demo).state,
            demo=demo_message(demo),
            message=f"demo {recording.demo_id} {state}: {counts}" + (f" ({note})" if note else ""),
        )

    def _end(self, recording: Recording, state: str, note: str) -> None:
        self._stopping.pop(recording.tool, None)
        self._dirty.pop(recording.demo_id, None)
        self._store.finish_demo(
            recording.demo_id, state, recording.n_valid, recording.duration,
            recording.quality(note),
        )
        del self._recordings[recording.tool]

    def _shutdown_recordings(self) -> None:
        for recording in list(self._recordings.values()):
            if recording.stopping is not None:
                request, message, _ = recording.stopping
                self._reply(request, lambda m=message: self._finish_recording(m))
                continue
            try:
                self._end(recording, "incomplete", "the service stopped while recording")
            except Exception as exc:  # recovery at the next start marks it incomplete
                self._ctx.events.error(self.name, "record.write_failed", str(exc))
