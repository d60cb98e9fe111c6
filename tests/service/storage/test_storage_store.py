"""SQLite store: schema versioning, crash recovery, skill versions; the TOML config."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sqlite3
import tomllib

import numpy as np
import pytest

from skillcell.learning.skill import FeatureSetScore, GeneralizedTrajectory, LearnReport, Skill
from skillcell.service.calibration.component import CalibrationSettings
from skillcell.service.calibration.procedure import RunOptions
from skillcell.service.commands.calibrate import run_options
from skillcell.service.commands.config_cmd import default_config
from skillcell.service.node import config as config_module
from skillcell.service.node.config import ConfigError
from skillcell.service.storage import store as store_module
from skillcell.service.storage.samples import N_COLUMNS
from skillcell.service.storage.store import (
    SCHEMA_VERSION,
    NotFoundError,
    SampleBatch,
    SampleBlock,
    Store,
    StoreError,
)


def rows(demo_id: int, n: int, t0: float = 0.0):
    return [
        (demo_id, i, t0 + 0.01 * i, 0.1 * i, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, None) for i in range(n)
    ]


def small_skill() -> Skill:
    times = np.linspace(0, 1, 11)
    positions = np.column_stack([times, times**2, np.ones_like(times)])
    return Skill(
        trajectory=GeneralizedTrajectory(
            times, positions, None, times[[0, 10]], positions[[0, 10]]
        ),
        report=LearnReport(
            "pos",
            3,
            2,
            1,
            FeatureSetScore((0.5, 0.75, 1.0)),
            FeatureSetScore((0.4, 0.5, 0.6)),
            2,
            ((0.0, 1.0),) * 3,
            {"crf": 0.25},
            ("a warning",),
        ),
    )


def test_schema_version_and_pragmas(tmp_path):
    store = Store(tmp_path / "db.sqlite")
    con = store.connection()
    assert store.schema_version == SCHEMA_VERSION
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert con.execute("PRAGMA foreign_keys").fetchone()[0] == 1
    store.close()
    # Re-opening does not migrate again, and a newer schema is refused.
    Store(tmp_path / "db.sqlite").close()
    raw = sqlite3.connect(tmp_path / "db.sqlite")
    raw.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    raw.close()
    with pytest.raises(StoreError, match="newer"):
        Store(tmp_path / "db.sqlite")


def test_interrupted_recordings_become_incomplete_with_their_samples(tmp_path):
    store = Store(tmp_path / "db.sqlite")
    done = store.create_demo("paint", "pen")
    store.write_batch(SampleBatch(rows=rows(done, 30)))
    store.finish_demo(done, "complete", 30, 0.29, {})
    cut = store.create_demo("paint", "pen")
    store.write_batch(SampleBatch(rows=rows(cut, 12, t0=5.0)))
    store.close()  # as after a crash: the demo is still "recording"

    store = Store(tmp_path / "db.sqlite")
    assert store.recover_interrupted() == [cut]
    demo = store.get_demo(cut)
    assert (demo.state, demo.n_samples) == ("incomplete", 12)
    assert demo.duration == pytest.approx(0.11)
    assert "interrupted" in demo.quality["note"]
    assert store.get_demo(done).state == "complete"
    assert store.recover_interrupted() == []
    loaded = store.load_demonstration(cut)
    assert loaded.times[0] == 0.0 and loaded.n_steps == 12
    assert loaded.orientations is not None


def test_recording_demos_cannot_be_deleted_and_delete_cascades(tmp_path):
    store = Store(tmp_path / "db.sqlite")
    demo = store.create_demo("paint", "pen")
    store.write_batch(SampleBatch(rows=rows(demo, 5)))
    with pytest.raises(ValueError, match="being recorded"):
        store.delete_demo(demo)
    store.finish_demo(demo, "complete", 5, 0.04, {})
    store.delete_demo(demo)
    count = store.connection().execute("SELECT count(*) FROM samples").fetchone()[0]
    assert count == 0
    with pytest.raises(NotFoundError):
        store.get_demo(demo)


def test_skills_round_trip_with_versions(tmp_path):
    store = Store(tmp_path / "db.sqlite")
    skill = small_skill()
    assert store.store_skill("paint", skill, demo_ids=[3, 4, 5], task="painting") == 1
    assert store.store_skill("paint", skill, demo_ids=[3, 4], task="painting") == 2
    record, loaded = store.load_skill("paint", 1)
    assert record.demo_ids == (3, 4, 5) and record.n_versions == 2
    assert loaded.report == skill.report
    np.testing.assert_array_equal(loaded.trajectory.positions, skill.trajectory.positions)
    assert loaded.trajectory.orientations is None
    assert store.get_skill("paint").version == 2
    store.delete_skill("paint", 2)
    assert store.skill_versions("paint") == [1]
    with pytest.raises(NotFoundError, match="versions: 1"):
        store.get_skill("paint", 2)
    assert store.counts() == (0, 1)


def test_default_config_round_trips_and_typos_are_errors(tmp_path):
    text = config_module.to_toml(default_config())  # what `skillcell config --default` prints
    read = config_module.from_dict(tomllib.loads(text))
    assert dataclasses.replace(read, extra={}) == config_module.Config()
    # The extra [calibration] section holds what the command and the component default to.
    assert set(read.extra) == {"calibration"}
    section = read.section("calibration")
    no_flags = argparse.Namespace(marker=None, poses=None, speed=None, seed=None, settle=None,
                                  average=None)  # fmt: skip
    assert run_options(no_flags, section) == RunOptions()
    assert CalibrationSettings.from_values(section) == CalibrationSettings()
    defaults = config_module.Config()
    assert defaults.zenoh.listen == ["tcp/127.0.0.1:7447"]
    assert defaults.zenoh.multicast_scouting is False
    assert defaults.robot.control_rate_hz == 500 and defaults.robot.stale_feedback_ms == 100
    path = tmp_path / "cell.toml"
    path.write_text('[service]\ncell = "cell7"\n[executor]\nanything = 1\n')
    loaded = config_module.load(path)
    assert loaded.prefix == "skillcell/cell7"
    assert loaded.section("executor") == {"anything": 1}
    # The effective configuration printed keeps the extra sections and reads back the same.
    printed = config_module.from_dict(tomllib.loads(config_module.to_toml(loaded)))
    assert printed == dataclasses.replace(loaded, source=None)
    path.write_text("[recorder]\nflush_sample = 10\n")
    with pytest.raises(ConfigError, match="unknown key 'flush_sample'"):
        config_module.load(path)
    path.write_text("[robot]\nspeed_scale = 2.0\n")
    with pytest.raises(ConfigError, match="speed_scale"):
        config_module.load(path)
    assert defaults.robot.realtime_priority == 40  # real-time where allowed
    path.write_text("[robot]\nrealtime_priority = 100\n")
    with pytest.raises(ConfigError, match=r"robot\.realtime_priority must be in 0\.\.99"):
        config_module.load(path)
    path.write_text("[zenoh]\nlisten = 'tcp/127.0.0.1:1'\n")
    with pytest.raises(ConfigError, match="list of strings"):
        config_module.load(path)


def block(demo_id: int, first_seq: int, n: int, t0: float = 0.0) -> SampleBlock:
    times = t0 + 0.01 * (first_seq + np.arange(n))
    data = np.full((n, N_COLUMNS), np.nan)
    data[:, 0], data[:, 1], data[:, 2], data[:, 3] = times, 0.1 * times, 0.0, 1.0
    data[:, 4:8] = [0.0, 0.0, 0.0, 1.0]
    return SampleBlock(demo_id, first_seq, data)


def test_packed_blocks_and_rows_read_back_by_sequence(tmp_path):
    store = Store(tmp_path / "db.sqlite")
    demo = store.create_demo("paint", "pen")
    # Out of order on purpose: blocks 0-9 and 15-19, legacy rows 10-14.
    store.write_batch(SampleBatch(blocks=[block(demo, 15, 5), block(demo, 0, 10)]))
    store.write_batch(
        SampleBatch(
            rows=[
                (demo, 10 + i, 0.1 + 0.01 * i, 0.0, 0.0, 1.0, None, None, None, None, 0.5)
                for i in range(5)
            ]
        )
    )
    samples = store.demo_samples(demo)
    np.testing.assert_allclose(samples[:, 0], 0.01 * np.arange(20))
    assert np.isnan(samples[10:15, 4:8]).all() and (samples[10:15, 8] == 0.5).all()
    assert np.isnan(samples[:10, 8]).all()
    # Some samples lack an orientation: the demonstration has none.
    assert store.load_demonstration(demo).orientations is None
    store.close()
    store = Store(tmp_path / "db.sqlite")
    assert store.recover_interrupted() == [demo]
    recovered = store.get_demo(demo)
    assert recovered.n_samples == 20 and recovered.duration == pytest.approx(0.19)
    store.delete_demo(demo)
    assert store.connection().execute("SELECT count(*) FROM sample_blocks").fetchone()[0] == 0


def test_a_version_1_database_is_migrated_and_its_samples_stay_readable(tmp_path):
    path = tmp_path / "db.sqlite"
    raw = sqlite3.connect(path)
    raw.executescript(store_module._MIGRATIONS[0] + "PRAGMA user_version = 1;")
    raw.execute("INSERT INTO demos (skill, tool, state, started) VALUES ('p', 't', 'complete', 0)")
    raw.executemany(
        "INSERT INTO samples VALUES (1, ?, ?, 0.5, 0, 1, 0, 0, 0, 1, NULL)",
        [(i, 2.0 + 0.01 * i) for i in range(7)],
    )
    raw.commit()
    raw.close()
    store = Store(path)
    assert store.schema_version == SCHEMA_VERSION == 3
    demonstration = store.load_demonstration(1)
    np.testing.assert_allclose(demonstration.times, 0.01 * np.arange(7))
    assert demonstration.orientations is not None


def test_a_report_stored_before_outlier_screening_reads_as_learned_from_all():
    old = (
        '{"features": "pos,vel", "n_demos": 3, "n_keypoints": 3, "n_states": 2, '
        '"crf": {"per_demo": [0.9, 0.8, 0.7]}, "hmm": null, "reference_demo": 0, '
        '"keypoint_times": [[0, 1, 2], [0, 1, 2], [0, 1, 2]], "seconds": {}, "warnings": []}'
    )
    report = store_module.report_from_json(old)
    assert report.used_demos == () and report.learned_from == (0, 1, 2)
    assert report.excluded_demos == () and report.n_clusters == 0
    assert report.placed_keypoints == 0


def test_excluded_and_used_demos_round_trip_through_the_store(tmp_path):
    from skillcell.learning.skill import ExcludedDemo
    from skillcell.service.storage.records import report_message

    store = store_module.Store(tmp_path / "s.sqlite")
    times = np.linspace(0.0, 1.0, 5)
    trajectory = GeneralizedTrajectory(
        times, np.zeros((5, 3)), None, times[[0, -1]], np.zeros((2, 3))
    )
    report = LearnReport(
        features="pos",
        n_demos=3,
        n_keypoints=2,
        n_states=1,
        crf=FeatureSetScore((0.9, 0.8, 0.7)),
        hmm=None,
        reference_demo=2,
        keypoint_times=((0.0, 1.0), (0.0, 1.5), (0.0, 2.5)),
        used_demos=(0, 2, 3),
        excluded_demos=(ExcludedDemo(1, "demo 11", 4.5, "far from the medoid"),),
        n_clusters=8,
        placed_keypoints=3,
    )
    store.store_skill("s", Skill(trajectory, report), demo_ids=[10, 11, 12, 13], task="")
    record = store.get_skill("s")
    assert record.report == report
    message = report_message(record)
    assert list(message.used_demo_ids) == [10, 12, 13]
    assert [(e.demo_id, e.name, e.distance) for e in message.excluded_demos] == [
        (11, "demo 11", 4.5)
    ]
    assert [(k.demo_id, k.times[-1]) for k in message.keypoints] == [
        (10, 1.0),
        (12, 1.5),
        (13, 2.5),
    ]
    assert message.reference_demo_id == 13
    assert (message.n_clusters, message.placed_keypoints) == (8, 3)
    store.close()


def test_config_command_prints_the_extra_sections_as_toml_and_json(capsys):
    from skillcell.service.calibration.procedure import calibration_section_defaults
    from skillcell.service.cli import main

    assert main(["config", "--default"]) == 0
    assert tomllib.loads(capsys.readouterr().out)["calibration"] == calibration_section_defaults()
    assert main(["config", "--default", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["calibration"] == calibration_section_defaults()


def test_a_demo_a_skill_was_learned_from_cannot_be_deleted(tmp_path):
    """Issue 25: refused with the versions named, until no version needs it; a missing demo
    is not found, never an empty one."""
    store = Store(tmp_path / "db.sqlite")
    demos = []
    for _ in range(2):
        demo = store.create_demo("paint", "pen")
        store.write_batch(SampleBatch(rows=rows(demo, 5)))
        store.finish_demo(demo, "complete", 5, 0.04, {})
        demos.append(demo)
    store.store_skill("paint", small_skill(), demo_ids=demos, task="painting")
    store.store_skill("paint", small_skill(), demo_ids=demos[:1], task="painting")
    with pytest.raises(ValueError, match=r"skill paint v1, paint v2 was learned from"):
        store.delete_demo(demos[0])
    store.delete_skill("paint", 1)
    store.delete_demo(demos[1])  # only version 1 needed it
    with pytest.raises(NotFoundError):
        store.load_demonstration(demos[1])
    assert store.load_demonstration(demos[0]).times.shape == (5,)


def test_connections_of_finished_threads_are_closed(tmp_path):
    """Issue 25's soak: each per-request thread's connection stayed open (3 files each)."""
    import os
    import threading

    store = Store(tmp_path / "db.sqlite")
    store.counts()

    def one_request() -> None:
        store.counts()

    def open_files() -> int:
        return len(os.listdir("/proc/self/fd"))

    for _ in range(3):  # warm up: the first threads' connections
        thread = threading.Thread(target=one_request)
        thread.start()
        thread.join()
    before = open_files()
    for _ in range(30):
        thread = threading.Thread(target=one_request)
        thread.start()
        thread.join()
    assert open_files() <= before + 3  # at most the last thread's connection is still open
    store.close()
