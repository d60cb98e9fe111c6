"""Decode and check batches of tracker samples with compiled loops (the recorder's hot path).

The recorder collects raw ``TrackerSample`` payloads for a flush interval and hands them here as
one buffer. :func:`decode_samples` reads the protobuf wire format of the common case (the fields
of ``TrackerSample``, any order, repeated fields merged the way protobuf merges them, unknown
fields skipped) into one row per sample; anything it does not fully understand (a malformed or
truncated payload, a non-ASCII ``tool``, a wire type that does not match the schema, groups,
varints with bits beyond 64) is flagged ``FALLBACK`` and the caller decodes that payload with
the protobuf runtime, so the outcome is always the runtime's. :func:`check_samples` then applies the
recorder's per-sample rules in arrival order, per recording, exactly as one sample at a time
would (same float operations, same order of checks).

numba rather than numpy: both passes are sequential (varints, "strictly after the previous
*valid* sample"), and per-sample Python here cost more than everything else on the path.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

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

# Flags per sample.
HAS_POSITION = np.uint8(1)
HAS_ORIENTATION = np.uint8(2)
HAS_QUALITY = np.uint8(4)
FALLBACK = np.uint8(8)  # decode this payload with the protobuf runtime
UNDECODABLE = np.uint8(16)  # the runtime refused it too (set by the caller)
HAS_PROCESS_ON = np.uint8(32)
HAS_PROCESS_LEVEL = np.uint8(64)

MAX_FIELD_NUMBER = (1 << 29) - 1  # protobuf's; larger ones are malformed

# Rejection reasons (0 = valid), in the order the checks run; texts as in Demo.quality.
REASONS = (
    "",
    "non-finite time stamp",
    "missing position",
    "non-finite position",
    "",  # "position beyond <max> m (wrong units?)": the text names the configured limit
    "non-finite orientation",
    "zero quaternion",
    "duplicate time stamp",
    "time stamp before the previous sample",
    "undecodable payload",
    "non-finite process level",
    "process level outside 0..1",
    "",  # "time stamp more than <max_gap> s after the previous sample": names the limit
    "time stamp out of range (beyond 1e10 s)",
    "non-finite quality",
)
VALID, BAD_TIME, NO_POSITION, BAD_POSITION, FAR_POSITION = 0, 1, 2, 3, 4
BAD_ORIENTATION, ZERO_QUATERNION, DUPLICATE, OUT_OF_ORDER, UNDECODED = 5, 6, 7, 8, 9
BAD_PROCESS_LEVEL, PROCESS_LEVEL_RANGE = 10, 11
FAR_TIME, TIME_RANGE, BAD_QUALITY = 12, 13, 14
# |t| beyond this is no tracker's clock (Unix time is 1.8e9 s), and every time below it is an
# MCAP time (2**64 ns = 1.8e10 s): a stored sample can never overflow an export.
MAX_TIME_S = 1e10


def reason_text(code: int, max_position_m: float, max_gap_s: float = math.inf) -> str:
    if code == FAR_POSITION:
        return f"position beyond {max_position_m:g} m (wrong units?)"
    if code == FAR_TIME:
        return f"time stamp more than {max_gap_s:g} s after the previous sample"
    return REASONS[code]


@njit(cache=True, nogil=True)
def _varint(buf, pos, end):
    """(value, next position); next position -1 when malformed.

    Up to 10 bytes; a 10th byte above 1 (bits beyond 64) is left to the runtime.
    """
    value = np.uint64(0)
    shift = np.uint64(0)
    for i in range(10):
        if pos >= end:
            return value, -1
        byte = np.uint64(buf[pos])
        pos += 1
        if i == 9 and byte > np.uint64(1):
            return value, -1
        value |= (byte & np.uint64(0x7F)) << shift
        if byte < np.uint64(0x80):
            return value, pos
        shift += np.uint64(7)
    return value, -1


@njit(cache=True, nogil=True)
def _double(buf, pos):
    return buf[pos : pos + 8].view(np.float64)[0]


@njit(cache=True, nogil=True)
def _skip(buf, pos, end, wire_type):
    """Position after an unknown field's value, or -1."""
    if wire_type == 0:
        _, pos = _varint(buf, pos, end)
        return pos
    if wire_type == 1:
        return pos + 8 if pos + 8 <= end else -1
    if wire_type == 5:
        return pos + 4 if pos + 4 <= end else -1
    if wire_type == 2:
        length, pos = _varint(buf, pos, end)
        if pos < 0 or length > np.uint64(end - pos):
            return -1
        return pos + np.int64(length)
    return -1  # groups (3, 4) and invalid wire types


