"""The recorder's batch path against the protobuf runtime and the per-sample rules it replaces.

``tracker_batch.decode_samples`` must read exactly what the protobuf runtime reads, or hand the
payload back (FALLBACK); ``check_batch`` + ``record_batch`` over arbitrary batch splits must give
the same verdicts, rows, counters and gaps as checking one sample at a time with the rules below
(the recorder's rules before batching, kept here as the specification).
"""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.ingest import tracker_batch as tb
from skillcell.service.ingest.batches import OpenDemo, PendingSamples, check_batch, record_batch
from skillcell.service.node.config import RecorderSection
from skillcell.service.storage.samples import N_COLUMNS

LIMITS = RecorderSection()
PROTOBUF = codec.encoding_for(pb.TrackerSample)

special = st.sampled_from(
    [0.0, -0.0, 1e-4, 0.3, -2.5, 99.99, 1e4, 1e200, math.nan, math.inf, -math.inf, 5e-324]
)
floats = st.one_of(special, st.floats(allow_nan=True, allow_infinity=True))


@st.composite
def tracker_samples(draw, times=floats, coords=floats) -> pb.TrackerSample:
    sample = pb.TrackerSample(time=draw(times))
    if draw(st.booleans()):
        sample.tool = draw(st.one_of(st.text(max_size=8), st.sampled_from(["pen", "t001"])))
    if draw(st.integers(0, 9)):  # mostly with a position
        sample.position.CopyFrom(pb.Vector3(x=draw(coords), y=draw(coords), z=draw(coords)))
    if draw(st.booleans()):
        components = draw(
            st.one_of(
                st.lists(coords, min_size=4, max_size=4),
                st.just([0.0, 0.0, 0.0, 1.0]),
                st.just([0.0] * 4),
            )
        )
        sample.orientation.CopyFrom(pb.Quaternion(**dict(zip("xyzw", components, strict=True))))
    if draw(st.booleans()):
        sample.quality = draw(floats)
    if draw(st.booleans()):
        sample.process_on = draw(st.booleans())
    if draw(st.booleans()):
        sample.process_level = draw(st.one_of(st.sampled_from([0.0, 0.5, 1.0, 1.5]), floats))
    sample.sequence = draw(st.integers(0, 2**64 - 1))
    return sample


UNKNOWN_FIELDS = [
    b"\x38\x05",  # field 7 (process_on) varint 5: true
    b"\x48\x05",  # field 9 varint
    b"\xa2\x06\x03abc",  # field 100 length-delimited
    b"\x3d\x01\x02\x03\x04",  # field 7 fixed32: the wrong wire type
    b"\x41" + struct.pack("<d", 1.5),  # field 8 (process_level) fixed64
    b"\x4d\x01\x02\x03\x04",  # field 9 fixed32
    b"\x1a\x05\x20\x01\x09\x00\x00",  # position with an unknown field, truncated
    b"\x0a\x01x",  # time with the wrong wire type
    b"\x43\x44",  # a group (wire type 3/4)
    b"\x00",  # field number 0
    b"\xf8\xff\xff\xff\x0f\x01",  # field number beyond 2**29 - 1
]


@st.composite
def payloads(draw) -> bytes:
    data = draw(tracker_samples()).SerializeToString()
    mutation = draw(st.integers(0, 6))
    if mutation == 1 and data:
        data = data[: draw(st.integers(0, len(data) - 1))]
    elif mutation == 2 and data:
        i = draw(st.integers(0, len(data) - 1))
        data = data[:i] + bytes([draw(st.integers(0, 255))]) + data[i + 1 :]
    elif mutation == 3:  # two messages back to back: protobuf merges them
        data += draw(tracker_samples()).SerializeToString()
    elif mutation == 4:
        i = draw(st.integers(0, len(data)))
        data = data[:i] + draw(st.sampled_from(UNKNOWN_FIELDS)) + data[i:]
    elif mutation == 5:
        data = draw(st.binary(max_size=40))
    return data


def decode_one(data: bytes) -> tuple[np.ndarray, int]:
    buffer = np.frombuffer(data, dtype=np.uint8)
    values = np.full((1, N_COLUMNS), 7.0)
    flags = np.zeros(1, dtype=np.uint8)
    tb.decode_samples(buffer, np.array([0, len(data)], dtype=np.int64), values, flags)
    return values[0], int(flags[0])


