"""Tracker streams with occlusion gaps, bursts, jitter, clock jumps back, duplicates, garbage.

Hypothesis builds a stream; an independent model of the recorder's rules (valid = finite, within
range, time strictly after the last valid sample) says which samples must be kept and how many of
each anomaly the demo's quality must count. The stream goes over real Zenoh to a real service
(in process, loopback, SQLite); the stored demo must hold exactly the valid samples, in order.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from harness.cases import PROPERTY_SETTINGS, report_cases
from harness.inprocess import InProcessService, loopback_config
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.ingest.recorder import Recorder
from skillcell.service.learner.component import Learner
from skillcell.service.library.component import Library

pytestmark = pytest.mark.integration

NOMINAL_DT = 0.01
GAP_S = 3.0 / 100.0  # recorder defaults: gap_factor / nominal_rate_hz, computed the same way


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[InProcessService]:
    data = tmp_path_factory.mktemp("tracker") / "data"
    config = loopback_config(Path(data), recorder={"stop_grace_s": 0.2})
    with InProcessService(config, [Recorder, Library, Learner]) as service:
        yield service


@dataclass
class Expected:
    times: list[float]
    duplicates: int = 0
    out_of_order: int = 0
    invalid: int = 0
    gaps: int = 0


STEPS = st.sampled_from(
    ["normal", "jitter", "gap", "burst", "back", "duplicate", "nan", "far", "garbage", "zero_quat"]
)


@st.composite
def streams(draw: st.DrawFn) -> list[tuple[str, float]]:
    """(kind, time) events; the clock runs on between them, jumps back on "back"."""
    t = draw(st.floats(0.0, 1e6))
    events = []
    for kind in draw(st.lists(STEPS, min_size=1, max_size=60)):
        if kind == "normal":
            t += NOMINAL_DT
        elif kind == "jitter":
            t += draw(st.floats(0.002, 0.025))
        elif kind == "gap":
            t += draw(st.floats(0.05, 2.0))
        elif kind == "burst":
            t += 1e-6
        elif kind == "back":
            t -= draw(st.floats(1e-4, 5.0))
        events.append((kind, t))
    return events


def expected_of(events: list[tuple[str, float]]) -> Expected:
    expected = Expected(times=[])
    for kind, t in events:
        if kind in ("nan", "far", "garbage", "zero_quat"):
            expected.invalid += 1
            continue
        if expected.times:
            dt = t - expected.times[-1]
            if kind == "duplicate" or dt == 0:
                expected.duplicates += 1
                continue
            if dt < 0:
                expected.out_of_order += 1
                continue
            if dt > GAP_S:
                expected.gaps += 1
        expected.times.append(t)
    return expected


def payload_of(kind: str, t: float) -> bytes:
    if kind == "garbage":
        return b"\x0a\xff\x01 not a tracker sample"
    position = pb.Vector3(x=0.1, y=0.2, z=1e5 if kind == "far" else 0.3)
    sample = pb.TrackerSample(time=math.nan if kind == "nan" else t, position=position)
    if kind == "zero_quat":
        sample.orientation.CopyFrom(pb.Quaternion())
    return sample.SerializeToString()


def test_every_valid_sample_is_kept_and_every_anomaly_counted(cell: InProcessService):
    client, keys = cell.client, cell.keys
    tally = Counter()
    runs = [0]

    @settings(PROPERTY_SETTINGS, max_examples=max(20, PROPERTY_SETTINGS.max_examples // 5))
    @given(events=streams())
    def prop(events: list[tuple[str, float]]) -> None:
        runs[0] += 1
        tool = f"t{runs[0]}"
        # Resolve "duplicate" against the model's last valid time, as the payloads will be.
        resolved, last = [], None
        for kind, t in events:
            if kind == "duplicate" and last is None:
                kind = "normal"
            t_sent = last if kind == "duplicate" else t
            resolved.append((kind, t_sent))
            probe = expected_of(resolved)
            last = probe.times[-1] if probe.times else None
        expected = expected_of(resolved)
        start = client.record(pb.RecordRequest.START, tool=tool, skill="stream")
        publisher = cell.session.declare_publisher(
            keys.tracker_pose(tool), congestion_control=zenoh.CongestionControl.BLOCK
        )
        for kind, t in resolved:
            publisher.put(payload_of(kind, t))
        publisher.undeclare()
        end_time = expected.times[-1] if expected.times else 0.0
        stop = client.record(pb.RecordRequest.STOP, tool=tool, end_time=end_time)
        quality = stop.demo.quality
        assert quality.n_received == len(resolved)
        assert stop.demo.n_samples == len(expected.times)
        assert quality.n_duplicate == expected.duplicates
        assert quality.n_out_of_order == expected.out_of_order
        assert quality.n_invalid == expected.invalid
        assert quality.n_gaps == expected.gaps
        if len(expected.times) >= 2:
            assert stop.state == pb.COMPLETE
            stored = cell.ctx.store.load_demonstration(start.demo_id)
            np.testing.assert_array_equal(
                stored.times, np.array(expected.times) - expected.times[0]
            )
        else:
            assert stop.state == pb.INCOMPLETE
        tally.update(kind for kind, _ in resolved)
        tally["samples"] += len(resolved)

    prop()
    report_cases("tracker.streams", runs[0], **dict(tally))
    assert cell.alive()
