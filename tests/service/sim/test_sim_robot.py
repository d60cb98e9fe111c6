"""The ``sim`` driver kind's joints: following commands, the first-order lag, holding."""

from __future__ import annotations

import numpy as np
import pytest

from skillcell.service.drivers.contract import Command
from skillcell.service.sim.robot import SimDriver


def command(q, qd=(0.0, 0.0), sequence=0) -> Command:
    return Command(sequence, 0.0, np.array(q, float), np.array(qd, float), np.zeros(2))


def test_sim_driver_follows_commands_without_lag():
    driver = SimDriver(("a", "b"), np.zeros(2), 0.002)
    assert driver.configure() is None and driver.activate(0.0) is None
    driver.write(command([0.006, 0.0]), 0.0)
    assert driver.state.q.tolist() == pytest.approx([0.006, 0.0])
    assert driver.state.qd.tolist() == pytest.approx([3.0, 0.0])


def test_sim_driver_lag_is_first_order():
    driver = SimDriver(("a", "b"), np.zeros(2), 0.002, lag_s=0.02)
    driver.write(command([0.002, 0.0]), 0.0)
    for _ in range(9):
        driver.write(None, 0.0)  # no new setpoint: keeps following the last one
    assert driver.state.q[0] == pytest.approx(0.002 * (1 - np.exp(-1.0)), rel=1e-9)


def test_sim_driver_holds_where_it_is():
    driver = SimDriver(("a", "b"), np.zeros(2), 0.002, lag_s=0.02)
    driver.write(command([0.1, 0.0], [0.5, 0.0]), 0.0)
    held = driver.state.q.copy()
    driver.hold(0.0)
    driver.write(None, 0.0)
    assert driver.state.q.tolist() == held.tolist()
    assert driver.state.qd.tolist() == [0.0, 0.0]


def test_sim_driver_refuses_a_home_of_the_wrong_size():
    with pytest.raises(ValueError, match="home"):
        SimDriver(("a", "b"), np.zeros(3), 0.002)


def test_sim_driver_protective_stops_after_the_given_setpoints():
    driver = SimDriver(("a", "b"), np.zeros(2), 0.002, protective_stop_after=3)
    for sequence in range(3):
        assert driver.read(0.0) is None
        driver.write(command([0.001 * sequence, 0.0], sequence=sequence), 0.0)
    fault = driver.read(0.0)
    assert fault is not None and fault.stopped and fault.code == "protective_stop"
    assert "after 3 setpoints" in fault.message
    assert SimDriver(("a", "b"), np.zeros(2), 0.002).read(0.0) is None  # default: never
    with pytest.raises(ValueError, match="protective_stop_after"):
        SimDriver(("a", "b"), np.zeros(2), 0.002, protective_stop_after=-1)
