"""The process signal in the store: migration 3, old recordings as "not recorded", round trips."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from skillcell.learning.skill import (
    FeatureSetScore,
    GeneralizedTrajectory,
    LearnReport,
    ProcessProfile,
    ProcessSwitch,
    Skill,
)
from skillcell.service.storage import store as store_module
from skillcell.service.storage.samples import LEGACY_N_COLUMNS, N_COLUMNS, PROCESS_LEVEL, PROCESS_ON
from skillcell.service.storage.store import SampleBatch, SampleBlock, Store


def _version_2_database(path) -> None:
    """A database as the release before the process signal wrote it: a 9-column block."""
    raw = sqlite3.connect(path)
    raw.executescript(
        store_module._MIGRATIONS[0] + ";" + store_module._MIGRATIONS[1] + "PRAGMA user_version = 2;"
    )
    raw.execute("INSERT INTO demos (skill, tool, state, started) VALUES ('p', 't', 'complete', 0)")
    data = np.full((5, LEGACY_N_COLUMNS), np.nan)
    data[:, 0] = 0.01 * np.arange(5)
    data[:, 1:4] = [0.1, 0.2, 0.3]
    raw.execute(
        "INSERT INTO sample_blocks VALUES (1, 0, 5, 0.0, 0.04, ?)", (data.astype("<f8").tobytes(),)
    )
    raw.commit()
    raw.close()


def test_a_version_2_recording_reads_as_not_recorded_and_new_ones_keep_the_signal(tmp_path):
    path = tmp_path / "db.sqlite"
    _version_2_database(path)
    store = Store(path)
    assert store.schema_version == 3
    old = store.demo_samples(1)
    assert old.shape == (5, N_COLUMNS)
    assert np.isnan(old[:, PROCESS_ON]).all() and np.isnan(old[:, PROCESS_LEVEL]).all()
    np.testing.assert_allclose(old[:, 1:4], [[0.1, 0.2, 0.3]] * 5)
    assert store.load_demonstration(1).process_on is None

    demo = store.create_demo("p", "t")
    data = np.full((4, N_COLUMNS), np.nan)
    data[:, 0] = 0.01 * np.arange(4)
    data[:, 1:4] = 0.0
    data[:, PROCESS_ON] = [0, 1, 1, 0]
    data[:, PROCESS_LEVEL] = [0.0, 0.7, 0.8, 0.0]
    store.write_batch(SampleBatch(blocks=[SampleBlock(demo, 0, data)]))
    # A legacy-width row from a caller: the signal of that sample is not recorded.
    store.write_batch(SampleBatch(rows=[(demo, 4, 0.04, 0.0, 0.0, 0.0, None, None, None, None, 1)]))
    loaded = store.demo_samples(demo)
    np.testing.assert_array_equal(loaded[:4, PROCESS_ON], [0, 1, 1, 0])
    assert np.isnan(loaded[4, PROCESS_ON])
    # Not every sample carries it: the demonstration has no process signal.
    assert store.load_demonstration(demo).process_on is None
    demo = store.create_demo("p", "t2")
    store.write_batch(SampleBatch(blocks=[SampleBlock(demo, 0, data)]))
    demonstration = store.load_demonstration(demo)
    np.testing.assert_array_equal(demonstration.process_on, [0, 1, 1, 0])
    np.testing.assert_allclose(demonstration.process_level, [0.0, 0.7, 0.8, 0.0])


def _skill(process: ProcessProfile | None) -> Skill:
    times = np.linspace(0.0, 1.0, 11)
    positions = np.column_stack([times, np.zeros(11), np.zeros(11)])
    trajectory = GeneralizedTrajectory(
        times, positions, None, times[[0, -1]], positions[[0, -1]], process
    )
    switches = () if process is None else (ProcessSwitch(True, 0.2, 200.0, 3.5, 4),)
    report = LearnReport(
        features="pos",
        n_demos=4,
        n_keypoints=2,
        n_states=1,
        crf=FeatureSetScore((0.9,) * 4),
        hmm=None,
        reference_demo=0,
        keypoint_times=((0.0, 1.0),) * 4,
        process_switches=switches,
        process_demos=0 if process is None else 4,
    )
    return Skill(trajectory, report)


def test_a_skill_keeps_its_process_profile_and_report(tmp_path):
    store = Store(tmp_path / "db.sqlite")
    process = ProcessProfile(
        switch_times=np.array([0.2, 0.7]),
        switch_on=np.array([True, False]),
        level=np.where((np.linspace(0, 1, 11) >= 0.2) & (np.linspace(0, 1, 11) < 0.7), 0.8, 0.0),
        switch_path=np.array([0.2, 0.7]),
        spread=np.array([0.0035, 0.002]),
        n_demos=np.array([4, 3]),
        n_signal_demos=4,
    )
    store.store_skill("with", _skill(process), demo_ids=[1, 2, 3, 4], task="painting")
    store.store_skill("without", _skill(None), demo_ids=[1, 2, 3, 4], task="painting")
    _, skill = store.load_skill("with")
    got = skill.trajectory.process
    assert got is not None
    np.testing.assert_allclose(got.switch_times, [0.2, 0.7])
    np.testing.assert_array_equal(got.switch_on, [True, False])
    np.testing.assert_array_equal(got.n_demos, [4, 3])
    assert got.n_signal_demos == 4
    np.testing.assert_array_equal(got.on_at(np.array([0.1, 0.3, 0.8])), [False, True, False])
    assert skill.report.process_switches == (ProcessSwitch(True, 0.2, 200.0, 3.5, 4),)
    assert skill.report.process_spread_mm == pytest.approx(3.5)
    _, plain = store.load_skill("without")
    assert plain.trajectory.process is None and plain.report.process_switches == ()


def test_a_block_keeps_its_width_and_a_wrong_width_is_refused(tmp_path):
    # A caller's block without the process columns is stored as such (read back: not
    # recorded); it was once stored as full width and became unreadable.
    store = Store(tmp_path / "db.sqlite")
    demo = store.create_demo("p", "t")
    legacy = np.zeros((3, LEGACY_N_COLUMNS))
    legacy[:, 0] = [0.0, 0.01, 0.02]
    store.write_batch(SampleBatch(blocks=[SampleBlock(demo, 0, legacy)]))
    loaded = store.demo_samples(demo)
    assert loaded.shape == (3, N_COLUMNS)
    np.testing.assert_array_equal(loaded[:, :LEGACY_N_COLUMNS], legacy)
    assert np.isnan(loaded[:, PROCESS_ON]).all() and np.isnan(loaded[:, PROCESS_LEVEL]).all()
    with pytest.raises(ValueError, match="needs 11 columns"):
        store.write_batch(SampleBatch(blocks=[SampleBlock(demo, 3, np.zeros((2, 5)))]))
    assert store.demo_samples(demo).shape == (3, N_COLUMNS)  # nothing written
    store.close()
