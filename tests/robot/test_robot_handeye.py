"""Hand-eye / robot-world calibration: exact recovery, accuracy under noise, refusals."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from harness.handeye_sets import X_TRUE, Y_TRUE, flange_poses, measurements, spoil
from skillcell.robot.calibration import CellCalibration
from skillcell.robot.calibration_poses import (
    CalibrationPoses,
    PoseGenerationError,
    PoseOptions,
    WorkingVolume,
    generate_calibration_poses,
)
from skillcell.robot.handeye import (
    HandEyeError,
    HandEyeOptions,
    HandEyeResult,
    closed_form,
    pose_set_conditioning,
    se3_distance,
    solve_handeye,
)
from skillcell.robot.model import RobotModel


def test_noise_free_data_is_recovered_exactly():
    a_list = flange_poses(12)
    result = solve_handeye(a_list, measurements(a_list))
    assert isinstance(result, HandEyeResult), result
    for estimate, truth in ((result.base_T_tracker, Y_TRUE), (result.flange_T_marker, X_TRUE)):
        distance, angle = se3_distance(estimate, truth)
        assert distance < 1e-9 and angle < 1e-9
    assert result.position_residuals_mm.max() < 1e-6
    assert result.loo_position_mm.shape == (12,) and result.loo_position_mm.max() < 1e-6


def test_closed_form_alone_is_exact_without_noise():
    a_list = flange_poses(6, seed=3)
    x, y = closed_form(a_list, measurements(a_list))
    assert se3_distance(x, X_TRUE)[0] < 1e-9 and se3_distance(y, Y_TRUE)[1] < 1e-9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_accuracy_under_tracker_noise(seed):
    """One 0.1 mm / 0.05° sample per pose, 12 poses: Y within 0.5 mm and 0.1°."""
    a_list = flange_poses(12, seed=seed)
    result = solve_handeye(a_list, measurements(a_list, 0.1, 0.05, seed=seed + 10))
    assert isinstance(result, HandEyeResult), result
    distance, angle = se3_distance(result.base_T_tracker, Y_TRUE)
    assert distance < 0.5e-3 and math.degrees(angle) < 0.1
    # The residuals reflect the noise: about the noise level, not zero, not far above.
    assert 0.02 < np.sqrt(np.mean(result.position_residuals_mm**2)) < 0.6
    # Leaving a pose out predicts it worse than fitting it, within a few noise levels.
    assert np.median(result.loo_position_mm) >= np.median(result.position_residuals_mm)
    assert result.loo_position_mm.max() < 1.5
    summary = result.summary()
    assert summary["worst_pose"] == result.worst_pose and 0 <= result.worst_pose < 12


def test_the_leave_one_out_check_finds_a_bad_pose():
    """A pose whose marker slipped by 3 mm: its residual and its left-out error stand out; with
    the screen off (``max_left_out=0``) the set is refused as a whole, naming it."""
    a_list = flange_poses(12, seed=4)
    b_list = measurements(a_list, 0.1, 0.05, seed=5)
    b_list[7] = pin.SE3(b_list[7].rotation, b_list[7].translation + np.array([0.003, 0, 0]))
    refused = solve_handeye(a_list, b_list, HandEyeOptions(max_left_out=0))
    assert isinstance(refused, HandEyeError) and refused.kind == "residual"
    assert refused.pose == 7 and "worst pose 7" in refused.reason
    assert int(np.argmax(refused.result.loo_position_mm)) == 7
    assert refused.result.loo_position_mm[7] > 2.0
    # By default it is left out and the rest calibrates.
    result = solve_handeye(a_list, b_list)
    assert isinstance(result, HandEyeResult), result
    assert result.left_out == (7,) and result.suspect_pose == 7
    assert int(np.argmax(result.outlier_scores)) == 7
    assert se3_distance(result.base_T_tracker, Y_TRUE)[0] < 0.5e-3


def test_a_robust_loss_limits_the_pull_of_a_bad_pose():
    a_list = flange_poses(12, seed=4)
    b_list = measurements(a_list, 0.1, 0.05, seed=5)
    b_list[7] = pin.SE3(b_list[7].rotation, b_list[7].translation + np.array([0.003, 0, 0]))
    loose = {"max_position_residual_mm": 10.0, "leave_one_out": False}
    plain = solve_handeye(a_list, b_list, HandEyeOptions(**loose))
    robust = solve_handeye(a_list, b_list, HandEyeOptions(loss="soft_l1", **loose))
    assert isinstance(plain, HandEyeResult) and isinstance(robust, HandEyeResult)
    assert (
        se3_distance(robust.base_T_tracker, Y_TRUE)[0]
        < se3_distance(plain.base_T_tracker, Y_TRUE)[0]
    )


def test_residual_threshold_is_configurable():
    a_list = flange_poses(12, seed=6)
    b_list = measurements(a_list, 0.1, 0.05, seed=7)
    strict = solve_handeye(a_list, b_list, HandEyeOptions(max_position_residual_mm=0.01))
    assert isinstance(strict, HandEyeError) and strict.kind == "residual"
    assert "0.01 mm" in strict.reason and strict.result is not None
    assert isinstance(solve_handeye(a_list, b_list), HandEyeResult)


def test_rotations_about_one_axis_are_refused_as_degenerate():
    rng = np.random.default_rng(8)
    a_list = [
        pin.SE3(pin.exp3(np.array([0.0, 0.0, rng.uniform(-1.5, 1.5)])), rng.uniform(-0.3, 0.3, 3))
        for _ in range(12)
    ]
    result = solve_handeye(a_list, measurements(a_list))
    assert isinstance(result, HandEyeError) and result.kind == "degenerate"
    assert "one axis" in result.reason
    spread, largest = pose_set_conditioning(a_list)
    assert spread < 1e-6 and largest > 10.0


def test_too_few_poses_and_too_little_rotation_are_refused():
    a_list = flange_poses(2)
    result = solve_handeye(a_list, measurements(a_list))
    assert isinstance(result, HandEyeError) and result.kind == "too_few_poses"
    assert "at least 3" in result.reason
    a_list = flange_poses(12, tilt_deg=2.0)
    a_list = [pin.SE3(a_list[0].rotation, a.translation) for a in a_list]  # translations only
    result = solve_handeye(a_list, measurements(a_list))
    assert isinstance(result, HandEyeError) and result.kind == "too_little_rotation"


def test_bad_input_is_an_error_value():
    a_list = flange_poses(5)
    assert solve_handeye(a_list, measurements(a_list)[:4]).kind == "invalid_input"
    matrices = np.array([a.homogeneous for a in a_list])
    matrices[2, 0, 0] = np.nan
    result = solve_handeye(matrices, measurements(a_list))
    assert isinstance(result, HandEyeError) and "base_T_flange[2]" in result.reason
    matrices = np.array([a.homogeneous for a in a_list])
    matrices[1, :3, :3] *= 2.0
    assert "orthonormal" in solve_handeye(matrices, measurements(a_list)).reason


@pytest.fixture(scope="module")
def ur5():
    return RobotModel.load("ur5")


def test_generated_poses_are_reachable_in_volume_and_well_conditioned(ur5):
    prior = CellCalibration.default("ur5").base_T_tracker.to_se3()
    volume = WorkingVolume((0.0, 0.0, 0.35), 0.15)
    poses = generate_calibration_poses(ur5, prior, volume, PoseOptions(n_poses=12, seed=1))
    assert isinstance(poses, CalibrationPoses), poses
    assert poses.q.shape == (12, 6)
    assert np.all(poses.q > ur5.lower + 0.1) and np.all(poses.q < ur5.upper - 0.1)
    assert poses.axis_spread >= 0.3
    markers = np.array([prior.actInv(m).translation for m in poses.base_T_marker_expected])
    assert np.all(np.linalg.norm(markers - volume.center, axis=1) <= volume.radius + 1e-9)
    gaps = np.linalg.norm(markers[:, None] - markers[None], axis=2) + np.eye(12)
    assert gaps.min() >= 0.06
    data = ur5.new_data()
    for q, flange in zip(poses.q, poses.base_T_flange, strict=True):
        assert se3_distance(ur5.tcp_pose(q, data), flange)[0] < 1e-9
    # And they calibrate: noisy measurements at these poses give the truth back.
    result = solve_handeye(poses.base_T_flange, measurements(poses.base_T_flange, 0.1, 0.05))
    assert isinstance(result, HandEyeResult)
    assert se3_distance(result.base_T_tracker, Y_TRUE)[0] < 0.5e-3


def test_a_volume_out_of_reach_gives_a_reason(ur5):
    prior = CellCalibration.default("ur5").base_T_tracker.to_se3()
    far = WorkingVolume((3.0, 0.0, 0.0), 0.1)
    result = generate_calibration_poses(ur5, prior, far, PoseOptions(max_candidates=30))
    assert isinstance(result, PoseGenerationError) and result.kind == "unreachable"
    assert "0 of 12" in result.reason


# ------------------------------------------------------------------ a pose that stands out

ORDINARY = [
    (n, tilt, seed)
    for n, tilt in ((12, 35.0), (15, 35.0), (20, 35.0), (15, 12.0))
    for seed in range(5)
]


def within_usual_accuracy(result: HandEyeResult) -> bool:
    """The noisy single-sample accuracy of 12 poses: Y within 0.5 mm, 0.1°; X too."""
    y_mm, y_rad = se3_distance(result.base_T_tracker, Y_TRUE)
    x_mm, x_rad = se3_distance(result.flange_T_marker, X_TRUE)
    return max(y_mm, x_mm) < 0.5e-3 and math.degrees(max(y_rad, x_rad)) < 0.1


@pytest.mark.parametrize(("n", "tilt", "seed"), ORDINARY)
def test_an_ordinary_noisy_set_keeps_every_pose(n, tilt, seed):
    """0.1 mm / 0.05° noise, 12-20 poses, wide or small rotations: no pose is left out, every
    score stays far below the ratio 6 (over 240 such sets the largest was 3.77)."""
    a_list = flange_poses(n, seed=seed, tilt_deg=tilt)
    result = solve_handeye(a_list, measurements(a_list, 0.1, 0.05, seed=seed + 100))
    assert isinstance(result, HandEyeResult), result
    assert result.left_out == () and result.suspect_pose is None
    assert result.outlier_scores.shape == (n,) and result.outlier_scores.max() < 4.5
    assert result.summary()["left_out"] == []


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize(("mm", "deg"), [(5.0, 0.0), (0.0, 2.0), (5.0, 2.0)])
def test_one_bad_pose_among_15_is_named_and_left_out(seed, mm, deg):
    a_list = flange_poses(15, seed=seed)
    b_list = measurements(a_list, 0.1, 0.05, seed=seed + 100)
    rng = np.random.default_rng(seed)
    bad = int(rng.integers(15))
    b_list[bad] = spoil(b_list[bad], rng, mm, deg)
    result = solve_handeye(a_list, b_list)
    assert isinstance(result, HandEyeResult), result
    assert result.left_out == (bad,) and result.suspect_pose == bad
    (reason,) = result.left_out_reasons
    assert reason.startswith(f"pose {bad} is ") and "median residual" in reason
    assert any(w.startswith("left out: pose") for w in result.warnings)
    assert within_usual_accuracy(result)
    # The figures: the pose left out keeps its (large) error; the summary is over the others.
    assert result.n_poses == 15 and result.used.sum() == 14 and result.worst_pose != bad
    assert result.loo_position_mm[bad] == pytest.approx(result.position_residuals_mm[bad])
    summary = result.summary()
    assert summary["left_out"] == [bad] and summary["max_position_mm"] < 1.0


def test_two_bad_poses_are_refused_naming_both():
    a_list = flange_poses(15, seed=7)
    b_list = measurements(a_list, 0.1, 0.05, seed=8)
    rng = np.random.default_rng(9)
    b_list[3] = spoil(b_list[3], rng, mm=5.0)
    b_list[11] = spoil(b_list[11], rng, deg=2.0)
    refused = solve_handeye(a_list, b_list)
    assert isinstance(refused, HandEyeError) and refused.kind == "outliers", refused
    assert set(refused.poses) == {3, 11} and refused.pose == refused.poses[0]
    assert "at most 1 may be" in refused.reason and "measure them again" in refused.reason
    assert refused.result is not None and refused.result.left_out == (refused.poses[0],)
    # Allowed two, both go and the rest calibrates.
    result = solve_handeye(a_list, b_list, HandEyeOptions(max_left_out=2))
    assert isinstance(result, HandEyeResult) and set(result.left_out) == {3, 11}
    assert within_usual_accuracy(result)


def test_a_bad_pose_the_rest_cannot_do_without_is_refused():
    """Twelve poses turn about the vertical only; the one that tilts is also the bad one: left
    out, the rest would be degenerate, so the set is refused, naming it."""
    rng = np.random.default_rng(10)
    a_list = [
        pin.SE3(pin.exp3(np.array([0.0, 0.0, rng.uniform(-1.5, 1.5)])), rng.uniform(-0.2, 0.2, 3))
        for _ in range(12)
    ]
    a_list.append(pin.SE3(pin.exp3(np.array([0.6, 0.0, 0.3])), np.array([0.1, 0.0, 0.1])))
    b_list = measurements(a_list, 0.1, 0.05, seed=11)
    b_list[12] = spoil(b_list[12], rng, mm=5.0, deg=2.0)
    refused = solve_handeye(a_list, b_list)
    assert isinstance(refused, HandEyeError) and refused.kind == "degenerate", refused
    assert refused.pose == 12 and refused.poses == (12,)
    assert refused.reason.startswith("pose 12 is ") and "without it: all relative" in refused.reason


def test_a_bad_pose_leaving_too_few_is_refused():
    a_list = flange_poses(15, seed=12)
    b_list = measurements(a_list, 0.1, 0.05, seed=13)
    b_list[5] = spoil(b_list[5], np.random.default_rng(14), mm=5.0)
    refused = solve_handeye(a_list, b_list, HandEyeOptions(min_poses=15))
    assert isinstance(refused, HandEyeError) and refused.kind == "too_few_poses", refused
    assert refused.poses == (5,) and "without it: 14 poses, at least 15 needed" in refused.reason


def test_a_small_set_is_not_screened():
    """Below ``screen_min_poses`` the residuals cannot tell a bad pose from an influential
    one: the set is judged whole, as before."""
    a_list = flange_poses(7, seed=15)
    b_list = measurements(a_list, 0.1, 0.05, seed=16)
    b_list[2] = spoil(b_list[2], np.random.default_rng(17), mm=5.0)
    refused = solve_handeye(a_list, b_list)
    assert isinstance(refused, HandEyeError) and refused.kind == "residual"
    assert refused.result.left_out == () and refused.result.outlier_scores.shape == (7,)


def test_a_pose_just_over_the_thresholds_is_left_out_when_the_rest_then_passes():
    """0.6° off among 15: its score may stay under the ratio while its residual breaks the
    0.5° threshold; it is the worst pose and the most disagreeing, and without it the rest
    passes: left out, saying so, rather than the set refused."""
    a_list = flange_poses(15, seed=2005)
    b_list = measurements(a_list, 0.1, 0.05, seed=6005)
    rng = np.random.default_rng(5)
    bad = int(rng.integers(15))
    b_list[bad] = spoil(b_list[bad], rng, deg=0.6)
    result = solve_handeye(a_list, b_list)
    assert isinstance(result, HandEyeResult), result
    assert result.left_out == (bad,) and result.outlier_scores[bad] <= 6.0
    assert "exceed the residual thresholds, without it they do not" in result.left_out_reasons[0]
    assert within_usual_accuracy(result)
    refused = solve_handeye(a_list, b_list, HandEyeOptions(max_left_out=0))
    assert isinstance(refused, HandEyeError) and refused.kind == "residual"
    assert refused.pose == bad
