"""IK: round trips through forward kinematics, 5-D mode, joint limits."""

from __future__ import annotations

import math
import os
import re

import numpy as np
import pinocchio as pin
import pytest

from skillcell.robot.ik import IKSolver
from skillcell.robot.limits import JointLimits
from skillcell.robot.model import RobotModel, RobotModelError


@pytest.fixture(scope="module")
def ur5() -> RobotModel:
    return RobotModel.load("ur5")


@pytest.fixture(scope="module")
def panda() -> RobotModel:
    return RobotModel.load("panda")


def _random_targets(robot: RobotModel, solver: IKSolver, n: int, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q_true = rng.uniform(solver.limits.safe_lower, solver.limits.safe_upper)
        yield (
            robot.tcp_pose(q_true),
            rng.uniform(solver.limits.safe_lower, solver.limits.safe_upper),
        )


@pytest.mark.parametrize("name", ["ur5", "panda"])
def test_cold_solve_round_trip_reaches_the_pose(name, ur5, panda):
    robot = ur5 if name == "ur5" else panda
    solver = IKSolver(robot)
    rng = np.random.default_rng(1)
    for target, q0 in _random_targets(robot, solver, 40, seed=7):
        result = solver.solve_cold(target, q0, rng)
        assert result.success, result.reason
        reached = robot.tcp_pose(result.q)
        assert np.linalg.norm(reached.translation - target.translation) < 1e-5
        assert np.linalg.norm(pin.log3(reached.rotation.T @ target.rotation)) < 1e-4
        assert np.all(result.q >= solver.limits.safe_lower - 1e-12)
        assert np.all(result.q <= solver.limits.safe_upper + 1e-12)
        # The reported errors are the true ones.
        assert result.position_error == pytest.approx(
            np.linalg.norm(reached.translation - target.translation), abs=1e-9
        )


def test_five_d_mode_ignores_rotation_about_the_tool_axis(ur5):
    solver = IKSolver(ur5, mode="5d")
    rng = np.random.default_rng(3)
    target = ur5.tcp_pose(np.array([0.3, -1.2, 1.4, -1.8, -1.5, 0.4]))
    twisted = target * pin.SE3(pin.utils.rotate("z", 1.3), np.zeros(3))
    start = ur5.home
    a = solver.solve(target, start)
    b = solver.solve(twisted, start)
    assert a.success and b.success
    # Same position and tool axis, and the twist makes no difference to the 5-D problem.
    np.testing.assert_allclose(a.q, b.q, atol=1e-9)
    reached = ur5.tcp_pose(b.q)
    assert np.linalg.norm(reached.translation - twisted.translation) < 1e-5
    axis_angle = math.acos(min(1.0, float(reached.rotation[:, 2] @ twisted.rotation[:, 2])))
    assert axis_angle < 1e-4
    # ... while the full 6-D solution of the twisted target really turns the wrist.
    full = IKSolver(ur5, mode="6d").solve_cold(twisted, start, rng)
    assert full.success
    twist_left = pin.log3(ur5.tcp_pose(b.q).rotation.T @ twisted.rotation)
    assert abs(twist_left[2]) > 0.5  # 5-D left the twist alone
    assert np.linalg.norm(pin.log3(ur5.tcp_pose(full.q).rotation.T @ twisted.rotation)) < 1e-4


def test_five_d_round_trip_on_panda(panda):
    solver = IKSolver(panda, mode="5d")
    rng = np.random.default_rng(5)
    for target, q0 in _random_targets(panda, solver, 20, seed=11):
        result = solver.solve_cold(target, q0, rng)
        assert result.success, result.reason
        reached = panda.tcp_pose(result.q)
        assert np.linalg.norm(reached.translation - target.translation) < 1e-5
        assert float(reached.rotation[:, 2] @ target.rotation[:, 2]) > math.cos(1e-4)


def test_out_of_reach_target_fails_as_a_value(ur5):
    solver = IKSolver(ur5)
    far = pin.SE3(np.eye(3), np.array([3.0, 0.0, 0.5]))
    result = solver.solve_cold(far, ur5.home, np.random.default_rng(0))
    assert not result.success
    assert result.position_error > 1.0
    assert "no solution" in result.reason


def test_solutions_respect_tightened_limits(ur5):
    limits = JointLimits.for_robot(ur5, position_margin=0.05)
    solver = IKSolver(ur5, limits)
    target = ur5.tcp_pose(np.array([0.2, -1.0, 1.2, -1.7, -1.5, 0.3]))
    result = solver.solve(target, ur5.home)
    assert result.success
    assert np.all(result.q >= ur5.lower + 0.05 - 1e-12)
    assert np.all(result.q <= ur5.upper - 0.05 + 1e-12)


def test_robot_loading_locks_fingers_and_unwraps_continuous_joints():
    panda = RobotModel.load("panda")
    assert panda.n_joints == 7 and panda.model.nq == panda.model.nv
    kinova = RobotModel.load("kinova")
    assert kinova.model.nq == kinova.model.nv == 6
    assert kinova.upper[0] == pytest.approx(2 * math.pi)
    with pytest.raises(RobotModelError, match="unknown robot"):
        RobotModel.load("no-such-robot")


def test_a_urdf_is_parsed_once_per_version_and_each_robot_keeps_its_own_model(tmp_path):
    """The service's components each load the cell's robot: one parse per file version, and
    each RobotModel still owns its Pinocchio model (another TCP on one leaves the other's)."""
    import shutil

    from skillcell.robot.model import _example_robot_urdf, _parsed_urdf

    source, package_dirs = _example_robot_urdf("ur5")
    urdf = tmp_path / "cell_robot.urdf"
    shutil.copy(source, urdf)
    first = RobotModel.from_urdf(urdf, list(package_dirs), flange_frame="tool0")
    hits = _parsed_urdf.cache_info().hits
    second = RobotModel.from_urdf(urdf, list(package_dirs), flange_frame="tool0")
    assert _parsed_urdf.cache_info().hits == hits + 1
    assert second.model is not first.model
    moved = first.with_tcp(pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.1])))
    q = first.home
    assert np.linalg.norm(moved.tcp_pose(q).translation - first.tcp_pose(q).translation) > 0.09
    np.testing.assert_allclose(second.tcp_pose(q).translation, first.tcp_pose(q).translation)
    # An edited file is parsed again: the elbow's limit changed on disk shows in the new model.
    text = urdf.read_text()
    assert 'name="elbow_joint"' in text
    edited = re.sub(
        r'(<joint name="elbow_joint".*?<limit[^>]*?upper=")([^"]+)"',
        r'\g<1>1.0"',
        text,
        count=1,
        flags=re.S,
    )
    assert edited != text
    urdf.write_text(edited)
    os.utime(urdf, ns=(urdf.stat().st_atime_ns, urdf.stat().st_mtime_ns + 1_000_000))
    third = RobotModel.from_urdf(urdf, list(package_dirs), flange_frame="tool0")
    elbow = third.joint_names.index("elbow_joint")
    assert third.upper[elbow] == pytest.approx(1.0) and first.upper[elbow] != pytest.approx(1.0)
