import numpy as np
import pytest

from harness.demo_sets import short_task
from skillcell.learning.config import LearnConfig
from skillcell.learning.demonstration import Demonstration
from skillcell.learning.dtw import aligned_rms
from skillcell.learning.generalization import position_medoid
from skillcell.learning.pipeline import Progress, learn_skill, prepare

N_SAMPLES = 600  # the first ~5 strokes of each peening demo: a small but real problem


@pytest.fixture(scope="module")
def short_peening():
    return short_task("peening", n_demos=4, seed=3, n_samples=N_SAMPLES)


@pytest.fixture(scope="module")
def learned(short_peening):
    events: list[Progress] = []
    config = LearnConfig.for_task("peening", n_jobs=1)
    skill = learn_skill(short_peening, config, progress=events.append)
    return skill, events


def test_report_is_consistent(learned, short_peening):
    skill, _ = learned
    report = skill.report
    assert report.n_demos == 4 and report.features == "pos,vel"
    assert report.n_keypoints >= 5 and report.n_states == report.n_keypoints - 1
    assert len(report.crf.per_demo) == 4 and len(report.hmm.per_demo) == 4
    assert all(0.0 <= cr <= 1.0 for cr in report.crf.per_demo + report.hmm.per_demo)
    assert report.crf.mean > 0.8  # a short waving task is easy to label
    assert report.reference_demo == position_medoid(short_peening)
    for demo, times in zip(short_peening, report.keypoint_times, strict=True):
        assert len(times) == report.n_keypoints
        assert times[0] == 0.0 and times[-1] == pytest.approx(demo.duration)
        assert np.all(np.diff(times) >= 0)
    assert set(report.seconds) >= {"preparation", "crf", "hmm", "generalization", "total"}
    assert any("vy" in w for w in report.warnings)


def test_trajectory_on_the_median_timing_and_close_to_the_demos(learned, short_peening):
    skill, _ = learned
    trajectory = skill.trajectory
    # Uniform samples at the demos' rate over their median timing.
    assert trajectory.times[0] == 0.0
    steps = np.diff(trajectory.times)
    np.testing.assert_allclose(steps, 1.0 / short_peening[0].sample_rate, rtol=0.05)
    durations = sorted(d.duration for d in short_peening)
    assert durations[0] <= trajectory.times[-1] <= durations[-1]
    assert trajectory.positions.shape == (trajectory.times.shape[0], 3)
    np.testing.assert_allclose(np.linalg.norm(trajectory.orientations, axis=1), 1.0)
    # The generalization sits among the demos: nearer to each than the demos are to each other.
    to_generalized = [aligned_rms(d.positions, trajectory.positions) for d in short_peening]
    between = [
        aligned_rms(a.positions, b.positions)
        for a in short_peening
        for b in short_peening
        if a is not b
    ]
    assert np.mean(to_generalized) < np.mean(between)
    assert np.all(np.diff(trajectory.keypoint_times) >= 0)


def test_progress_reports_every_fold(learned):
    _, events = learned
    crf_folds = [e.fold for e in events if e.stage == "crf"]
    assert crf_folds == [1, 2, 3, 4]
    assert events[-1].stage == "done"


def test_initial_labels_are_left_to_right_from_the_first_state(short_peening):
    data = prepare(short_peening, LearnConfig.for_task("peening"))
    for labels in data.labels:
        assert labels[0] == 0 and labels[-1] == data.n_states - 1
        assert set(np.diff(labels)) <= {0, 1}
    assert data.symbols[0].shape[1] == 5  # x, y, z, vx, vz (vy dropped)


def test_context_columns_multiply_the_symbol_columns(short_peening):
    data = prepare(short_peening, LearnConfig.for_task("peening", context=2))
    assert data.symbols[0].shape[1] == 5 * 5
    assert len(data.n_symbols) == 25


def test_bad_input_is_a_clear_value_error(short_peening):
    with pytest.raises(ValueError, match="at least 3"):
        learn_skill(short_peening[:2])
    no_orientation = [Demonstration(d.times, d.positions, None, d.name) for d in short_peening]
    with pytest.raises(ValueError, match="orientations"):
        learn_skill(no_orientation, LearnConfig(features="pos,vel,orient"))
    tiny = [Demonstration(d.times[:10], d.positions[:10], None, d.name) for d in short_peening]
    with pytest.raises(ValueError, match="samples"):
        learn_skill(tiny)
    with pytest.raises(ValueError, match="feature"):
        LearnConfig(features="pos,acc")


def test_presets():
    assert (
        LearnConfig.for_task("painting").n_symbols,
        LearnConfig.for_task("painting").n_keypoint_clusters,
    ) == (32, 32)
    assert (
        LearnConfig.for_task("peening").n_symbols,
        LearnConfig.for_task("peening").n_keypoint_clusters,
    ) == (16, 4)
    plain = LearnConfig.for_task("peening").plain()
    assert not plain.rich
    with pytest.raises(ValueError):
        LearnConfig.for_task("welding")
