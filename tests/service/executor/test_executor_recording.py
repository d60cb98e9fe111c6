"""The execution recordings' folder: retention by age and size, names, crash leftovers."""

from __future__ import annotations

import os
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from mcap.reader import make_reader

from harness.processes import poll_until
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.executor.recording import ExecutionRecorder
from skillcell.service.files.recordings import (
    RecordingNotFound,
    apply_retention,
    find_recording,
    list_recordings,
)
from skillcell.service.node.config import Config, ConfigError, RecordingSection, from_dict
from skillcell.service.storage.store import Store


def make(folder: Path, name: str, size: int, age_s: float) -> Path:
    path = folder / f"{name}.mcap"
    path.write_bytes(b"x" * size)
    then = time.time() - age_s
    os.utime(path, (then, then))
    return path


def test_retention_deletes_old_files_then_the_oldest_beyond_the_size(tmp_path):
    make(tmp_path, "20261201T000000Z-e1-paint", 100, age_s=40 * 86400)  # too old
    make(tmp_path, "20261210T000000Z-e1-paint", 300, age_s=8 * 86400)
    make(tmp_path, "20261211T000000Z-e2-paint", 300, age_s=7 * 86400)
    make(tmp_path, "20261212T000000Z-e1-peen", 300, age_s=1 * 86400)
    (tmp_path / "notes.txt").write_text("not a recording")
    deleted = apply_retention(tmp_path, max_total_bytes=650, max_age_s=30 * 86400)
    assert deleted == ["20261201T000000Z-e1-paint", "20261210T000000Z-e1-paint"]
    assert [r.name for r in list_recordings(tmp_path)] == [
        "20261211T000000Z-e2-paint",
        "20261212T000000Z-e1-peen",
    ]
    assert (tmp_path / "notes.txt").exists()
    assert apply_retention(tmp_path, 650, 30 * 86400) == []


def test_recordings_are_found_by_name_or_as_the_latest(tmp_path):
    with pytest.raises(RecordingNotFound, match="no execution recordings"):
        find_recording(tmp_path, "latest")
    old = make(tmp_path, "20261210T000000Z-e1-paint", 10, age_s=0)
    new = make(tmp_path, "20261211T000000Z-e1-paint", 10, age_s=5)  # older mtime, newer name
    assert find_recording(tmp_path, "latest") == new
    assert find_recording(tmp_path, old.stem) == old == find_recording(tmp_path, old.name)
    with pytest.raises(RecordingNotFound, match=r"no execution recording '../x'.*latest: 2026"):
        find_recording(tmp_path, "../x")


def test_the_recording_section_is_validated():
    assert from_dict({}).recording.enabled
    with pytest.raises(ConfigError, match=r"recording\.folder must be a folder name"):
        from_dict({"recording": {"folder": "/var/tmp"}})
    with pytest.raises(ConfigError, match=r"recording\.max_total_mb must be positive"):
        from_dict({"recording": {"max_total_mb": 0}})
    with pytest.raises(ConfigError, match="unknown key 'keep'"):
        from_dict({"recording": {"keep": 3}})


class FakeSample:
    def __init__(self, payload: bytes) -> None:
        self.payload = SimpleNamespace(to_bytes=lambda: payload)


def fake_context(tmp_path: Path, store: Store | None = None):
    config = Config()
    config.service.data_dir = str(tmp_path / "data")
    callbacks: dict[str, object] = {}
    published: list[tuple] = []
    events = SimpleNamespace(error=lambda *args, **kw: published.append(args))
    ctx = SimpleNamespace(
        config=config,
        keys=config.keys,
        store=store,
        events=events,
        declare_subscriber=lambda key, handler, **_: callbacks.__setitem__(key, handler),
    )
    return ctx, callbacks, published


