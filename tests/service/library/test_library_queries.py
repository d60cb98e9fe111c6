"""The service's queryables over real Zenoh on loopback: replies, encodings, clear errors.

The service runs in this process (a thread) with its own session listening on a random
127.0.0.1 port, multicast scouting off; the client is a second session connected to it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from harness.running import Running, error_of, publish, sample
from harness.seeding import small_skill
from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ClientError
from skillcell.service.node.config import Config
from skillcell.service.node.service import Service
from skillcell.service.node.zenoh_config import free_port

# ------------------------------------------------------------------------------------ recording


def test_recording_counts_bad_samples_and_gaps_and_keeps_valid_ones(running: Running):
    client, keys = running.client, running.ctx.keys
    start = client.record(pb.RecordRequest.START, tool="pen", skill="paint")
    assert start.accepted and start.state == pb.RECORDING
    payloads = [sample(0.00), sample(0.01), sample(0.01)]  # duplicate
    payloads += [sample(0.005)]  # out of order
    payloads += [sample(float("nan")), b"\xff\xfe not protobuf"]  # invalid
    payloads += [sample(0.02, x=1e4)]  # 10 km: wrong units
    payloads += [sample(0.03, orientation=pb.Quaternion())]  # zero quaternion
    payloads += [sample(0.04), sample(0.50), sample(0.51)]  # a 0.46 s gap
    publish(running.session, keys.tracker_pose("pen"), payloads)
    stop = client.record(pb.RecordRequest.STOP, tool="pen", end_time=0.51)
    demo = stop.demo
    assert stop.state == pb.COMPLETE
    assert demo.n_samples == 5
    q = demo.quality
    assert (q.n_received, q.n_duplicate, q.n_out_of_order, q.n_invalid) == (11, 1, 1, 4)
    assert q.n_gaps == 1 and q.max_gap == pytest.approx(0.46)
    assert q.gaps[0].start == pytest.approx(0.04)
    assert q.reasons["undecodable payload"] == 1
    assert q.reasons["zero quaternion"] == 1
    stored = running.ctx.store.load_demonstration(demo.id)
    np.testing.assert_allclose(stored.times, [0.0, 0.01, 0.04, 0.50, 0.51])


def test_several_tools_record_at_once(running: Running):
    client, keys = running.client, running.ctx.keys
    for tool in ("a", "b"):
        client.record(pb.RecordRequest.START, tool=tool, skill="paint")
    publish(running.session, keys.tracker_pose("a"), [sample(i * 0.01) for i in range(30)])
    publish(running.session, keys.tracker_pose("b"), [sample(i * 0.01) for i in range(20)])
    a = client.record(pb.RecordRequest.STOP, tool="a", end_time=0.29)
    b = client.record(pb.RecordRequest.DISCARD, tool="b", end_time=0.19)
    assert (a.demo.n_samples, a.state) == (30, pb.COMPLETE)
    assert (b.demo.n_samples, b.state) == (20, pb.DISCARDED)
    listed = client.demos("paint", state="discarded").demos
    assert [d.id for d in listed] == [b.demo_id]


def test_record_refusals_are_clear(running: Running):
    client = running.client
    with pytest.raises(ClientError, match="not recording") as err:
        client.record(pb.RecordRequest.STOP, tool="pen")
    assert err.value.code == pb.ErrorReply.NOT_FOUND
    client.record(pb.RecordRequest.START, tool="pen", skill="paint")
    with pytest.raises(ClientError, match="already recording") as err:
        client.record(pb.RecordRequest.START, tool="pen", skill="paint")
    assert err.value.code == pb.ErrorReply.BUSY
    with pytest.raises(ClientError, match="invalid skill name"):
        client.record(pb.RecordRequest.START, tool="other", skill="a/b")
    with pytest.raises(ClientError, match="START, STOP or DISCARD"):
        client.record(pb.RecordRequest.ACTION_UNSPECIFIED, tool="pen")
    # Too few samples: the demo is kept but incomplete.
    stop = client.record(pb.RecordRequest.STOP, tool="pen")
    assert stop.state == pb.INCOMPLETE and "too few" in stop.demo.quality.note


# ------------------------------------------------------------------------------------ encodings


def test_bad_payloads_and_encodings_get_clear_error_replies(running: Running):
    keys = running.ctx.keys
    err = error_of(running.raw(keys.record, b"\xff\xff\xff", codec.encoding_for(pb.RecordRequest)))
    assert err.code == pb.ErrorReply.BAD_REQUEST and "not a valid protobuf" in err.message
    reply = running.raw(keys.record, b'{"action": "JUMP"}', codec.JSON)
    err = error_of(reply, codec.WireFormat.JSON)
    assert err.code == pb.ErrorReply.BAD_REQUEST and "JSON" in err.message
    wrong_schema = f"{codec.PROTOBUF};skillcell.v1.LearnRequest"
    err = error_of(running.raw(keys.record, b"", wrong_schema))
    assert "expected a skillcell.v1.RecordRequest" in err.message
    # An unsupported encoding is answered once (not also by the demos/<skill> queryable), in JSON.
    err = error_of(running.raw(keys.record, b"start", "text/plain"), codec.WireFormat.JSON)
    assert err.code == pb.ErrorReply.BAD_REQUEST and "unsupported encoding" in err.message
    err = error_of(running.raw(f"{keys.skills}?encoding=xml"), codec.WireFormat.JSON)
    assert "unsupported encoding" in err.message
    # The service is still fine afterwards.
    assert running.client.status().prefix == keys.prefix


def test_replies_follow_the_request_encoding(running: Running):
    keys = running.ctx.keys
    request = pb.RecordRequest(action=pb.RecordRequest.START, tool="pen", skill="paint")
    payload, encoding = codec.encode(request, codec.WireFormat.JSON)
    reply = running.raw(keys.record, payload, encoding).ok
    assert str(reply.encoding) == codec.JSON
    assert json.loads(reply.payload.to_bytes())["state"] == "RECORDING"
    reply = running.raw(keys.demos).ok
    assert str(reply.encoding) == codec.encoding_for(pb.DemoList)
    listed = codec.decode(reply.payload.to_bytes(), str(reply.encoding), pb.DemoList)
    assert [d.state for d in listed.demos] == [pb.RECORDING]
    assert running.json_client.demos() == listed


# ------------------------------------------------------------------------------------ library


def test_skill_library_versions_trajectories_and_deletes(running: Running):
    store, client = running.ctx.store, running.client
    first = small_skill(40)
    v1 = store.store_skill("paint", first, demo_ids=[1, 2, 3], task="painting")
    v2 = store.store_skill("paint", small_skill(60), demo_ids=[1, 2, 3], task="painting")
    assert (v1, v2) == (1, 2)
    listed = client.skills().skills
    assert [(s.name, s.version, s.n_versions) for s in listed] == [("paint", 2, 2)]
    assert len(client.skills(all_versions=True).skills) == 2
    latest = client.skill("paint")
    assert latest.summary.version == 2 and not latest.HasField("trajectory")
    assert latest.report.crf.mean == pytest.approx(0.9)
    old = client.skill("paint", version=1, trajectory=True)
    assert len(old.trajectory.times) == 40 and len(old.trajectory.positions) == 120
    assert list(old.keypoints.times) == list(first.trajectory.keypoint_times)
    assert client.skill("paint", version=1, trajectory=True) == running.json_client.skill(
        "paint", version=1, trajectory=True
    )
    client.delete_skill("paint", 2)
    assert client.skill("paint").summary.version == 1
    # Versions are never reused.
    assert store.store_skill("paint", small_skill(), demo_ids=[1], task="painting") == 3


def test_unknown_skills_versions_and_demos_are_not_found(running: Running):
    client = running.client
    with pytest.raises(ClientError, match="unknown skill 'nope'") as err:
        client.skill("nope")
    assert err.value.code == pb.ErrorReply.NOT_FOUND
    running.ctx.store.store_skill("paint", small_skill(), demo_ids=[1], task="painting")
    with pytest.raises(ClientError, match="no version 7; versions: 1"):
        client.skill("paint", version=7)
    with pytest.raises(ClientError, match="no demo with id 99"):
        client.delete_demo(99)
    with pytest.raises(ClientError, match="not an integer"):
        client.query(running.ctx.keys.skill("paint"), pb.Skill, params={"version": "two"})
    with pytest.raises(ClientError, match="unknown demo state"):
        client.query(running.ctx.keys.demos, pb.DemoList, params={"state": "lost"})


def test_status_counts_every_error_reply_by_code(running: Running):
    client = running.client
    before = dict(client.status().counters)
    for _ in range(3):
        with pytest.raises(ClientError):
            client.delete_demo(99)  # NOT_FOUND, raised by the handler
    with pytest.raises(ClientError, match="not recording"):  # NOT_FOUND, deferred: answered
        client.record(pb.RecordRequest.STOP, tool="pen")  # from the recorder's writer thread
    with pytest.raises(ClientError):
        client.query(running.ctx.keys.demos, pb.DemoList, params={"state": "lost"})
    after = dict(client.status().counters)
    for code, n in (("NOT_FOUND", 4), ("BAD_REQUEST", 1)):
        key = f"error_replies_{code}"
        assert after.get(key, 0) - before.get(key, 0) == n, (code, before, after)


def test_learn_refusals_reply_immediately(running: Running):
    client = running.client
    with pytest.raises(ClientError, match="0 complete demo") as err:
        client.learn("paint", timeout_s=5)
    assert err.value.code == pb.ErrorReply.FAILED
    with pytest.raises(ClientError, match="unknown learn option") as err:
        client.learn("paint", pb.LearnRequest(options={"colour": "red"}), timeout_s=5)
    assert err.value.code == pb.ErrorReply.BAD_REQUEST
    with pytest.raises(ClientError, match="unknown task preset"):
        client.learn("paint", pb.LearnRequest(task="welding"), timeout_s=5)
    with pytest.raises(ClientError, match="not complete demos"):
        client.learn("paint", pb.LearnRequest(demo_ids=[5]), timeout_s=5)


def test_status_reports_recordings_and_components(running: Running):
    client = running.client
    client.record(pb.RecordRequest.START, tool="pen", skill="paint")
    status = client.status()
    assert status.prefix == running.ctx.keys.prefix
    assert [(r.tool, r.skill) for r in status.recordings] == [("pen", "paint")]
    assert {c.name for c in status.components} >= {"recorder", "library", "learner"}
    assert status.listen == running.service.config.zenoh.listen


def test_listen_on_an_occupied_port_fails_clearly(running: Running, tmp_path: Path):
    from skillcell.service.node.service import StartupError

    config = Config()
    config.service.data_dir = str(tmp_path / "other")
    config.zenoh.listen = list(running.service.config.zenoh.listen)
    with pytest.raises(StartupError, match="Address already in use"):
        Service(config, factories=[]).run()


def test_connect_without_a_peer_is_reported(tmp_path: Path, capsys):
    config = Config()
    config.service.data_dir = str(tmp_path / "data")
    config.zenoh.listen = []
    config.zenoh.connect_timeout_s = 0.3
    service = Service(config, connect=[f"tcp/127.0.0.1:{free_port()}"], factories=[])
    service.request_stop()  # stop right after start-up
    assert service.run() == 0
    assert "no link to tcp/127.0.0.1:" in capsys.readouterr().err


def test_each_unreachable_connect_endpoint_is_named(running: Running, tmp_path: Path, capsys):
    """One endpoint up and one down must still be reported: the service is half deaf."""
    config = Config()
    config.service.data_dir = str(tmp_path / "data")
    config.zenoh.listen = []
    config.zenoh.connect_timeout_s = 1.0
    good = running.service.config.zenoh.listen[0]
    bad = f"tcp/127.0.0.1:{free_port()}"
    service = Service(config, connect=[good, bad], factories=[])
    service.request_stop()
    assert service.run() == 0
    err = capsys.readouterr().err
    assert f"no link to {bad} " in err
    assert good not in err
    assert "1 of 2 connect endpoints up" in err
