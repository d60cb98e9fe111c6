"""Records tracker streams into demonstrations.

``<prefix>/demos/record`` (RecordRequest START / STOP / DISCARD for a skill and tool) opens and
closes a recording; while one is open, the tool's samples from ``<prefix>/tracker/<tool>/pose``
are validated and appended to the store.

Zenoh queues the samples in its own FIFO channel and the record queryable's callback queues the
commands; one writer thread owns the recording state and drains both (no callback touches SQLite).
The writer blocks on the command queue between rounds (every ``flush_interval_s`` while something
records, rarely when nothing does) and each round takes what the FIFO holds: raw payloads only, per
sample. The round's samples are then decoded and checked together by the compiled passes of
:mod:`skillcell.service.ingest.batches` (over the compiled passes of
:mod:`skillcell.service.ingest.tracker_batch`) and written in one transaction, one packed block per
demo. A command is handled after every sample that was queued before it.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import zenoh

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import InvalidNameError, check_name, check_skill_name
from skillcell.service.ingest import tracker_batch as tb
from skillcell.service.ingest.batches import OpenDemo, PendingSamples, check_batch, record_batch
from skillcell.service.node.context import ServiceError, bad_request
from skillcell.service.node.events import RateLimiter
from skillcell.service.storage.records import demo_message
from skillcell.service.storage.store import SampleBatch, SampleBlock, Store

if TYPE_CHECKING:
    from skillcell.service.node.context import Request, ServiceContext

FIFO_CAPACITY = 1 << 16
DRAIN_BURST = 4096  # samples taken from the FIFO per round while it has a backlog
IDLE_WAIT_S = 0.5  # nothing records: the FIFO (ignored samples) is emptied this often
DRAIN_BEFORE_STOP_S = 0.5  # at shutdown
PROGRESS_INTERVAL_S = 1.0
_STOP = object()
_PROCESS_REASONS = frozenset(tb.REASONS[tb.BAD_PROCESS_LEVEL : tb.PROCESS_LEVEL_RANGE + 1])
# Payload encodings read as protobuf TrackerSample without looking at the text.
_FAST_ENCODINGS = (
    zenoh.Encoding(codec.encoding_for(pb.TrackerSample)),
    zenoh.Encoding.ZENOH_BYTES,
)


class Recorder:
    """Component: the record queryable, the tracker subscriber and the writer thread."""

    name = "recorder"

    def __init__(self) -> None:
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._recordings: dict[str, OpenDemo] = {}  # by tool; the writer thread owns it
        self._by_key: dict[zenoh.KeyExpr, OpenDemo] = {}  # by tracker key
        self._slots: list[OpenDemo | None] = []
        self._stopping: dict[str, OpenDemo] = {}  # the ones waiting for in-flight samples
        self._pending = PendingSamples()
        self._blocks: list[SampleBlock] = []  # checked samples not yet on disk
        self._dirty: dict[int, OpenDemo] = {}  # recordings with samples since their progress
        self._thread: threading.Thread | None = None
        self._rate = RateLimiter(1.0)
        self._caught_up = True
        self._write_error = ""
        self.n_received = 0
        self.n_ignored = 0
        self.n_flushes = 0

    # --- life cycle -------------------------------------------------------------------------
    def start(self, ctx: ServiceContext) -> None:
        self._ctx = ctx
        self._store: Store = ctx.store
        self._limits = ctx.config.recorder
        tb.warm_up()  # compiled once per machine (numba cache), then loaded in milliseconds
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
            pb.RecordRequest.START,
            pb.RecordRequest.STOP,
            pb.RecordRequest.DISCARD,
        ):
            raise bad_request("RecordRequest.action must be START, STOP or DISCARD")
        self._queue.put((request.defer(), message))

    # --- writer thread ----------------------------------------------------------------------
    def _run(self) -> None:
        """Writer loop: rounds of (take samples, check and write them, wait for a command).

        The wait is the only pause: ``flush_interval_s`` while something records (so a batch
        holds about one interval of samples), ``IDLE_WAIT_S`` when nothing does, none while the
        FIFO has a backlog. A command first takes every sample already in the FIFO (at most its
        capacity: they arrived before it) and writes them.
        """
        while True:
            try:
                self._caught_up = self._drain(DRAIN_BURST)
                if not self._caught_up:
                    self._extend_stop_deadlines()
                if self._caught_up or len(self._pending) >= self._batch_limit():
                    self._flush()
                if self._caught_up:
                    self._finish_due_stops()
            except Exception as exc:  # keep the writer alive whatever happens
                self._internal_error(exc)
            item = self._next_command()
            if item is None:
                continue
            if item is _STOP:
                self._shutdown()
                return
            request, message = item
            try:
                self._drain(FIFO_CAPACITY)
                self._flush()
                self._command(request, message)
            except Exception as exc:  # keep the writer alive whatever happens
                self._internal_error(exc)

    def _next_command(self) -> Any:
        """The next command, waiting as long as this round allows; None when none came."""
        if not self._caught_up:
            timeout = 0.0
        elif self._recordings or self._blocks:
            timeout = self._limits.flush_interval_s
        else:
            timeout = IDLE_WAIT_S
        deadlines = self._stop_deadlines()
        if deadlines:
            timeout = min(timeout, max(0.0, min(deadlines) - time.monotonic()))
        try:
            return self._queue.get(timeout=timeout) if timeout > 0 else self._queue.get_nowait()
        except queue.Empty:
            return None

    def _batch_limit(self) -> int:
        """Samples a batch holds at most while the writer catches up: flush_samples per open
        recording (a crash loses no more than that, or one flush interval)."""
        return self._limits.flush_samples * max(1, len(self._recordings))

    def _internal_error(self, exc: Exception) -> None:
        self._ctx.events.error(self.name, "record.internal_error", f"{type(exc).__name__}: {exc}")

    def _shutdown(self) -> None:
        until = time.monotonic() + DRAIN_BEFORE_STOP_S
        while not self._drain(DRAIN_BURST) and time.monotonic() < until:
            pass
        try:
            self._flush()
        except Exception as exc:
            self._internal_error(exc)
        self._shutdown_recordings()

    def _drain(self, limit: int) -> bool:
        """Take at most ``limit`` samples from the FIFO; True when it ran empty.

        Per sample only the key (is the tool recording?), the encoding and the payload bytes:
        everything else happens per batch in :meth:`_check`.
        """
        try_recv = self._samples.try_recv
        by_key = self._by_key
        pending = self._pending
        slots, payloads, encodings = pending.slots, pending.payloads, pending.encodings
        fast_protobuf, fast_default = _FAST_ENCODINGS
        taken = ignored = 0
        empty = False
        while taken < limit:
            sample = try_recv()
            if sample is None:
                empty = True
                break
            taken += 1
            recording = by_key.get(sample.key_expr)
            if recording is None:
                ignored += 1
                continue
            encoding = sample.encoding
            if encoding != fast_protobuf and encoding != fast_default:
                encodings[len(payloads)] = str(encoding)
            slots.append(recording.slot)
            payloads.append(sample.payload.to_bytes())
        self.n_received += taken
        self.n_ignored += ignored
        return empty

    def _check(self) -> None:
        """Decode and check the pending samples; keep the valid ones as blocks to write."""
        pending, self._pending = self._pending, PendingSamples()
        if not len(pending):
            return
        checked = check_batch(pending, self._slots, self._limits)
        blocks, rejections = record_batch(pending, checked, self._slots, self._limits)
        for recording, reason in rejections:
            self._warn_rejected(recording, reason)
        self._blocks.extend(blocks)
        for slot in set(pending.slots):
            recording = self._slots[slot]
            assert recording is not None
            self._dirty[recording.demo_id] = recording

    def _extend_stop_deadlines(self) -> None:
        later = time.monotonic() + self._limits.stop_grace_s
        for recording in self._stopping.values():
            if recording.stopping is not None:
                request, message, deadline = recording.stopping
                recording.stopping = (request, message, max(deadline, later))

    def _stop_deadlines(self) -> list[float]:
        return [r.stopping[2] for r in self._stopping.values() if r.stopping is not None]

    def _finish_due_stops(self) -> None:
        """Finish recordings whose STOP waited long enough or got its last sample."""
        if not self._stopping:
            return
        now = time.monotonic()
        due = [
            r
            for r in self._stopping.values()
            if r.stopping is not None
            and (
                (r.stopping[1].end_time > 0 and r.last_time >= r.stopping[1].end_time)
                or now >= r.stopping[2]
            )
        ]
        for recording in due:
            assert recording.stopping is not None
            request, message, _ = recording.stopping
            self._reply(request, lambda m=message: self._finish_recording(m))

    def _warn_rejected(self, recording: OpenDemo, reason: str) -> None:
        allowed, held = self._rate.allow(f"reject/{recording.tool}")
        if allowed:
            # A bad process level is an error of the tool's I/O wiring or scaling, not tracker
            # noise: said as an error (the sample is rejected, like any invalid value).
            process = reason in _PROCESS_REASONS
            (self._ctx.events.error if process else self._ctx.events.warning)(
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
        """Check the pending samples and write them in one transaction; False if the write
        failed (the checked samples are kept for a retry).

        A demo's counters and quality are rewritten at most once per
        PROGRESS_INTERVAL_S (they are recomputed from the samples after a crash anyway).
        """
        self._check()
        now = time.monotonic()
        batch = SampleBatch(blocks=self._blocks)
        for demo_id, recording in list(self._dirty.items()):
            if now - recording.progress_written >= PROGRESS_INTERVAL_S:
                batch.progress[demo_id] = (
                    recording.n_valid,
                    recording.duration,
                    recording.quality(),
                )
        if not batch.blocks and not batch.progress:
            return True
        try:
            self._store.write_batch(batch)
        except Exception as exc:  # keep the samples: retried at the next flush
            self._write_error = f"{type(exc).__name__}: {exc}"
            self._ctx.events.error(
                self.name, "record.write_failed", f"samples not written yet: {exc}"
            )
            return False
        self._write_error = ""
        self._blocks = []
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
        slot = next((i for i, r in enumerate(self._slots) if r is None), len(self._slots))
        recording = OpenDemo(demo_id, message.skill, message.tool, self._limits, slot=slot)
        if slot == len(self._slots):
            self._slots.append(None)
        self._slots[slot] = recording
        self._recordings[message.tool] = recording
        self._by_key[zenoh.KeyExpr(self._ctx.keys.tracker_pose(message.tool))] = recording
        self._ctx.events.info(
            self.name,
            "record.started",
            f"recording demo {demo_id} of {message.skill} with tool {message.tool}",
            demo_id=demo_id,
            skill=message.skill,
            tool=message.tool,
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
            raise ServiceError(pb.ErrorReply.NOT_FOUND, f"tool {message.tool} is not recording")
        if recording.stopping is not None and recording.stopping[1] is not message:
            raise ServiceError(
                pb.ErrorReply.BUSY, f"tool {message.tool}: a stop is already under way"
            )
        unwritten = sum(len(b) for b in self._blocks if b.demo_id == recording.demo_id)
        if unwritten:  # never finish a demo that claims samples not on disk
            recording.stopping = None
            self._stopping.pop(recording.tool, None)
            action = pb.RecordRequest.Action.Name(message.action)
            raise ServiceError(
                pb.ErrorReply.UNAVAILABLE,
                f"tool {message.tool}: {unwritten} samples of demo {recording.demo_id} are not "
                f"written yet ({self._write_error}; is the disk full?); the recording stays "
                f"open: retry the {action}",
                demo_id=recording.demo_id,
                unwritten=unwritten,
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
            f"{recording.n_valid} samples, {recording.n_rejected} rejected, {recording.n_gaps} gaps"
        )
        self._ctx.events.info(
            self.name,
            f"record.{state}",
            f"demo {recording.demo_id} of {recording.skill} {state}: {counts}",
            demo_id=recording.demo_id,
            skill=recording.skill,
            tool=recording.tool,
            n_samples=recording.n_valid,
            n_rejected=recording.n_rejected,
            n_gaps=recording.n_gaps,
        )
        return pb.RecordReply(
            accepted=True,
            demo_id=recording.demo_id,
            state=demo_message(demo).state,
            demo=demo_message(demo),
            message=f"demo {recording.demo_id} {state}: {counts}" + (f" ({note})" if note else ""),
        )

    def _end(self, recording: OpenDemo, state: str, note: str) -> None:
        self._stopping.pop(recording.tool, None)
        self._dirty.pop(recording.demo_id, None)
        self._store.finish_demo(
            recording.demo_id,
            state,
            recording.n_valid,
            recording.duration,
            recording.quality(note),
        )
        del self._recordings[recording.tool]
        self._by_key = {k: r for k, r in self._by_key.items() if r is not recording}
        self._slots[recording.slot] = None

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