def test_a_recording_holds_what_arrived_between_begin_and_end(tmp_path):
    store = Store(tmp_path / "s.sqlite")
    from skillcell.learning.skill import FeatureSetScore, GeneralizedTrajectory, LearnReport, Skill

    times = np.linspace(0, 1, 11)
    trajectory = GeneralizedTrajectory.from_path(times, np.column_stack([times] * 3))
    report = LearnReport("pos", 1, 2, 1, FeatureSetScore((1.0,)), None, 0, ((0.0,),))
    store.store_skill("paint", Skill(trajectory, report), demo_ids=[], task="painting")
    ctx, callbacks, errors = fake_context(tmp_path, store)
    folder = ctx.config.data_dir / "recordings"
    folder.mkdir(parents=True)
    (folder / "20261201T000000Z-e4-paint.mcap.part").write_bytes(b"left by a crash")
    recorder = ExecutionRecorder(ctx, RecordingSection(linger_s=0.05))
    recorder.start()
    assert [r.name for r in list_recordings(folder)] == ["20261201T000000Z-e4-paint-incomplete"]
    keys = ctx.keys
    setpoint = callbacks[keys.robot_setpoint]
    setpoint(FakeSample(pb.JointSetpoint(sequence=99).SerializeToString()))  # before: not kept
    recorder.begin(1, "paint", 1, {"speed_scale": 1.0})
    for i in range(100):
        setpoint(FakeSample(pb.JointSetpoint(sequence=i, time=i * 0.002).SerializeToString()))
        callbacks[keys.robot_state](FakeSample(pb.JointState(sequence=i).SerializeToString()))
    for sequence, on in ((10, True), (60, False)):
        command = pb.ProcessCommand(sequence=sequence, on=on, level=0.8 * on, lead_time=0.04)
        callbacks[keys.robot_io](FakeSample(command.SerializeToString()))
    callbacks[keys.events](FakeSample(pb.Event(kind="execution.finished").SerializeToString()))
    recorder.end(1, {"outcome": "finished"})
    assert poll_until(lambda: len(list_recordings(folder)) == 2, 5.0)
    setpoint(FakeSample(pb.JointSetpoint(sequence=100).SerializeToString()))  # after: not kept
    recorder.close()
    path = find_recording(folder, "latest")
    assert path.name.endswith("-e1-paint.mcap") and errors == []
    with path.open("rb") as handle:
        reader = make_reader(handle)
        got: dict[str, list] = {}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            got.setdefault(channel.topic, []).append(message)
        (metadata,) = list(reader.iter_metadata())
    assert [pb.JointSetpoint.FromString(m.data).sequence for m in got["/robot/setpoint"]] == list(
        range(100)
    )
    assert [pb.JointState.FromString(m.data).sequence for m in got["/robot/state"]] == list(
        range(100)
    )
    switches = [pb.ProcessCommand.FromString(m.data) for m in got["/robot/io"]]
    assert [(c.sequence, c.on, c.level) for c in switches] == [(10, True, 0.8), (60, False, 0.0)]
    assert len(got["/events"]) == 1 and len(got["/skills/paint/trajectory"]) == 11
    assert metadata.metadata["outcome"] == "finished" and metadata.metadata["dropped"] == "0"
    store.close()


def test_an_unusable_folder_disables_recording_with_the_reason(tmp_path):
    ctx, callbacks, errors = fake_context(tmp_path)
    ctx.config.data_dir.parent.mkdir(parents=True, exist_ok=True)
    ctx.config.data_dir.write_text("a file where the data folder should be")
    recorder = ExecutionRecorder(ctx, RecordingSection())
    recorder.start()
    assert callbacks == {} and len(errors) == 1
    assert "execution recording disabled: cannot use" in errors[0][2]
    recorder.begin(1, "paint", 1, {})  # no thread, no file: nothing happens
    recorder.close()
    details: dict[str, str] = {}
    recorder.contribute_status(details)
    assert "last error" in details["recording"]


def test_a_recording_takes_no_more_messages_beyond_its_size(tmp_path):
    ctx, callbacks, errors = fake_context(tmp_path)
    recorder = ExecutionRecorder(ctx, RecordingSection(linger_s=0.0, max_file_mb=1e-6))
    recorder.start()
    recorder.begin(1, "paint", 1, {})  # no store: the trajectory is left out, with an error
    setpoint = callbacks[ctx.keys.robot_setpoint]
    for i in range(50):
        setpoint(FakeSample(pb.JointSetpoint(sequence=i).SerializeToString()))
    recorder.end(1, {"outcome": "finished"})
    folder = ctx.config.data_dir / "recordings"
    assert poll_until(lambda: list_recordings(folder), 5.0)
    recorder.close()
    with find_recording(folder, "latest").open("rb") as handle:
        reader = make_reader(handle)
        assert list(reader.iter_messages()) == []
        (metadata,) = list(reader.iter_metadata())
    assert metadata.metadata["over_size"] == "50"
    # No store in this context: neither the Foxglove scene (said once, at start) nor the
    # trajectory.
    assert len(errors) == 2 and "without Foxglove channels" in errors[0][2]
    assert "trajectory is not in it" in errors[1][2]
