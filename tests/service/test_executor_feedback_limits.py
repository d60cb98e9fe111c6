"""Robot-feedback staleness and the setpoint limit checker (differencing)."""

from __future__ import annotations

import numpy as np
import pytest

from skillcell.robot.limits import JointLimits
from skillcell.service.robot_feedback import FeedbackMonitor, JointFeedback
from skillcell.service.sim_robot import SetpointLimitChecker


def feedback(q, at, qd=None):
    q = np.asarray(q, dtype=float)
    return JointFeedback(
        q=q, qd=np.zeros_like(q) if qd is None else np.asarray(qd), stamp=at, received_at=at
    )


def test_feedback_is_stale_until_first_report_then_after_timeout():
    monitor = FeedbackMonitor(stale_after_s=0.1, n_joints=2)
    assert monitor.is_stale(now=0.0)
    assert monitor.fresh(now=0.0) is None
    assert monitor.update(feedback([0.1, 0.2], at=1.0))
    assert not monitor.is_stale(now=1.05)
    assert monitor.fresh(now=1.05).q.tolist() == [0.1, 0.2]
    assert monitor.age(now=1.05) == pytest.approx(0.05)
    assert monitor.is_stale(now=1.2)
    assert monitor.fresh(now=1.2) is None


@pytest.mark.parametrize(
    "bad",
    [
        [0.1, 0.2, 0.3],  # wrong joint count
        [float("nan"), 0.0],
        [0.0, float("inf")],
    ],
)
def test_bad_feedback_is_counted_and_does_not_replace_good_feedback(bad):
    monitor = FeedbackMonitor(stale_after_s=0.1, n_joints=2)
    monitor.update(feedback([0.1, 0.2], at=1.0))
    assert not monitor.update(feedback(bad, at=1.01))
    assert monitor.rejected == 1
    assert monitor.last_error
    assert monitor.latest().q.tolist() == [0.1, 0.2]


LIMITS = JointLimits(
    lower=np.array([-1.0, -2.0]),
    upper=np.array([1.0, 2.0]),
    velocity=np.array([1.0, 2.0]),
    acceleration=np.array([4.0, 8.0]),
    jerk=np.array([40.0, 80.0]),
)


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


def make_core(**kwargs):
    from skillcell.service.sim_robot import SimRobotCore

    return SimRobotCore(LIMITS, np.zeros(2), 0.002, **kwargs)


def test_sim_robot_follows_setpoints_and_counts_sequence_gaps():
    core = make_core()
    for k in (0, 1, 2, 5, 6):
        core.take_setpoint(k, k * 0.002, np.array([0.001 * k, 0.0]), np.zeros(2), now=k * 0.002)
        core.step(now=k * 0.002)
    assert core.q.tolist() == pytest.approx([0.006, 0.0])
    assert core.report.setpoints == 5
    assert core.report.sequence_gaps == 1
    assert core.report.sequence_lost == 2
    assert core.report.violations == 0


def test_sim_robot_lag_is_first_order():
    core = make_core(lag_s=0.02)
    core.take_setpoint(0, 0.0, np.array([0.002, 0.0]), np.zeros(2), now=0.0)
    for _ in range(10):  # 10 periods = one time constant
        core.step(now=0.0)
    assert core.q[0] == pytest.approx(0.002 * (1 - np.exp(-1.0)), rel=1e-9)
    assert core.report.max_tracking_error == pytest.approx(0.002 * np.exp(-0.1), rel=1e-9)


def test_sim_robot_holds_when_the_stream_stops_during_motion_only():
    core = make_core(stale_setpoint_s=0.05)
    core.take_setpoint(0, 0.0, np.array([0.1, 0.0]), np.array([0.5, 0.0]), now=1.0)
    assert not core.step(now=1.01)
    assert core.step(now=1.06)  # moving, 60 ms without a setpoint: stale
    assert core.holding and core.report.stale_holds == 1
    assert not core.step(now=1.2)  # reported once, holding still
    # At rest (zero commanded velocity) a quiet stream is normal.
    rest = make_core(stale_setpoint_s=0.05)
    rest.take_setpoint(0, 0.0, np.array([0.1, 0.0]), np.zeros(2), now=1.0)
    assert not rest.step(now=2.0)
    assert rest.report.stale_holds == 0


@pytest.mark.parametrize("q", [[0.0], [float("nan"), 0.0]])
def test_sim_robot_rejects_malformed_setpoints_without_moving(q):
    core = make_core()
    core.take_setpoint(0, 0.0, np.array(q), np.array([]), now=0.0)
    core.step(now=0.0)
    assert core.report.rejected_setpoints == 1
    assert core.q.tolist() == [0.0, 0.0]
    assert "setpoint 0" in core.report.last_error
