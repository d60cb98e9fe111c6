"""A set with one foreign demonstration, recorded and learned through the service.

The demonstrations are published as tracker samples and recorded by the service's recorder; the
learn request names no task, so the key-point cluster count comes from the data. The reply, the
Events, the stored skill and ``skillcell skills show`` all name the outlier, and the key points
belong to the demos they were learned from.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
import zenoh

from harness.running import Running, publish
from skillcell.learning.corpus import generate_set
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.cli import main

SKILL = "curve"


@pytest.fixture(scope="module")
def corpus_set():
    # curve-01: 9 demonstrations at 120 Hz, number 5 another family's shape (planted).
    planted = generate_set("curve", 1)
    assert planted.outlier == 5 and planted.variations[5].kind == "foreign"
    return planted


def record(cell: Running, demos) -> list[int]:
    ids = []
    for demo in demos:
        start = cell.client.record(pb.RecordRequest.START, tool="pen", skill=SKILL)
        assert start.accepted
        payloads = [
            pb.TrackerSample(
                time=float(t), position=pb.Vector3(x=p[0], y=p[1], z=p[2])
            ).SerializeToString()
            for t, p in zip(demo.times, demo.positions, strict=True)
        ]
        publish(cell.session, cell.ctx.keys.tracker_pose("pen"), payloads)
        stop = cell.client.record(pb.RecordRequest.STOP, tool="pen", end_time=float(demo.times[-1]))
        assert stop.state == pb.COMPLETE and stop.demo.n_samples == len(demo.times)
        ids.append(stop.demo_id)
    return ids


def test_a_foreign_demo_is_named_in_the_reply_events_store_and_skills_show(
    running: Running,
    corpus_set,
    capsys,
):
    ids = record(running, corpus_set.demos)
    outlier_id = ids[corpus_set.outlier]
    used_ids = [i for i in ids if i != outlier_id]
    events: list[pb.Event] = []
    lock = threading.Lock()
    finished = threading.Event()

    def on_event(sample: zenoh.Sample) -> None:
        event = pb.Event()
        event.ParseFromString(sample.payload.to_bytes())
        with lock:
            events.append(event)
        if event.kind == "learn.finished":
            finished.set()

    subscriber = running.session.declare_subscriber(running.ctx.keys.events, on_event)
    try:
        reply = running.client.learn(
            SKILL, pb.LearnRequest(options={"run_hmm": "false"}), timeout_s=300
        )
        # Events travel apart from the reply; learn.excluded is published before this one.
        assert finished.wait(timeout=10), "no learn.finished Event"
    finally:
        subscriber.undeclare()

    # The reply: the outlier by id and name with the reason; the rest learned from.
    assert [e.demo_id for e in reply.excluded_demos] == [outlier_id]
    excluded = reply.excluded_demos[0]
    assert excluded.name == f"demo {outlier_id}" and "medoid" in excluded.reason
    assert excluded.distance > 0
    assert list(reply.demo_ids) == ids and list(reply.used_demo_ids) == used_ids
    assert reply.n_demos == len(used_ids) and len(reply.crf.per_demo) == len(used_ids)
    assert reply.n_clusters in (4, 8, 16, 32)  # chosen from the data: no preset named
    assert reply.reference_demo_id == used_ids[reply.reference_demo]
    # Key points are attributed to the demos they were learned from: each demo's last key
    # point is its own last sample (a demo's own duration; the nine durations all differ).
    assert [k.demo_id for k in reply.keypoints] == used_ids
    durations = {i: float(d.times[-1]) for i, d in zip(ids, corpus_set.demos, strict=True)}
    assert len(set(durations.values())) == len(ids)
    for keypoints in reply.keypoints:
        assert keypoints.times[-1] == pytest.approx(durations[keypoints.demo_id], abs=1e-6)

    # The Events: a warning naming the outlier and why; learn.finished with the ids.
    with lock:
        by_kind = {e.kind: e for e in events}
    warning = by_kind["learn.excluded"]
    assert warning.level == pb.Event.WARNING
    assert warning.details["excluded_demo_ids"] == str(outlier_id)
    assert f"demo {outlier_id}" in warning.message and "medoid" in warning.message
    done = by_kind["learn.finished"]
    assert done.details["excluded_demo_ids"] == str(outlier_id)
    assert done.details["used_demo_ids"] == ",".join(map(str, used_ids))

    # The stored skill: its report has the exclusion, as the library serves it.
    record_ = running.ctx.store.get_skill(SKILL)
    assert [(e.index, e.name) for e in record_.report.excluded_demos] == [
        (corpus_set.outlier, f"demo {outlier_id}")
    ]
    served = running.client.skill(SKILL).report
    assert [e.demo_id for e in served.excluded_demos] == [outlier_id]
    assert list(served.used_demo_ids) == used_ids
    assert [k.demo_id for k in served.keypoints] == used_ids

    # `skillcell skills show` prints it.
    endpoint = running.ctx.config.zenoh.listen[0]
    capsys.readouterr()
    assert main(["skills", "show", SKILL, "--connect", endpoint]) == 0
    shown = capsys.readouterr().out
    assert f"excluded demo {outlier_id} (demo {outlier_id}" in shown
    assert f"learned from {', '.join(map(str, used_ids))}" in shown
    assert np.isfinite(served.crf.mean)