def same_float(a: float, b: float) -> bool:
    """Equal bit patterns, any NaN equal to any NaN."""
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return struct.pack("<d", a) == struct.pack("<d", b)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(payloads())
def test_decoder_reads_what_protobuf_reads_or_falls_back(data: bytes):
    values, flags = decode_one(data)
    message = pb.TrackerSample()
    try:
        message.ParseFromString(data)
    except Exception:  # the runtime refuses it: the decoder must not have accepted it
        assert flags & tb.FALLBACK, f"decoder accepted a payload protobuf refuses: {data!r}"
        return
    if flags & tb.FALLBACK:
        return
    assert bool(flags & tb.HAS_POSITION) == message.HasField("position")
    assert bool(flags & tb.HAS_ORIENTATION) == message.HasField("orientation")
    assert bool(flags & tb.HAS_QUALITY) == message.HasField("quality")
    assert bool(flags & tb.HAS_PROCESS_ON) == message.HasField("process_on")
    assert bool(flags & tb.HAS_PROCESS_LEVEL) == message.HasField("process_level")
    p, q = message.position, message.orientation
    expected = [message.time, p.x, p.y, p.z, q.x, q.y, q.z, q.w, message.quality]
    expected += [float(message.process_on), message.process_level]
    for column, value in enumerate(expected):
        assert same_float(values[column], value), (column, values[column], value, data)


@settings(max_examples=200, deadline=None)
@given(tracker_samples())
def test_decoder_handles_the_usual_encoding_itself(sample: pb.TrackerSample):
    """Canonical payloads with an ASCII tool name never take the slow path."""
    if not sample.tool.isascii():
        sample.tool = "pen"
    _, flags = decode_one(sample.SerializeToString())
    assert not flags & tb.FALLBACK


# ------------------------------------------------------------------ per-sample specification


class ReferenceRecording:
    """The recorder's rules one sample at a time (the behaviour before batching)."""

    def __init__(self) -> None:
        self.n_valid = 0
        self.last_time = math.nan
        self.first_time = math.nan
        self.rows: list[list[float]] = []
        self.reasons: list[str] = []
        self.gaps: list[tuple[float, float]] = []
        self.n_received = 0

    def accept(self, sample: pb.TrackerSample | None) -> None:
        self.n_received += 1
        if sample is None:
            self.reasons.append("undecodable payload")
            return
        reason, row = self.check(sample)
        if reason:
            self.reasons.append(reason)
            return
        if self.n_valid:
            dt = sample.time - self.last_time
            if dt > LIMITS.gap_factor / LIMITS.nominal_rate_hz:
                self.gaps.append((self.last_time, dt))
        else:
            self.first_time = sample.time
        self.last_time = sample.time
        self.n_valid += 1
        self.rows.append(row)

    def check(self, sample: pb.TrackerSample) -> tuple[str, list[float]]:
        t = sample.time
        if not math.isfinite(t):
            return "non-finite time stamp", []
        if abs(t) > 1e10:
            return "time stamp out of range (beyond 1e10 s)", []
        if not sample.HasField("position"):
            return "missing position", []
        p = sample.position
        x, y, z = p.x, p.y, p.z
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            return "non-finite position", []
        if math.sqrt(x * x + y * y + z * z) >= LIMITS.max_position_m:
            return f"position beyond {LIMITS.max_position_m:g} m (wrong units?)", []
        quat = [math.nan] * 4
        if sample.HasField("orientation"):
            q = sample.orientation
            norm = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
            if not math.isfinite(norm):
                return "non-finite orientation", []
            if norm < 1e-3:
                return "zero quaternion", []
            quat = [q.x / norm, q.y / norm, q.z / norm, q.w / norm]
        if sample.HasField("quality") and not math.isfinite(sample.quality):
            return "non-finite quality", []
        level = sample.process_level if sample.HasField("process_level") else math.nan
        if sample.HasField("process_level"):
            if not math.isfinite(level):
                return "non-finite process level", []
            if not 0.0 <= level <= 1.0:
                return "process level outside 0..1", []
        if self.n_valid:
            dt = t - self.last_time
            if dt == 0:
                return "duplicate time stamp", []
            if dt < 0:
                return "time stamp before the previous sample", []
            if dt > LIMITS.max_gap_s:
                return f"time stamp more than {LIMITS.max_gap_s:g} s after the previous sample", []
        quality = sample.quality if sample.HasField("quality") else math.nan
        on = float(sample.process_on) if sample.HasField("process_on") else math.nan
        return "", [t, x, y, z, *quat, quality, on, level]


stream_times = st.one_of(
    st.sampled_from(
        [0.0, 0.01, 0.02, 0.03, 0.05, 0.5, 0.51, -1.0, math.nan, math.inf, 1e308, 1e10, 70.0]
    ),
    st.floats(-10, 10),
)
# Mostly plausible coordinates, so that most samples reach the time checks.
stream_coords = st.one_of(st.floats(-2, 2), st.floats(-2, 2), st.floats(-2, 2), special)


