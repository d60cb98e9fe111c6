"""The physics driver kind: MuJoCo's UR5 under the joint position servo, without Zenoh.

The engine is MuJoCo (a physics engine nobody here wrote) compiling example-robot-data's URDF;
the setpoints come from ruckig. What the servo is measured by: the tracking error of a
jerk-limited move with and without feed-forward, the torques at rest (gravity compensation
from MuJoCo's own bias forces), and the clipping of a torque the effort limits forbid.
"""

from __future__ import annotations

import numpy as np
import pytest

from harness.driver_loopback import ruckig_stream
from skillcell.robot.limits import JointLimits
from skillcell.robot.model import RobotModel
from skillcell.service.drivers.contract import Command
from skillcell.service.drivers.physics import PhysicsDriver
from skillcell.service.drivers.settings import PhysicsSettings

PERIOD = 0.002
ROBOT = RobotModel.load("ur5")
LIMITS = JointLimits.for_robot(ROBOT)
TARGET = ROBOT.home + np.array([0.5, -0.3, 0.4, 0.3, 0.5, 0.6])


def run(rows: np.ndarray, **settings) -> tuple[PhysicsDriver, np.ndarray]:
    """Stream the rows (n, 3, 6) one per period; the servo error per cycle, shape (n, 6)."""
    driver = PhysicsDriver(ROBOT, ROBOT.home, PhysicsSettings(**settings), PERIOD)
    assert driver.configure() is None and driver.activate(0.0) is None
    errors = []
    for k, (q, qd, qdd) in enumerate(rows, start=1):
        driver.write(Command(k, k * PERIOD, q, qd, qdd), k * PERIOD)
        driver.read(k * PERIOD)
        errors.append(driver.state.q - q)
    return driver, np.array(errors)


@pytest.fixture(scope="module")
def move() -> np.ndarray:
    return ruckig_stream(ROBOT.home, TARGET, LIMITS, PERIOD)


def test_the_servo_tracks_a_ruckig_move_and_feed_forward_tightens_it(move):
    with_ff, errors_ff = run(move)
    _, errors = run(move, feedforward=False)
    worst_ff, worst = np.abs(errors_ff).max(), np.abs(errors).max()
    assert worst_ff < 1e-3  # rad, the whole move at the robot's full limits
    assert worst > 5 * worst_ff  # PD + gravity compensation alone lags
    assert with_ff.figures()["torque_saturated_steps"] == 0
    # Settled at the target after the move (the servo holds it against gravity).
    for _ in range(250):
        with_ff.write(None, with_ff.steps * with_ff.settings.timestep_s + PERIOD)
    with_ff.read(0.0)
    assert np.abs(with_ff.state.q - TARGET).max() < 1e-5


def test_the_state_is_the_engines_and_the_torque_at_rest_is_gravity(move):
    driver, errors = run(move[:200])
    assert driver.state.q.tolist() == driver.data.qpos[driver._qpos].tolist()
    assert np.abs(errors).max() > 1e-6  # never an echo of the setpoint
    driver.hold(0.0)
    t = driver.steps * driver.settings.timestep_s
    for k in range(1, 500):
        driver.write(None, t + k * PERIOD)
    applied = driver.data.qfrc_applied[driver._dof]
    gravity = driver.data.qfrc_bias[driver._dof]
    assert np.abs(driver.data.qvel).max() < 1e-4
    assert np.abs(gravity).max() > 5.0  # N m: the arm does hang on its shoulder
    assert applied == pytest.approx(gravity, abs=0.35)  # the servo's torque (friction: 0.3)


def test_a_step_saturates_the_torque_and_the_clipping_is_counted():
    step = ROBOT.home + np.array([0.0, 0.3, 0.0, 0.0, 0.0, 0.0])
    zero = np.zeros(6)
    driver, _ = run(np.array([[step, zero, zero]] * 50))
    figures = driver.figures()
    assert figures["torque_saturated_steps"] > 0
    assert figures["torque_saturations_by_joint"][1] > 0
    assert figures["max_effort_ratio"][1] > 1.0
    assert np.all(np.abs(driver.data.qfrc_applied[driver._dof]) <= driver.effort_limit + 1e-9)


def test_a_bad_timestep_is_a_fault():
    driver = PhysicsDriver(ROBOT, ROBOT.home, PhysicsSettings(timestep_s=0.002), PERIOD)
    fault = driver.configure()
    assert fault is not None and fault.code == "bad_settings" and "1 kHz" in fault.message