@njit(cache=True, nogil=True)
def _doubles(buf, pos, end, row, first_column, n_fields):
    """Merge a Vector3/Quaternion (double fields 1..n_fields) into row; False if not plain."""
    while pos < end:
        tag, pos = _varint(buf, pos, end)
        if pos < 0:
            return False
        field = np.int64(tag >> np.uint64(3))
        wire_type = np.int64(tag & np.uint64(7))
        if field == 0 or field > MAX_FIELD_NUMBER:
            return False
        if 1 <= field <= n_fields:
            if wire_type != 1 or pos + 8 > end:
                return False
            row[first_column + field - 1] = _double(buf, pos)
            pos += 8
        else:
            pos = _skip(buf, pos, end, wire_type)
            if pos < 0:
                return False
    return pos == end


@njit(cache=True, nogil=True)
def _decode_one(buf, pos, end, row):
    """Decode one TrackerSample into row; its flags (FALLBACK when not understood)."""
    flags = np.uint8(0)
    while pos < end:
        tag, pos = _varint(buf, pos, end)
        if pos < 0:
            return FALLBACK
        field = np.int64(tag >> np.uint64(3))
        wire_type = np.int64(tag & np.uint64(7))
        if field == 1 or field == 5 or field == 8:  # time, quality, process level: double
            if wire_type != 1 or pos + 8 > end:
                return FALLBACK
            if field == 1:
                row[T] = _double(buf, pos)
            elif field == 5:
                row[QUALITY] = _double(buf, pos)
                flags |= HAS_QUALITY
            else:
                row[PROCESS_LEVEL] = _double(buf, pos)
                flags |= HAS_PROCESS_LEVEL
            pos += 8
        elif 2 <= field <= 4:  # tool (string), position, orientation (messages)
            if wire_type != 2:
                return FALLBACK
            length, pos = _varint(buf, pos, end)
            if pos < 0 or length > np.uint64(end - pos):
                return FALLBACK
            stop = pos + np.int64(length)
            if field == 2:
                for i in range(pos, stop):  # UTF-8 validation is the runtime's business
                    if buf[i] >= 0x80:
                        return FALLBACK
            elif field == 3:
                if not _doubles(buf, pos, stop, row, X, 3):
                    return FALLBACK
                flags |= HAS_POSITION
            else:
                if not _doubles(buf, pos, stop, row, QX, 4):
                    return FALLBACK
                flags |= HAS_ORIENTATION
            pos = stop
        elif field == 6 or field == 7:  # sequence (uint64, informative), process on (bool)
            if wire_type != 0:
                return FALLBACK
            value, pos = _varint(buf, pos, end)
            if pos < 0:
                return FALLBACK
            if field == 7:
                row[PROCESS_ON] = 1.0 if value != np.uint64(0) else 0.0
                flags |= HAS_PROCESS_ON
        elif field == 0 or field > MAX_FIELD_NUMBER:
            return FALLBACK
        else:
            pos = _skip(buf, pos, end, wire_type)
            if pos < 0:
                return FALLBACK
    return flags


@njit(cache=True, nogil=True)
def decode_samples(buf, offsets, values, flags):
    """Decode ``len(offsets) - 1`` concatenated TrackerSample payloads.

    Parameters
    ----------
    buf : array, shape (n_bytes,), uint8
        The payloads, back to back.
    offsets : array, shape (n_samples + 1,), int64
        Payload i is ``buf[offsets[i]:offsets[i + 1]]``.
    values : array, shape (n_samples, N_COLUMNS), float64
        Output rows (``samples.COLUMNS``); absent fields are 0.
    flags : array, shape (n_samples,), uint8
        Output: HAS_POSITION | HAS_ORIENTATION | HAS_QUALITY | HAS_PROCESS_ON |
        HAS_PROCESS_LEVEL, or FALLBACK.
    """
    for i in range(offsets.shape[0] - 1):
        row = values[i]
        row[:] = 0.0
        flags[i] = _decode_one(buf, offsets[i], offsets[i + 1], row)