@st.composite
def streams(draw) -> tuple[list[tuple[int, bytes, str]], list[int]]:
    """Samples of up to 3 tools in arrival order (tool, payload, encoding) and batch cuts."""
    items = []
    for _ in range(draw(st.integers(1, 40))):
        tool = draw(st.integers(0, 2))
        kind = draw(st.integers(0, 9))
        sample = draw(tracker_samples(stream_times, stream_coords))
        if kind == 0:
            items.append((tool, draw(payloads()), PROTOBUF))
        elif kind == 1:
            items.append((tool, codec.encode(sample, codec.WireFormat.JSON)[0], codec.JSON))
        elif kind == 2:
            encoding = draw(
                st.sampled_from(
                    ["text/plain", "application/protobuf;skillcell.v1.JointState", "zenoh/bytes"]
                )
            )
            items.append((tool, sample.SerializeToString(), encoding))
        else:
            items.append((tool, sample.SerializeToString(), PROTOBUF))
    cuts = sorted(set(draw(st.lists(st.integers(0, len(items)), max_size=4))))
    return items, cuts


def reference_decode(payload: bytes, encoding: str) -> pb.TrackerSample | None:
    try:
        return codec.decode(payload, encoding, pb.TrackerSample)
    except codec.CodecError:
        return None


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(streams())
def test_batches_give_the_per_sample_verdicts_rows_and_gaps(stream):
    items, cuts = stream
    reference = [ReferenceRecording() for _ in range(3)]
    for tool, payload, encoding in items:
        reference[tool].accept(reference_decode(payload, encoding))

    recordings: list[OpenDemo | None] = [
        OpenDemo(demo_id=10 + i, skill="s", tool=f"t{i}", limits=LIMITS, slot=i) for i in range(3)
    ]
    rows: dict[int, list[Any]] = {i: [] for i in range(3)}
    reasons: dict[int, list[str]] = {i: [] for i in range(3)}
    for lo, hi in zip([0, *cuts], [*cuts, len(items)], strict=True):
        if lo == hi:
            continue
        pending = PendingSamples()
        for i, (tool, payload, encoding) in enumerate(items[lo:hi]):
            pending.slots.append(tool)
            pending.payloads.append(payload)
            if encoding != PROTOBUF:
                pending.encodings[i] = encoding
        checked = check_batch(pending, recordings, LIMITS)
        blocks, rejections = record_batch(pending, checked, recordings, LIMITS)
        for block in blocks:
            slot = block.demo_id - 10
            assert block.first_seq == len(rows[slot])
            rows[slot].extend(block.data.tolist())
        for recording, reason in rejections:
            reasons[recording.slot].append(
                reason.split(": ")[0] if reason.startswith("undecodable payload") else reason
            )

    for i, expected in enumerate(reference):
        recording = recordings[i]
        assert recording is not None
        assert reasons[i] == expected.reasons
        assert len(rows[i]) == len(expected.rows) == recording.n_valid
        for got, want in zip(rows[i], expected.rows, strict=True):
            assert all(same_float(a, b) for a, b in zip(got, want, strict=True)), (got, want)
        assert recording.n_received == expected.n_received
        assert recording.gaps == expected.gaps
        assert recording.n_gaps == len(expected.gaps)
        assert recording.max_gap == max([g for _, g in expected.gaps], default=0.0)
        assert recording.n_rejected == len(expected.reasons)
        assert recording.n_duplicate == expected.reasons.count("duplicate time stamp")
        assert recording.n_out_of_order == expected.reasons.count(
            "time stamp before the previous sample"
        )
        assert recording.n_missing_orientation == sum(math.isnan(r[7]) for r in expected.rows)
        if expected.n_valid:
            assert (recording.first_time, recording.last_time) == (
                expected.first_time,
                expected.last_time,
            )


def test_state_carries_across_batches_duplicates_and_the_gap_boundary():
    """dt == gap threshold (0.03 s) is no gap; a duplicate of the last sample of the previous
    batch is caught; the quaternion is stored normalized, an absent one as NaN."""
    recording = OpenDemo(demo_id=1, skill="s", tool="pen", limits=LIMITS)
    kept: list[list[float]] = []
    batches = [
        [pb.TrackerSample(time=0.0, position=pb.Vector3(x=0.1), orientation=pb.Quaternion(w=2.0))],
        [
            pb.TrackerSample(time=0.0, position=pb.Vector3(x=0.1)),  # duplicate
            pb.TrackerSample(time=0.03, position=pb.Vector3(x=0.1)),  # dt == threshold
            pb.TrackerSample(time=0.0601, position=pb.Vector3(x=0.1)),
        ],  # gap
    ]
    for samples in batches:
        pending = PendingSamples(
            slots=[0] * len(samples), payloads=[s.SerializeToString() for s in samples]
        )
        checked = check_batch(pending, [recording], LIMITS)
        blocks, rejections = record_batch(pending, checked, [recording], LIMITS)
        kept.extend(row for block in blocks for row in block.data.tolist())
    assert [reason for _, reason in rejections] == ["duplicate time stamp"]
    assert [row[0] for row in kept] == [0.0, 0.03, 0.0601]
    assert kept[0][4:8] == [0.0, 0.0, 0.0, 1.0] and math.isnan(kept[1][7])
    assert recording.gaps == [(0.03, 0.0601 - 0.03)]
    assert (recording.n_received, recording.n_valid, recording.n_missing_orientation) == (4, 3, 2)
