"""The recorder's batch checks: raw payloads decoded and checked against each open demo, counted.

A batch is what the recorder's writer thread took from the tracker FIFO in one round (or what a
file import read from one channel): :func:`check_batch` decodes it with the compiled passes of
:mod:`skillcell.service.ingest.tracker_batch` (the protobuf runtime for what they do not fully
understand) and checks every sample against its demo's history; :func:`record_batch` counts the
verdicts into each :class:`OpenDemo` and returns the blocks of valid samples to store. No Zenoh
here: the live recorder and the file imports (:mod:`skillcell.service.files.pose_import`) share it.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.ingest import tracker_batch as tb
from skillcell.service.node.config import RecorderSection
from skillcell.service.storage.samples import (
    N_COLUMNS,
    PROCESS_LEVEL,
    PROCESS_ON,
    QUALITY,
    QW,
    QX,
    QY,
    QZ,
    T,
    X,
    Y,
    Z,
)
from skillcell.service.storage.store import SampleBlock

if TYPE_CHECKING:
    from skillcell.service.node.context import Request

MAX_GAPS_LISTED = 50
PROTOBUF_ENCODING = codec.encoding_for(pb.TrackerSample)


@dataclass
class OpenDemo:
    """A demonstration being recorded: its counts, time line, gaps and quality (the recorder's
    writer thread owns it; a file import keeps one per channel)."""

    demo_id: int
    skill: str
    tool: str
    limits: RecorderSection
    slot: int = 0  # index of this recording in the writer's batches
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

    def reject(self, code: int, reason: str) -> None:
        """Count a rejected sample: ``code`` is its tracker_batch reason code, ``reason`` the
        text Demo.quality lists it under."""
        self.reasons[reason] += 1
        if code == tb.DUPLICATE:
            self.n_duplicate += 1
        elif code == tb.OUT_OF_ORDER:
            self.n_out_of_order += 1
        else:
            self.n_invalid += 1

    def keep(self, block: np.ndarray, gaps: list[tuple[float, float]]) -> SampleBlock:
        """Count the valid, checked rows ``block`` (shape (n, N_COLUMNS)) and the gaps before
        them."""
        if self.n_valid == 0:
            self.first_time = float(block[0, T])
        self.last_time = float(block[-1, T])
        first_seq = self.n_valid
        self.n_valid += block.shape[0]
        self.n_missing_orientation += int(np.count_nonzero(np.isnan(block[:, QW])))
        for start, gap in gaps:
            self.n_gaps += 1
            self.max_gap = max(self.max_gap, gap)
            if len(self.gaps) < MAX_GAPS_LISTED:
                self.gaps.append((start, gap))
        return SampleBlock(self.demo_id, first_seq, block)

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


@dataclass
class PendingSamples:
    """Samples taken from the FIFO, not yet checked: raw payloads in arrival order."""

    slots: list[int] = field(default_factory=list)
    payloads: list[bytes] = field(default_factory=list)
    encodings: dict[int, str] = field(default_factory=dict)  # index → text, when not fast

    def __len__(self) -> int:
        return len(self.payloads)


@dataclass
class CheckedSamples:
    """A batch after :func:`check_batch`: per-sample verdicts in arrival order."""

    values: np.ndarray  # shape (n, N_COLUMNS): rows, quaternions normalized, NaN for absent
    reasons: np.ndarray  # shape (n,), int8: tracker_batch reason codes, 0 = valid
    previous: np.ndarray  # shape (n,): previous valid time for a sample after a gap, else NaN
    errors: dict[int, str]  # index → decoder message for undecodable payloads


def _fill_row(row: np.ndarray, sample: pb.TrackerSample) -> int:
    """One decoded message into a batch row; its flags."""
    row[:] = 0.0
    row[T] = sample.time
    flags = 0
    if sample.HasField("position"):
        p = sample.position
        row[X], row[Y], row[Z] = p.x, p.y, p.z
        flags |= tb.HAS_POSITION
    if sample.HasField("orientation"):
        q = sample.orientation
        row[QX], row[QY], row[QZ], row[QW] = q.x, q.y, q.z, q.w
        flags |= tb.HAS_ORIENTATION
    if sample.HasField("quality"):
        row[QUALITY] = sample.quality
        flags |= tb.HAS_QUALITY
    if sample.HasField("process_on"):
        row[PROCESS_ON] = 1.0 if sample.process_on else 0.0
        flags |= tb.HAS_PROCESS_ON
    if sample.HasField("process_level"):
        row[PROCESS_LEVEL] = sample.process_level
        flags |= tb.HAS_PROCESS_LEVEL
    return flags


def check_batch(
    pending: PendingSamples, recordings: list[OpenDemo | None], limits: RecorderSection
) -> CheckedSamples:
    """Decode and check ``pending`` against each recording's history (advanced in place only
    through the returned verdicts: see :func:`record_batch`)."""
    n = len(pending)
    lengths = np.fromiter(map(len, pending.payloads), dtype=np.int64, count=n)
    offsets = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    buffer = np.frombuffer(b"".join(pending.payloads), dtype=np.uint8)
    values = np.empty((n, N_COLUMNS))
    flags = np.empty(n, dtype=np.uint8)
    tb.decode_samples(buffer, offsets, values, flags)
    errors: dict[int, str] = {}
    fallback = set(pending.encodings) | set(np.flatnonzero(flags & tb.FALLBACK).tolist())
    for i in sorted(fallback):
        encoding = pending.encodings.get(i, PROTOBUF_ENCODING)
        try:
            sample = codec.decode(pending.payloads[i], encoding, pb.TrackerSample)
        except codec.CodecError as exc:
            flags[i] = tb.UNDECODABLE
            errors[i] = str(exc)
            continue
        flags[i] = _fill_row(values[i], sample)
    last_time = np.zeros(len(recordings))
    n_valid = np.zeros(len(recordings), dtype=np.int64)
    for slot, recording in enumerate(recordings):
        if recording is not None and recording.n_valid:
            last_time[slot], n_valid[slot] = recording.last_time, recording.n_valid
    reasons = np.empty(n, dtype=np.int8)
    previous = np.empty(n)
    tb.check_samples(
        values,
        flags,
        np.asarray(pending.slots, dtype=np.int64),
        last_time,
        n_valid,
        float(limits.max_position_m),
        limits.gap_factor / limits.nominal_rate_hz,
        float(limits.max_gap_s),
        reasons,
        previous,
    )
    return CheckedSamples(values, reasons, previous, errors)


def record_batch(
    pending: PendingSamples,
    checked: CheckedSamples,
    recordings: list[OpenDemo | None],
    limits: RecorderSection,
) -> tuple[list[SampleBlock], list[tuple[OpenDemo, str]]]:
    """Count a checked batch into its recordings; the blocks of valid samples to write (one
    per recording) and the rejections in arrival order (recording, reason for the Event)."""
    slots = np.asarray(pending.slots, dtype=np.int64)
    rejections: list[tuple[OpenDemo, str]] = []
    for i in np.flatnonzero(checked.reasons).tolist():
        recording = recordings[slots[i]]
        assert recording is not None
        code = int(checked.reasons[i])
        reason = tb.reason_text(code, limits.max_position_m, limits.max_gap_s)
        recording.reject(code, reason)
        if code == tb.UNDECODED:
            reason = f"{reason}: {checked.errors[i]}"
        rejections.append((recording, reason))
    counts = np.bincount(slots, minlength=len(recordings))
    valid = np.flatnonzero(checked.reasons == tb.VALID)
    by_slot = valid[np.argsort(slots[valid], kind="stable")]
    bounds = np.cumsum(np.bincount(slots[valid], minlength=len(recordings)))
    blocks: list[SampleBlock] = []
    for slot in np.flatnonzero(counts).tolist():
        recording = recordings[slot]
        assert recording is not None
        recording.n_received += int(counts[slot])
        rows = by_slot[(bounds[slot - 1] if slot else 0) : bounds[slot]]
        if not rows.size:
            continue
        previous = checked.previous[rows]
        gaps = [
            (float(previous[j]), float(checked.values[rows[j], T] - previous[j]))
            for j in np.flatnonzero(~np.isnan(previous)).tolist()
        ]
        blocks.append(recording.keep(checked.values[rows], gaps))
    return blocks, rejections
