"""The jerk-limited stop: one ruckig set-up for the stream, the planner's check and the duration."""

from __future__ import annotations

import numpy as np
import pytest

from skillcell.robot.limits import JointLimits
from skillcell.robot.otg import JointReference, Phase, SetpointStream
from skillcell.robot.stop import StopPlanner

LIMITS = JointLimits(
    lower=np.full(2, -3.0),
    upper=np.full(2, 3.0),
    velocity=np.full(2, 1.0),
    acceleration=np.full(2, 4.0),
    jerk=np.full(2, 40.0),
)


def test_a_stop_from_rest_takes_no_time_and_a_moving_one_does():
    planner = StopPlanner(LIMITS)
    assert planner.duration(np.zeros(2), np.zeros(2), np.zeros(2)) == 0.0
    moving = planner.duration(np.zeros(2), np.array([0.8, -0.4]), np.zeros(2))
    # Braking 0.8 rad/s at 4 rad/s² needs 0.2 s, the jerk limit adds its ramp.
    assert 0.2 < moving < 0.5
    assert planner.trajectory.at_time(moving)[1] == pytest.approx([0.0, 0.0], abs=1e-9)


def test_a_rejected_state_has_no_duration():
    planner = StopPlanner(LIMITS)
    assert planner.duration(np.zeros(2), np.array([np.nan, 0.0]), np.zeros(2)) == 0.0


def test_the_stream_stops_in_the_time_the_planner_says():
    rate = 1000.0
    t = np.arange(0.0, 2.0, 1.0 / rate)
    # A reference at rest at both ends: 0.5 (1 - cos) profiles, peak velocity 0.5 * pi / 2.
    q = np.column_stack([0.5 * (1 - np.cos(np.pi * t / 2.0)), np.zeros_like(t)])
    qd = np.column_stack([0.5 * np.pi / 2 * np.sin(np.pi * t / 2.0), np.zeros_like(t)])
    qdd = np.column_stack([0.5 * (np.pi / 2) ** 2 * np.cos(np.pi * t / 2.0), np.zeros_like(t)])
    qdd[0] = qdd[-1] = 0.0
    stream = SetpointStream(JointReference(q, qd, qdd, rate), LIMITS, q[0])
    setpoint = stream.update()
    while setpoint.phase != Phase.SKILL or setpoint.progress < 0.5:
        setpoint = stream.update()
    expected = StopPlanner(LIMITS).duration(setpoint.q, setpoint.qd, setpoint.qdd)
    assert expected > 0.1
    stream.request_stop("test")
    cycles = 0
    while not setpoint.done:
        setpoint = stream.update()
        cycles += 1
    assert cycles / rate == pytest.approx(expected, abs=2.0 / rate)
    assert np.abs(setpoint.qd).max() < 1e-9
