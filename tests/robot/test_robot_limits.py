"""Joint limits for setpoints: derated from the robot's, and a setpoint stream checked against
them by differencing (``SetpointLimitChecker``)."""

from __future__ import annotations

import numpy as np
import pytest

from skillcell.robot.limit_check import SetpointLimitChecker
from skillcell.robot.limits import JointLimits, LimitsError

LIMITS = JointLimits(
    lower=np.array([-1.0, -2.0]),
    upper=np.array([1.0, 2.0]),
    velocity=np.array([1.0, 2.0]),
    acceleration=np.array([4.0, 8.0]),
    jerk=np.array([40.0, 80.0]),
)


def test_derated_limits_scale_cap_and_never_exceed_the_robot_s():
    derated = LIMITS.derated(
        velocity_scale=0.5,
        acceleration_scale=0.5,
        max_acceleration=6.0,
        max_jerk=50.0,
        position_margin=0.05,
    )
    assert derated.velocity.tolist() == [0.5, 1.0]
    assert derated.acceleration.tolist() == [2.0, 3.0]  # min(4, 6) / 2, min(8, 6) / 2
    assert derated.jerk.tolist() == [40.0, 50.0]
    assert derated.position_margin == 0.05
    assert derated.lower.tolist() == LIMITS.lower.tolist()
    assert LIMITS.derated(position_margin=0.0).position_margin == LIMITS.position_margin
    with pytest.raises(LimitsError, match="velocity_scale"):
        LIMITS.derated(velocity_scale=1.5)


def stream(checker, positions, dt=0.002, t0=0.0):
    found = []
    for k, q in enumerate(positions):
        found += checker.check(k, t0 + k * dt, q)
    return found


def test_smooth_motion_inside_limits_passes():
    # A sin(w t) with w = 2: joint 0 (A 0.3) peaks at v 0.6, a 1.2, j 2.4 (limits 1, 4, 40).
    t = np.arange(0, 3, 0.002)
    positions = np.column_stack([0.3 * np.sin(2 * t), 0.5 * np.sin(2 * t)])
    checker = SetpointLimitChecker(LIMITS)
    assert stream(checker, positions) == []
    assert checker.checked == len(t)
    # The differences see the real derivatives: joint 0 reaches 0.6 of its velocity limit.
    assert checker.max_ratio["velocity"] == pytest.approx(0.6, rel=1e-3)
    assert checker.max_ratio["jerk"] == pytest.approx(0.3 * 8 / 40, rel=1e-2)


@pytest.mark.parametrize(
    ("omega", "quantity"),
    [(4.0, "velocity"), (4.0, "acceleration"), (6.0, "jerk")],
)
def test_fast_motion_is_flagged_with_the_right_quantity(omega, quantity):
    t = np.arange(0, 2, 0.001)
    positions = np.column_stack([0.3 * np.sin(omega * t), 0.0 * t])
    found = stream(SetpointLimitChecker(LIMITS), positions, dt=0.001)
    assert any(v.quantity == quantity and v.joint == 0 for v in found)
    assert not any(v.joint == 1 for v in found)


def test_position_limit_and_a_single_step_jump_are_flagged():
    checker = SetpointLimitChecker(LIMITS)
    found = stream(checker, [[0.0, 0.0]] * 5 + [[0.0, 2.5]])
    quantities = {v.quantity for v in found if v.joint == 1}
    assert {"position", "velocity", "acceleration", "jerk"} <= quantities
    assert "joint 1 position 2.5 exceeds limit 2" in found[0].describe()


def test_non_uniform_spacing_uses_divided_differences():
    # A constant-velocity ramp sampled irregularly: velocity 0.9 (< 1), no acceleration.
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.0005, 0.004, size=500))
    checker = SetpointLimitChecker(LIMITS)
    ramp = 0.9 * (t - t[0]) - 0.5
    found = [v for k, tk in enumerate(t) for v in checker.check(k, tk, [ramp[k], 0.0])]
    assert found == []


def test_time_going_back_starts_a_new_stream_instead_of_a_false_violation():
    checker = SetpointLimitChecker(LIMITS)
    assert stream(checker, [[0.5, 0.0]] * 10) == []
    # Next execution restarts its clock at 0 from another resting position.
    assert stream(checker, [[-0.5, 0.0]] * 10) == []
