"""The control cycle's tracking error (``control.tracking_error``): latency is not an error.

A state may answer any setpoint sent within the stale-feedback bound (the round trip to the
driver and back); measured against the last setpoint alone, a robot following perfectly but
60 ms behind at 1.5 rad/s looked 0.09 rad off, and `skillcell demo` on a loaded machine was
stopped for a "tracking error" of 0.15 rad while the driver itself measured 0.036 rad.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from skillcell.service.executor.control import tracking_error

RATE_HZ = 500.0
STALE_S = 0.1
WINDOW = math.ceil(STALE_S * RATE_HZ) + 1  # as MotionCycle sizes its ring
SPEED = 1.5  # rad/s on joint 2


def commanded(k: int) -> np.ndarray:
    """The k-th setpoint of a ramp on joint 2 (6 joints)."""
    q = np.zeros(6)
    q[2] = SPEED * k / RATE_HZ
    return q


def ring_after(n_sent: int) -> np.ndarray:
    ring = np.empty((WINDOW, 6))
    for k in range(n_sent):
        ring[k % WINDOW] = commanded(k)
    return ring


@pytest.mark.parametrize("lag_cycles", [1, 10, 30, 50])
def test_a_robot_following_behind_by_its_latency_has_no_tracking_error(lag_cycles):
    n_sent = 400
    measured = commanded(n_sent - lag_cycles)  # exactly where it was commanded, late
    _, error = tracking_error(ring_after(n_sent), n_sent, measured)
    assert error == pytest.approx(0.0, abs=1e-12)
    # The last setpoint alone would have called it an error of the lag's size.
    assert float(np.max(np.abs(measured - commanded(n_sent - 1)))) == pytest.approx(
        SPEED * (lag_cycles - 1) / RATE_HZ
    )


def test_a_servo_error_beside_the_latency_is_measured_on_its_joint():
    n_sent = 400
    measured = commanded(n_sent - 20)
    measured[4] += 0.2  # wrist 2 off its command by 0.2 rad
    joint, error = tracking_error(ring_after(n_sent), n_sent, measured)
    assert joint == 4 and error == pytest.approx(0.2)


def test_a_robot_that_stopped_falls_behind_every_recent_setpoint():
    frozen = commanded(100)
    for n_sent, expected in (
        (120, 0.0),
        (100 + WINDOW, 0.0),
        (400, SPEED * (400 - WINDOW - 100) / RATE_HZ),
    ):
        joint, error = tracking_error(ring_after(n_sent), n_sent, frozen)
        assert error == pytest.approx(expected, abs=1e-12), n_sent
        if expected:
            assert joint == 2
    # Past the ring, the error grows with the command: at 1.5 rad/s the default bound
    # (0.15 rad) is passed 0.1 s (the ring) + 0.1 s after the robot stopped.
    n_sent = 100 + WINDOW + int(0.1 * RATE_HZ) + 2
    assert tracking_error(ring_after(n_sent), n_sent, frozen)[1] > 0.15


def test_while_the_ring_fills_only_the_setpoints_sent_count():
    ring = np.full((WINDOW, 6), 5.0)  # never written: must not be taken as a setpoint
    ring[0] = commanded(0)
    _, error = tracking_error(ring, 1, np.full(6, 5.0))
    assert error == pytest.approx(5.0)
