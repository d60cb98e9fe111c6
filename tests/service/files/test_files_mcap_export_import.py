"""MCAP export and import: every written file read back with the ``mcap`` reader, message by
message; ROS 2 PoseStamped / TransformStamped files written by ``mcap-ros2-support`` imported;
export → import round trips; bad files and samples refused with the reason."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.writer import Writer as Ros2Writer

from skillcell.learning.skill import (
    FeatureSetScore,
    GeneralizedTrajectory,
    LearnReport,
    ProcessProfile,
    Skill,
)
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.files.mcap_export import ExportError, ExportRequest, export
from skillcell.service.files.mcap_import import McapImportError, import_file
from skillcell.service.node.config import RecorderSection
from skillcell.service.storage.samples import (
    N_COLUMNS,
    PROCESS_LEVEL,
    PROCESS_ON,
    QUALITY,
    QW,
    QX,
    T,
    X,
    Z,
)
from skillcell.service.storage.store import SampleBatch, SampleBlock, Store

LIMITS = RecorderSection()


def demo_rows(n: int, t0: float, orientation: bool = True, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rows = np.full((n, N_COLUMNS), np.nan)
    rows[:, T] = t0 + 0.01 * np.arange(n)
    rows[:, X : Z + 1] = rng.normal(size=(n, 3)) * 0.1
    if orientation:
        q = rng.normal(size=(n, 4))
        rows[:, QX : QW + 1] = q / np.linalg.norm(q, axis=1, keepdims=True)
    rows[::3, QUALITY] = 0.75  # every third sample reports a quality
    return rows


def add_demo(store: Store, skill: str, rows: np.ndarray, tool: str = "pen") -> int:
    demo_id = store.create_demo(skill, tool, note="by hand")
    store.write_batch(SampleBatch(blocks=[SampleBlock(demo_id, 0, rows)]))
    store.finish_demo(demo_id, "complete", rows.shape[0], float(rows[-1, T] - rows[0, T]), {})
    return demo_id


def a_skill(n: int = 30) -> Skill:
    times = np.linspace(0.0, 1.5, n)
    positions = np.column_stack([times, np.cos(times), 0.1 * times])
    q = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    report = LearnReport(
        features="pos,vel", n_demos=2, n_keypoints=3, n_states=2,
        crf=FeatureSetScore((0.9, 0.8)), hmm=None, reference_demo=0,
        keypoint_times=((0.0, 0.7, 1.5),) * 2, seconds={"total": 1.0},
    )  # fmt: skip
    trajectory = GeneralizedTrajectory(
        times=times, positions=positions, orientations=q,
        keypoint_times=np.array([0.0, 0.75, 1.5]), keypoint_positions=positions[[0, 15, 29]],
    )  # fmt: skip
    return Skill(trajectory=trajectory, report=report)


def messages(path_or_bytes: Path | bytes) -> dict[str, list[tuple[int, int, object]]]:
    """Every message per topic: (log time, publish time, decoded protobuf), read with mcap."""
    data = path_or_bytes.read_bytes() if isinstance(path_or_bytes, Path) else path_or_bytes
    reader = make_reader(io.BytesIO(data))
    by_topic: dict[str, list] = {}
    for schema, channel, message in reader.iter_messages(log_time_order=False):
        assert channel.message_encoding == "protobuf" and schema.encoding == "protobuf"
        message_type = getattr(pb, schema.name.rsplit(".", 1)[1])
        decoded = message_type.FromString(message.data)
        by_topic.setdefault(channel.topic, []).append(
            (message.log_time, message.publish_time, decoded)
        )
    # The schema is embedded: the generic protobuf decoder reads every message too.
    from mcap_protobuf.decoder import DecoderFactory

    generic = make_reader(io.BytesIO(data), decoder_factories=[DecoderFactory()])
    n_decoded = sum(1 for _ in generic.iter_decoded_messages())
    assert n_decoded == sum(len(v) for v in by_topic.values())
    return by_topic


def assert_samples_equal(got: list, rows: np.ndarray, tool: str, shift_ns: int = 0) -> None:
    assert len(got) == rows.shape[0]
    for sequence, ((log_ns, pub_ns, sample), row) in enumerate(zip(got, rows, strict=True)):
        assert log_ns == pub_ns == round(row[T] * 1e9) + shift_ns
        assert (sample.time, sample.tool, sample.sequence) == (row[T], tool, sequence)
        p = sample.position
        assert [p.x, p.y, p.z] == row[X : Z + 1].tolist()
        if np.isnan(row[QW]):
            assert not sample.HasField("orientation")
        else:
            o = sample.orientation
            assert [o.x, o.y, o.z, o.w] == row[QX : QW + 1].tolist()
        assert sample.HasField("quality") == bool(np.isfinite(row[QUALITY]))
        if sample.HasField("quality"):
            assert sample.quality == row[QUALITY]


@pytest.fixture
def store(tmp_path: Path):
    store = Store(tmp_path / "skillcell.sqlite")
    yield store
    store.close()


def test_a_demonstration_exports_every_sample_on_its_tracker_clock(store, tmp_path):
    rows = demo_rows(250, t0=12.5)
    demo_id = add_demo(store, "paint", rows)
    out = tmp_path / "demo.mcap"
    summary = export(store, ExportRequest(demo_ids=(demo_id,)), out)
    got = messages(out)
    assert set(got) == {f"/demos/{demo_id}", f"/demos/{demo_id}/pose"}
    assert summary.topics == {f"/demos/{demo_id}": 1, f"/demos/{demo_id}/pose": 250}
    (log_ns, _, record), = got[f"/demos/{demo_id}"]  # fmt: skip
    assert log_ns == round(12.5 * 1e9)
    assert (record.id, record.skill, record.tool, record.state) == (
        demo_id,
        "paint",
        "pen",
        pb.COMPLETE,
    )
    assert record.n_samples == 250 and record.note == "by hand"
    assert_samples_equal(got[f"/demos/{demo_id}/pose"], rows, "pen")
    with out.open("rb") as handle:
        (metadata,) = list(make_reader(handle).iter_metadata())
    assert metadata.name == "skillcell" and metadata.metadata["export"] == f"demos {demo_id}"


def test_negative_tracker_times_are_shifted_and_said_so(store, tmp_path):
    rows = demo_rows(20, t0=-0.1, orientation=False)
    demo_id = add_demo(store, "paint", rows)
    out = tmp_path / "neg.mcap"
    summary = export(store, ExportRequest(demo_ids=(demo_id,)), out)
    assert "shifted by +0.1 s" in summary.notes[0]
    got = messages(out)[f"/demos/{demo_id}/pose"]
    assert got[0][0] == 0 and got[-1][0] == round((rows[-1, T] + 0.1) * 1e9)
    assert [s.time for _, _, s in got] == rows[:, T].tolist()  # the messages keep the tracker's


def test_a_skill_exports_trajectory_key_points_and_its_demos(store, tmp_path):
    first = demo_rows(120, 0.0, seed=1)
    second = demo_rows(90, 100.0, orientation=False, seed=2)
    ids = [add_demo(store, "paint", first), add_demo(store, "paint", second, tool="gun")]
    add_demo(store, "paint", demo_rows(10, 0.0))  # not learned from: not exported
    skill = a_skill()
    store.store_skill("paint", skill, demo_ids=ids, task="painting")
    out = tmp_path / "skill.mcap"
    export(store, ExportRequest(skill="paint"), out)
    got = messages(out)
    assert set(got) == {
        "/skills/paint", "/skills/paint/trajectory", "/skills/paint/keypoints",
        *(f"/demos/{i}" for i in ids), *(f"/demos/{i}/pose" for i in ids),
    }  # fmt: skip
    (log_ns, _, message), = got["/skills/paint"]  # fmt: skip
    assert log_ns == 0 and message.summary.version == 1 and list(message.summary.demo_ids) == ids
    assert list(message.trajectory.times) == skill.trajectory.times.tolist()
    assert list(message.keypoints.times) == [0.0, 0.75, 1.5]
    trajectory = got["/skills/paint/trajectory"]
    expected = np.full((30, N_COLUMNS), np.nan)
    expected[:, T], expected[:, X : Z + 1] = skill.trajectory.times, skill.trajectory.positions
    expected[:, QX : QW + 1] = skill.trajectory.orientations
    assert_samples_equal(trajectory, expected, "paint")
    keypoints = got["/skills/paint/keypoints"]
    assert [s.time for _, _, s in keypoints] == [0.0, 0.75, 1.5]
    assert [k[0] for k in keypoints] == [0, 750_000_000, 1_500_000_000]
    assert [[s.position.x, s.position.y, s.position.z] for _, _, s in keypoints] == (
        skill.trajectory.keypoint_positions.tolist()
    )
    assert_samples_equal(got[f"/demos/{ids[0]}/pose"], first, "pen")
    # One time line per skill file: each demo from 0 at its first sample, the messages keep
    # their tracker stamps.
    assert_samples_equal(got[f"/demos/{ids[1]}/pose"], second, "gun", shift_ns=-100 * 10**9)
    # Without its demos; a skill's demos as a set.
    export(store, ExportRequest(skill="paint", with_demos=False), out)
    assert set(messages(out)) == {
        "/skills/paint",
        "/skills/paint/trajectory",
        "/skills/paint/keypoints",
    }
    export(store, ExportRequest(demos_of="paint"), out)
    assert len([t for t in messages(out) if t.endswith("/pose")]) == 3


def test_a_skills_learned_process_signal_rides_on_its_trajectory(store, tmp_path):
    skill = a_skill()
    times = skill.trajectory.times
    level = np.where((times >= 0.5) & (times < 1.0), 0.8, 0.0)
    profile = ProcessProfile(
        switch_times=np.array([0.5, 1.0]), switch_on=np.array([True, False]), level=level,
        switch_path=np.array([0.6, 1.2]), spread=np.array([0.002, 0.003]),
        n_demos=np.array([2, 2]), n_signal_demos=2,
    )  # fmt: skip
    skill = Skill(trajectory=replace(skill.trajectory, process=profile), report=skill.report)
    demo_ids = [add_demo(store, "paint", demo_rows(10, 0.0))]
    store.store_skill("paint", skill, demo_ids=demo_ids, task="painting")
    out = tmp_path / "skill.mcap"
    export(store, ExportRequest(skill="paint", with_demos=False), out)
    samples = [m for _, _, m in messages(out)["/skills/paint/trajectory"]]
    assert [m.process_on for m in samples] == profile.on_at(times).tolist()
    assert [m.process_level for m in samples] == level.tolist()


def test_nothing_to_export_is_a_clear_error(store, tmp_path):
    with pytest.raises(ExportError, match="no complete demos"):
        export(store, ExportRequest(demos_of="nope"), io.BytesIO())
    with pytest.raises(KeyError, match="no demo with id 4"):
        export(store, ExportRequest(demo_ids=(4,)), io.BytesIO())


# ------------------------------------------------------------------------------------ import


def test_export_then_import_round_trips_a_demonstration(store, tmp_path):
    rows = demo_rows(300, t0=5.0, seed=3)
    source = add_demo(store, "paint", rows)
    out = tmp_path / "demo.mcap"
    export(store, ExportRequest(demo_ids=(source,)), out)
    other = Store(tmp_path / "other.sqlite")
    (imported,) = import_file(other, out, LIMITS)
    assert (imported.skill, imported.tool, imported.n_samples) == ("paint", "pen", 300)
    record = other.get_demo(imported.demo_id)
    assert record.state == "complete" and record.n_samples == 300
    assert record.duration == pytest.approx(rows[-1, T] - rows[0, T])
    assert record.quality["n_received"] == 300 and record.quality["n_invalid"] == 0
    got, want = other.demo_samples(imported.demo_id), store.demo_samples(source)
    # Times, positions and qualities exactly; quaternions pass the recorder's normalization
    # again (q / |q|, not idempotent in floating point: within one ulp of 1, 2.2e-16).
    np.testing.assert_array_equal(
        got[:, [T, X, X + 1, Z, QUALITY]], want[:, [T, X, X + 1, Z, QUALITY]]
    )
    assert np.abs(got[:, QX : QW + 1] - want[:, QX : QW + 1]).max() <= 2.3e-16
    a, b = other.load_demonstration(imported.demo_id), store.load_demonstration(source)
    np.testing.assert_array_equal(a.times, b.times)
    np.testing.assert_array_equal(a.positions, b.positions)
    other.close()


def test_the_process_signal_round_trips_where_recorded(store, tmp_path):
    rows = demo_rows(120, t0=0.0, seed=4)
    rows[:60, PROCESS_ON], rows[60:, PROCESS_ON] = 0.0, 1.0
    rows[60:, PROCESS_LEVEL] = np.linspace(0.2, 0.9, 60)  # the level only while on
    source = add_demo(store, "paint", rows)
    out = tmp_path / "process.mcap"
    export(store, ExportRequest(demo_ids=(source,)), out)
    (samples,) = [v for k, v in messages(out).items() if k.endswith("/pose")]
    assert [m.HasField("process_on") for _, _, m in samples] == [True] * 120
    assert [m.process_on for _, _, m in samples] == [False] * 60 + [True] * 60
    assert [m.HasField("process_level") for _, _, m in samples] == [False] * 60 + [True] * 60
    other = Store(tmp_path / "other.sqlite")
    (imported,) = import_file(other, out, LIMITS)
    got = other.demo_samples(imported.demo_id)
    np.testing.assert_array_equal(got[:, PROCESS_ON], rows[:, PROCESS_ON])
    # NaN (not recorded) where it was not recorded.
    np.testing.assert_array_equal(got[:, PROCESS_LEVEL], rows[:, PROCESS_LEVEL])
    other.close()


def test_a_skill_file_imports_its_demos_not_its_trajectory(store, tmp_path):
    ids = [add_demo(store, "paint", demo_rows(40, 0.0, seed=s)) for s in (4, 5)]
    store.store_skill("paint", a_skill(), demo_ids=ids, task="painting")
    out = tmp_path / "skill.mcap"
    export(store, ExportRequest(skill="paint"), out)
    imported = import_file(store, out, LIMITS, skill="again")
    assert [d.topic for d in imported] == [f"/demos/{i}/pose" for i in ids]
    assert [store.get_demo(d.demo_id).skill for d in imported] == ["again", "again"]
    for demo, source in zip(imported, ids, strict=True):
        got, want = store.demo_samples(demo.demo_id), store.demo_samples(source)
        np.testing.assert_array_equal(got[:, T : Z + 1], want[:, T : Z + 1])
        assert np.abs(got[:, QX : QW + 1] - want[:, QX : QW + 1]).max() <= 2.3e-16
    # The learned trajectory is a pose channel too, when asked for by name.
    (trajectory,) = import_file(store, out, LIMITS, topics=["/skills/paint/trajectory"])
    assert trajectory.skill == "paint" and trajectory.n_samples == 30  # the skill as its name


# ROS 2 message definitions as rosbag2 writes them: the type, then each dependency after a
# line of '=' and "MSG: <type>".
ROS_DEFINITIONS = {
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "geometry_msgs/Pose": "Point position\nQuaternion orientation",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Transform": "Vector3 translation\nQuaternion rotation",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
}


def msgdef(fields: str, dependencies: list[str]) -> str:
    parts = [fields] + [f"MSG: {name}\n{ROS_DEFINITIONS[name]}" for name in dependencies]
    return ("\n" + "=" * 80 + "\n").join(parts) + "\n"


HEAD = ["std_msgs/Header", "builtin_interfaces/Time"]
POSE_STAMPED = msgdef(
    "std_msgs/Header header\nPose pose",
    [*HEAD, "geometry_msgs/Pose", "geometry_msgs/Point", "geometry_msgs/Quaternion"],
)
TRANSFORM_STAMPED = msgdef(
    "std_msgs/Header header\nstring child_frame_id\nTransform transform",
    [*HEAD, "geometry_msgs/Transform", "geometry_msgs/Vector3", "geometry_msgs/Quaternion"],
)


def ros_stamp(t: float) -> dict:
    ns = round(t * 1e9)
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def write_ros2(path: Path, source, *, transform: bool = False, times=None) -> None:
    """``source`` (a Demonstration) as ROS 2 PoseStamped (or TransformStamped) in CDR."""
    times = source.times if times is None else times
    with path.open("wb") as handle:
        writer = Ros2Writer(handle)
        if transform:
            schema = writer.register_msgdef("geometry_msgs/msg/TransformStamped", TRANSFORM_STAMPED)
        else:
            schema = writer.register_msgdef("geometry_msgs/msg/PoseStamped", POSE_STAMPED)
        # Log times in arrival order (sorted), whatever the stamps say.
        arrivals = np.sort(times)
        rows = zip(times, arrivals, source.positions, source.orientations, strict=True)
        for t, arrival, p, q in rows:
            header = {"stamp": ros_stamp(t), "frame_id": "tracker"}
            position = {"x": p[0], "y": p[1], "z": p[2]}
            rotation = {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}
            if transform:
                transform_fields = {"translation": position, "rotation": rotation}
                message = {
                    "header": header,
                    "child_frame_id": "wand",
                    "transform": transform_fields,
                }
                topic = "/tf_wand"
            else:
                message = {
                    "header": header,
                    "pose": {"position": position, "orientation": rotation},
                }
                topic = "/mocap/pose"
            writer.write_message(topic, schema, message, log_time=round(arrival * 1e9) + 7)
        writer.finish()


@pytest.mark.parametrize("transform", [False, True], ids=["PoseStamped", "TransformStamped"])
def test_a_ros2_file_imports_into_a_demonstration_equal_to_its_source(store, tmp_path, transform):
    from skillcell.learning.synthetic import generate

    source = generate("painting", n_demos=3, seed=0).demos[0]
    path = tmp_path / "ros.mcap"
    t0 = 1_765_000_000.0  # epoch-like stamps, as a ROS 2 driver sends them
    write_ros2(path, source, transform=transform, times=t0 + source.times)
    (imported,) = import_file(store, path, LIMITS, skill="paint")
    assert imported.n_samples == len(source.times)
    assert imported.tool == ("wand" if transform else "imported")
    demo = store.load_demonstration(imported.demo_id)
    # Times through integer nanoseconds at 1.8e9 s: exact to the float's resolution there.
    np.testing.assert_allclose(demo.times, source.times, rtol=0, atol=5e-7)
    np.testing.assert_array_equal(demo.positions, source.positions)
    np.testing.assert_allclose(demo.orientations, source.orientations, rtol=0, atol=1e-15)


def test_bad_samples_refuse_the_file_with_the_reason_and_store_nothing(store, tmp_path):
    from skillcell.learning.synthetic import generate

    source = generate("painting", n_demos=3, seed=0).demos[0]
    times = source.times.copy()
    times[10], times[11] = times[11], times[10]  # out of order
    path = tmp_path / "bad.mcap"
    write_ros2(path, source, times=times)
    with pytest.raises(McapImportError, match=r"message 11 .*time stamp before the previous"):
        import_file(store, path, LIMITS, skill="paint")
    positions = source.positions.copy()
    positions[5, 1] = np.nan
    broken = SimpleNamespace(
        times=source.times, positions=positions, orientations=source.orientations
    )
    write_ros2(path, broken)
    with pytest.raises(
        McapImportError, match=r"1 of \d+ samples rejected.*message 5 .*non-finite position"
    ):
        import_file(store, path, LIMITS, skill="paint")
    assert store.list_demos() == []


def test_unreadable_files_and_missing_channels_are_clear_errors(store, tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(McapImportError, match="not a readable MCAP file"):
        import_file(store, junk, LIMITS, skill="paint")
    with pytest.raises(McapImportError, match="no such file"):
        import_file(store, tmp_path / "absent.mcap", LIMITS, skill="paint")
    demo_id = add_demo(store, "paint", demo_rows(5, 0.0))
    out = tmp_path / "d.mcap"
    export(store, ExportRequest(demo_ids=(demo_id,)), out)
    with pytest.raises(McapImportError, match=r"no pose channel /nope; channels: .*/demos/1/pose"):
        import_file(store, out, LIMITS, topics=["/nope"])
    truncated = tmp_path / "cut.mcap"
    truncated.write_bytes(out.read_bytes()[:200])
    with pytest.raises(McapImportError):
        import_file(store, truncated, LIMITS, skill="paint")
    with pytest.raises(McapImportError, match="invalid skill name"):
        import_file(store, out, LIMITS, skill="a/b")
    assert len(store.list_demos()) == 1


def test_the_commands_export_and_import(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    store = Store(data / "skillcell.sqlite")
    rows = demo_rows(50, 1.0)
    add_demo(store, "paint", rows)
    store.close()
    out = tmp_path / "cli.mcap"
    cli = [sys.executable, "-m", "skillcell.service.cli"]
    result = subprocess.run(
        [*cli, "export", "--data", str(data), "--demo", "1", "-o", str(out), "--json"],
        capture_output=True, text=True, timeout=60, check=True,
    )  # fmt: skip
    # Ours, and Foxglove's ([foxglove] record): the frames, the robot's look, the demo's line.
    assert json.loads(result.stdout)["topics"] == {
        "/demos/1": 1, "/demos/1/pose": 50, "/tf": 2, "/scene/robot": 1, "/scene/demos": 1,
    }  # fmt: skip
    result = subprocess.run(
        [*cli, "import", str(out), "--data", str(data), "--skill", "copy", "--json"],
        capture_output=True, text=True, timeout=60, check=True,
    )  # fmt: skip
    (imported,) = json.loads(result.stdout)
    assert imported["demo_id"] == 2 and imported["skill"] == "copy" and imported["n_samples"] == 50
    result = subprocess.run(
        [*cli, "export", "--data", str(data), "--demo", "9", "-o", str(out)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 2 and "no demo with id 9" in result.stderr
    assert not out.exists()
    result = subprocess.run(
        [*cli, "import", str(tmp_path / "none.mcap"), "--data", str(data), "--skill", "x"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 2 and "no such file" in result.stderr


def test_a_time_beyond_mcap_nanoseconds_is_a_file_error_not_an_overflow():
    """A stored 1e308 s (from before the recorder refused it) must answer a clear export
    error, not an OverflowError the service reports as INTERNAL (issue 25)."""
    from skillcell.service.files.mcap_writer import McapFileError, to_ns

    assert to_ns(1.5) == 1_500_000_000
    for seconds in (1e308, 2.0**64 / 1e9, float("inf"), -1.0):
        with pytest.raises(McapFileError):
            to_ns(seconds)