@njit(cache=True, nogil=True)
def check_samples(
    values, flags, slots, last_time, n_valid, max_position, gap_threshold, max_gap, reasons,
    previous,
):  # fmt: skip
    """The recorder's checks, sample by sample in arrival order, per recording slot.

    Parameters
    ----------
    values : array, shape (n_samples, N_COLUMNS), float64
        Decoded rows; for valid rows the quaternion is normalized in place, and set to NaN
        when the sample has none (the store's "absent"); absent quality and process fields
        become NaN.
    flags : array, shape (n_samples,), uint8
        From :func:`decode_samples` (UNDECODABLE rows are rejected as undecodable).
    slots : array, shape (n_samples,), int64
        The recording (0..n_recordings-1) each sample belongs to.
    last_time, n_valid : arrays, shape (n_recordings,)
        Each recording's last valid time and count of valid samples; updated in place.
    max_position : float
        Positions with ``|p| >= max_position`` are rejected (wrong units).
    gap_threshold : float
        A valid sample more than this after the previous valid one is a gap.
    max_gap : float
        A sample more than this after the previous valid one is implausible: rejected on its
        own (the recording's clock stays where it was, so the valid samples after it pass).
    reasons : array, shape (n_samples,), int8
        Output: 0 for a valid sample, else the first failed check (see ``REASONS``).
    previous : array, shape (n_samples,), float64
        Output: for a valid sample after a gap, the previous valid time; NaN otherwise.
    """
    for i in range(values.shape[0]):
        row = values[i]
        previous[i] = np.nan
        flag = flags[i]
        reasons[i] = _check_one(row, flag, last_time, n_valid, slots[i], max_position, max_gap)
        if reasons[i] != VALID:
            continue
        slot = slots[i]
        t = row[T]
        if n_valid[slot] and t - last_time[slot] > gap_threshold:
            previous[i] = last_time[slot]
        last_time[slot] = t
        n_valid[slot] += 1
        if not flag & HAS_QUALITY:
            row[QUALITY] = np.nan
        if not flag & HAS_PROCESS_ON:
            row[PROCESS_ON] = np.nan
        if not flag & HAS_PROCESS_LEVEL:
            row[PROCESS_LEVEL] = np.nan


@njit(cache=True, nogil=True)
def _check_one(row, flag, last_time, n_valid, slot, max_position, max_gap):
    if flag & UNDECODABLE:
        return UNDECODED
    t = row[T]
    if not math.isfinite(t):
        return BAD_TIME
    if abs(t) > MAX_TIME_S:
        return TIME_RANGE
    if not flag & HAS_POSITION:
        return NO_POSITION
    x, y, z = row[X], row[Y], row[Z]
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        return BAD_POSITION
    if math.sqrt(x * x + y * y + z * z) >= max_position:
        return FAR_POSITION
    qx, qy, qz, qw = row[QX], row[QY], row[QZ], row[QW]
    norm = 1.0
    if flag & HAS_ORIENTATION:
        norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if not math.isfinite(norm):
            return BAD_ORIENTATION
        if norm < 1e-3:
            return ZERO_QUATERNION
    if flag & HAS_QUALITY and not math.isfinite(row[QUALITY]):
        return BAD_QUALITY
    if flag & HAS_PROCESS_LEVEL:
        level = row[PROCESS_LEVEL]
        if not math.isfinite(level):
            return BAD_PROCESS_LEVEL
        if level < 0.0 or level > 1.0:
            return PROCESS_LEVEL_RANGE
    if n_valid[slot]:
        dt = t - last_time[slot]
        if dt == 0:
            return DUPLICATE
        if dt < 0:
            return OUT_OF_ORDER
        if dt > max_gap:
            return FAR_TIME
    if flag & HAS_ORIENTATION:
        row[QX], row[QY], row[QZ], row[QW] = qx / norm, qy / norm, qz / norm, qw / norm
    else:
        row[QX] = row[QY] = row[QZ] = row[QW] = np.nan
    return VALID


def warm_up() -> None:
    """Compile (or load from numba's cache) both passes on a tiny batch."""
    buf = np.frombuffer(b"\x09" + np.float64(1.0).tobytes() + b"\x1a\x00", dtype=np.uint8)
    offsets = np.array([0, buf.shape[0]], dtype=np.int64)
    values = np.zeros((1, N_COLUMNS))
    flags = np.zeros(1, dtype=np.uint8)
    decode_samples(buf, offsets, values, flags)
    check_samples(
        values,
        flags,
        np.zeros(1, dtype=np.int64),
        np.zeros(1),
        np.zeros(1, dtype=np.int64),
        100.0,
        0.03,
        60.0,
        np.zeros(1, dtype=np.int8),
        np.zeros(1),
    )
