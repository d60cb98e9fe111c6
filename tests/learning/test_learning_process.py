"""The process signal generalized with the trajectory (learning/process.py)."""

from __future__ import annotations

import numpy as np
import pytest

from skillcell.learning import LearnConfig, generate, learn_skill
from skillcell.learning.demonstration import Demonstration, InvalidDemonstrationError
from skillcell.learning.process import ProcessSignalGeneralizer, demonstration_profile
from skillcell.learning.skill import GeneralizedTrajectory

TIMES = np.linspace(0.0, 10.0, 1001)  # 10 ms steps
PATH = 0.1 * TIMES  # 0.1 m/s


def square(on_times: list[tuple[float, float]]) -> np.ndarray:
    row = np.zeros(TIMES.size)
    for start, end in on_times:
        row[(start <= TIMES) & (end > TIMES)] = 1.0
    return row


def test_consensus_is_the_median_switch_and_its_spread_is_in_path_units():
    shifts = np.array([-0.03, -0.01, 0.0, 0.01, 0.05])
    on = np.stack([square([(2.0 + d, 5.0 + d)]) for d in shifts])
    model = ProcessSignalGeneralizer().fit(on, TIMES, PATH)
    np.testing.assert_array_equal(model.switch_on_, [True, False])
    # Switches land on the average's samples (10 ms): the median demo's, within a sample.
    np.testing.assert_allclose(model.switch_times_, [2.0, 5.0], atol=0.011)
    np.testing.assert_allclose(model.switch_path_, 0.1 * model.switch_times_)
    expected = np.std(0.1 * shifts)
    np.testing.assert_allclose(model.spread_, expected, rtol=0.3)
    np.testing.assert_array_equal(model.n_demos_, [5, 5])
    assert model.n_signal_demos_ == 5


def test_demos_without_a_signal_and_a_missing_switch_do_not_count():
    rows = [square([(2.0, 5.0), (6.0, 8.0)]) for _ in range(3)]
    rows.append(square([(2.0, 8.0)]))  # blurred two strokes into one
    rows.append(np.full(TIMES.size, np.nan))  # recorded without the signal
    model = ProcessSignalGeneralizer().fit(np.stack(rows), TIMES, PATH)
    assert model.n_signal_demos_ == 4
    np.testing.assert_array_equal(model.switch_on_, [True, False, True, False])
    np.testing.assert_array_equal(model.n_demos_, [4, 3, 3, 4])


def test_a_process_on_from_the_start_switches_on_at_the_first_sample():
    rows = [square([(0.0, 5.0 + d)]) for d in (0.0, 0.02, 0.04)]
    model = ProcessSignalGeneralizer().fit(np.stack(rows), TIMES, PATH)
    np.testing.assert_array_equal(model.switch_on_, [True, False])
    assert model.switch_times_[0] == 0.0 and model.n_demos_[0] == 3
    profile = model.profile(TIMES)
    np.testing.assert_array_equal(profile.on_at(np.array([0.0, 1.0, 6.0])), [True, True, False])
    never = ProcessSignalGeneralizer().fit(np.zeros((2, TIMES.size)), TIMES, PATH)
    assert never.switch_times_.size == 0 and not never.profile(TIMES).on_at(1.0)


def test_a_stutter_shorter_than_the_minimum_spell_is_merged():
    rows = [square([(2.0, 4.0), (4.02, 6.0)]) for _ in range(3)]  # 20 ms release
    model = ProcessSignalGeneralizer(min_spell_s=0.05).fit(np.stack(rows), TIMES, PATH)
    np.testing.assert_array_equal(model.switch_on_, [True, False])


def test_level_profile_is_the_level_of_the_demos_on_and_zero_off():
    on = np.stack([square([(2.0, 5.0)])] * 3)
    level = on * np.array([[0.6], [0.8], [1.0]])
    profile = ProcessSignalGeneralizer().fit(on, TIMES, PATH, level).profile(TIMES)
    assert profile.level[TIMES < 1.9].max() == 0.0
    np.testing.assert_allclose(profile.level[(TIMES > 2.1) & (TIMES < 4.9)], 0.8)
    np.testing.assert_array_equal(profile.on_at(np.array([1.0, 3.0, 6.0])), [False, True, False])


def test_bad_input_is_refused_with_a_reason():
    model = ProcessSignalGeneralizer()
    with pytest.raises(ValueError, match="no demonstration carries"):
        model.fit(np.full((2, TIMES.size), np.nan), TIMES, PATH)
    with pytest.raises(ValueError, match="need on"):
        model.fit(np.zeros((2, 5)), TIMES, PATH)
    with pytest.raises(ValueError, match="increase strictly"):
        model.fit(np.zeros((1, 3)), np.array([0.0, 0.0, 1.0]), np.zeros(3))


def test_demonstrations_refuse_a_bad_process_signal():
    times, positions = TIMES[:5], np.zeros((5, 3))
    with pytest.raises(InvalidDemonstrationError, match=r"within 0\.\.1"):
        Demonstration(times, positions, process_on=np.ones(5), process_level=np.full(5, 1.2))
    with pytest.raises(InvalidDemonstrationError, match="non-finite"):
        Demonstration(
            times, positions, process_on=np.ones(5), process_level=np.array([0, 0, np.nan, 0, 0])
        )
    with pytest.raises(InvalidDemonstrationError, match="0 or 1"):
        Demonstration(times, positions, process_on=np.full(5, 0.5))
    with pytest.raises(InvalidDemonstrationError, match="needs process_on"):
        Demonstration(times, positions, process_level=np.zeros(5))


@pytest.fixture(scope="module")
def painting():
    task = generate("painting", n_demos=6)
    return task, learn_skill(task.demos, LearnConfig.for_task("painting"))


def test_painting_learns_the_intended_strokes_within_a_few_mm(painting):
    task, skill = painting
    process = skill.trajectory.process
    assert process is not None and process.n_signal_demos == 6
    intended = demonstration_profile(task.intended)
    assert len(process.switch_times) == len(intended.switch_times) == 18  # 9 strokes
    np.testing.assert_array_equal(process.switch_on, intended.switch_on)
    # Along the path: the learned and the intended paths differ in length by a few mm over
    # 4.5 m, so compare as fractions of each path's length.
    learned_fraction = process.switch_path / skill.trajectory.path_length()[-1]
    path = GeneralizedTrajectory.from_path(task.intended.times, task.intended.positions)
    intended_fraction = intended.switch_path / path.path_length()[-1]
    error_mm = (learned_fraction - intended_fraction) * path.path_length()[-1] * 1e3
    assert np.max(np.abs(error_mm)) < 10.0, error_mm
    report = skill.report
    assert report.process_demos == 6 and len(report.process_switches) == 18
    assert 0.5 < report.process_spread_mm < 20.0  # human timing: tens of ms at ~0.27 m/s


def test_demos_without_a_process_signal_learn_as_before(painting):
    task, with_signal = painting
    plain = [Demonstration(d.times, d.positions, d.orientations, d.name) for d in task.demos]
    skill = learn_skill(plain, LearnConfig.for_task("painting"))
    assert skill.trajectory.process is None and skill.report.process_switches == ()
    np.testing.assert_array_equal(skill.trajectory.positions, with_signal.trajectory.positions)
