"""Whole-path IK and planning: rejection with the first failing waypoint, continuity, bad input."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from skillcell.learning.skill import GeneralizedTrajectory
from skillcell.learning.synthetic import generate
from skillcell.robot.calibration import CellCalibration, Frame
from skillcell.robot.ik import IKSolver
from skillcell.robot.limits import JointLimits
from skillcell.robot.model import RobotModel
from skillcell.robot.path_ik import JointPath, PathIKFailure, PathIKOptions, PathIKSolver
from skillcell.robot.plan import MotionPlan, PlanError, plan_motion


@pytest.fixture(scope="module")
def ur5() -> RobotModel:
    calibration = CellCalibration.default("ur5")
    return RobotModel.load("ur5", calibration.flange_T_tcp.to_se3())


@pytest.fixture(scope="module")
def painting() -> GeneralizedTrajectory:
    intended = generate("painting", n_demos=1).intended
    n = 400  # the first 4 s: the start of the contour
    return GeneralizedTrajectory.from_path(
        intended.times[:n], intended.positions[:n], intended.orientations[:n]
    )


def test_painting_path_solves_within_limits_and_continuous(ur5, painting):
    calibration = CellCalibration.default("ur5")
    solver = IKSolver(ur5, mode="5d")
    targets = calibration.trajectory_targets(painting)
    path = PathIKSolver(solver).solve(targets, ur5.home)
    assert isinstance(path, JointPath)
    assert path.q.shape == (len(targets), 6)
    reached = ur5.tcp_positions(path.q)
    expected = np.array([t.translation for t in targets])
    assert np.max(np.linalg.norm(reached - expected, axis=1)) < 1e-5
    assert path.max_joint_step <= PathIKOptions().max_joint_step
    assert np.max(np.abs(np.diff(path.q, axis=0))) == pytest.approx(path.max_joint_step)
    assert path.limit_distance >= solver.limits.position_margin - 1e-12


def test_unreachable_path_is_rejected_with_the_first_failing_waypoint(ur5, painting):
    calibration = CellCalibration.default("ur5")
    targets = calibration.trajectory_targets(painting)
    first_bad = 250
    for i in range(first_bad, len(targets)):
        # From waypoint 250 on, the panel is 2 m further away: far out of the UR5's reach.
        targets[i] = pin.SE3(targets[i].rotation, targets[i].translation + np.array([2.0, 0, 0]))
    result = PathIKSolver(IKSolver(ur5, mode="5d")).solve(targets, ur5.home)
    assert isinstance(result, PathIKFailure)
    assert result.kind == "unreachable"
    assert result.index == first_bad
    np.testing.assert_allclose(result.position, targets[first_bad].translation)
    assert result.position_error > 0.5
    assert f"waypoint {first_bad}" in result.reason


def test_plan_motion_rejects_a_placement_out_of_reach_before_anything_moves(ur5, painting):
    base = CellCalibration.default("ur5")
    far = CellCalibration(base_T_tracker=Frame((2.5, 0.0, 0.0), base.base_T_tracker.quaternion))
    plan = plan_motion(painting, ur5, far)
    assert isinstance(plan, PlanError)
    assert plan.kind == "unreachable"
    assert plan.index == 0
    assert plan.position is not None and plan.position[0] > 2.0


def test_a_configuration_flip_is_detected_at_its_waypoint(ur5, painting):
    calibration = CellCalibration.default("ur5")
    targets = calibration.trajectory_targets(painting)[:120]
    flip = 60
    turn = pin.SE3(pin.utils.rotate("z", math.pi * 0.9), np.zeros(3))
    for i in range(flip, len(targets)):
        targets[i] = targets[i] * turn  # the tool spins 162° about its axis in one sample
    result = PathIKSolver(IKSolver(ur5, mode="6d")).solve(targets, ur5.home)
    assert isinstance(result, PathIKFailure)
    assert result.kind == "discontinuity"
    assert result.index == flip
    assert "jumps" in result.reason
    # The same path in 5-D mode has no flip: rotation about the tool axis is free.
    assert isinstance(PathIKSolver(IKSolver(ur5, mode="5d")).solve(targets, ur5.home), JointPath)


def test_jump_bound_is_enforced(ur5, painting):
    calibration = CellCalibration.default("ur5")
    targets = calibration.trajectory_targets(painting)[:200]
    strict = PathIKOptions(max_joint_step=1e-4)
    result = PathIKSolver(IKSolver(ur5, mode="5d"), strict).solve(targets, ur5.home)
    assert isinstance(result, PathIKFailure) and result.kind == "discontinuity"
    relaxed = PathIKSolver(IKSolver(ur5, mode="5d")).solve(targets, ur5.home)
    assert isinstance(relaxed, JointPath)
    steps = np.max(np.abs(np.diff(relaxed.q, axis=0)), axis=1)
    # The strict solve failed exactly where the relaxed path first moves more than the bound.
    assert result.index == int(np.argmax(steps > 1e-4)) + 1


def _trajectory(times, positions, orientations=None) -> GeneralizedTrajectory:
    return GeneralizedTrajectory(
        np.asarray(times), np.asarray(positions), orientations, np.zeros(0), np.zeros((0, 3))
    )


def test_bad_requests_are_plan_errors_not_exceptions(ur5, painting):
    n = 50
    good_t, good_p = painting.times[:n], painting.positions[:n]
    nan_p = good_p.copy()
    nan_p[10, 1] = np.nan
    dup_t = good_t.copy()
    dup_t[20] = dup_t[19]
    cases = {
        "invalid_trajectory": [
            _trajectory(good_t, nan_p),
            _trajectory(dup_t, good_p),
            _trajectory(good_t[:3], good_p[:3]),
            _trajectory(good_t, good_p[:, :2]),
            _trajectory(good_t, good_p, np.zeros((n, 4))),
        ],
    }
    for kind, trajectories in cases.items():
        for trajectory in trajectories:
            result = plan_motion(trajectory, ur5)
            assert isinstance(result, PlanError) and result.kind == kind, result
    short = _trajectory(good_t, good_p, painting.orientations[:n])
    assert plan_motion(short, ur5, speed_scale=0.0).kind == "invalid_request"
    assert plan_motion(short, ur5, speed_scale=float("nan")).kind == "invalid_request"
    assert plan_motion(short, "no-such-robot").kind == "invalid_request"
    assert plan_motion(short, ur5, q_start=np.zeros(5)).kind == "invalid_start"
    assert plan_motion(short, ur5, q_start=np.full(6, 10.0)).kind == "invalid_start"
    assert isinstance(plan_motion(short, ur5), MotionPlan)


def test_calibration_and_limits_round_trip_through_dicts(ur5):
    calibration = CellCalibration(
        base_T_tracker=Frame.from_rpy((0.4, 0.1, -0.2), (0.1, -0.2, 1.5)),
        placement=Frame((0.05, 0.0, 0.0)),
    )
    again = CellCalibration.from_dict(calibration.to_dict())
    assert again == calibration
    partial = CellCalibration.from_dict({"placement": {"position": [0.0, 0.1, 0.0]}}, "ur5")
    assert partial.base_T_tracker == CellCalibration.default("ur5").base_T_tracker
    points = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.2]])
    moved = partial.tracker_to_base(points)
    np.testing.assert_allclose(
        moved[1] - moved[0],
        partial.base_T_tracker.to_se3().rotation @ np.array([0.1, 0.0, 0.2]),
        atol=1e-12,
    )
    limits = JointLimits.for_robot(ur5, acceleration=3.0)
    assert np.all(limits.acceleration == 3.0)
    assert JointLimits.from_dict(limits.to_dict()).to_dict() == limits.to_dict()
    with pytest.raises(ValueError, match="unknown limit keys"):
        JointLimits.from_dict({"speed": 1.0}, ur5)
    with pytest.raises(ValueError, match="positive"):
        JointLimits.for_robot(ur5, jerk=-1.0)


@pytest.mark.parametrize("name", ["ur5", "ur10", "panda", "kinova"])
def test_default_calibration_reaches_both_synthetic_tasks_comfortably(name):
    calibration = CellCalibration.default(name)
    robot = RobotModel.load(name, calibration.flange_T_tcp.to_se3())
    # Every other sample (50 Hz): twice the per-sample jump bound, same joint speed.
    solver = PathIKSolver(IKSolver(robot, mode="5d"), PathIKOptions(max_joint_step=0.2))
    for task in ("painting", "peening"):
        intended = generate(task, n_demos=1).intended
        every = slice(None, None, 2)
        targets = calibration.tcp_targets(intended.positions[every], intended.orientations[every])
        path = solver.solve(targets, robot.home)
        assert isinstance(path, JointPath), f"{name} {task}: {path}"
        assert path.manipulability.min() > 0.01, f"{name} {task} near a singularity"
        assert path.limit_distance > 0.1, f"{name} {task} close to a joint limit"
