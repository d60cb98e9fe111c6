"""The driver contract through the one runner, over real Zenoh on 127.0.0.1: the ``sim`` kind and
the ``physics`` kind (MuJoCo) served the same way, stamped the same way, holding the same way."""

from __future__ import annotations

import numpy as np
import pytest

from harness.driver_loopback import LoopbackDriver, ruckig_stream
from skillcell.robot.limits import JointLimits
from skillcell.robot.model import RobotModel
from skillcell.service.drivers.contract import RobotDriver, is_realtime
from skillcell.service.drivers.physics import PhysicsDriver
from skillcell.service.drivers.runner import DriverReport, RunnerOptions, SetpointGuard
from skillcell.service.drivers.settings import PhysicsSettings
from skillcell.service.sim.robot import SimDriver

PERIOD = 0.002
ROBOT = RobotModel.load("ur5")
LIMITS = JointLimits.for_robot(ROBOT).scaled(0.5)


def make(kind: str) -> RobotDriver:
    if kind == "sim":
        return SimDriver(ROBOT.joint_names, ROBOT.home, PERIOD)
    return PhysicsDriver(ROBOT, ROBOT.home, PhysicsSettings(), PERIOD)


def test_every_contract_method_is_marked_realtime_or_not():
    marks = {
        name: is_realtime(getattr(RobotDriver, name)) for name in RobotDriver.__abstractmethods__
    }
    assert marks == {
        "configure": False,
        "info": False,
        "activate": False,
        "read": True,
        "write": True,
        "hold": True,
        "set_process": True,
        "deactivate": False,
    }
    for kind in (SimDriver, PhysicsDriver):
        for name in marks:
            assert is_realtime(getattr(kind, name)) == marks[name], (kind, name)


@pytest.mark.parametrize("kind", ["sim", "physics"])
def test_a_kind_through_the_runner_over_zenoh(kind):
    """States stamped (driver id, +1 sequence, a clock that never goes back), the token declared
    while it runs, a stream followed, a stream cut mid-motion held, the process switched."""
    rows = ruckig_stream(
        ROBOT.home, ROBOT.home + np.array([0.3, -0.2, 0.25, 0.2, 0.3, 0.4]), LIMITS, PERIOD
    )
    cut = int(0.7 * len(rows))  # still moving there: the stream goes stale
    options = RunnerOptions(
        rate_hz=1 / PERIOD, driver_id=f"test-{kind}", enforce_limits=kind != "sim"
    )
    with LoopbackDriver(make(kind), LIMITS, options) as loop:
        tokens = loop.liveliness_tokens()
        loop.process(True)
        loop.stream(rows[:cut], PERIOD)
        loop.wait_for(lambda: loop.driver.figures()["process_switches"] == 1, "process on")
        moving = [(s.q[:], s.qd[:]) for s in loop.states[-20:]]
        loop.wait_for(
            lambda: any(e.kind.endswith("setpoint_stale") for e in loop.events), "the stale hold"
        )
        loop.wait_for(lambda: np.max(np.abs(loop.states[-1].qd[:])) < 1e-3, "at rest", timeout=5)
        held = np.array(loop.states[-1].q[:])
        process_after_hold = (loop.driver.process.on, loop.driver.process.level)
    report: DriverReport = loop.report
    states = loop.states
    assert tokens == [loop.keys.alive_driver(f"test-{kind}")]
    assert {s.driver_id for s in states} == {f"test-{kind}"}
    # One higher per state at the driver; the state publisher drops rather than blocks the
    # cycle (express, real-time priority), so a loaded machine may lose one on the way.
    sequences = np.array([s.sequence for s in states])
    assert np.all(np.diff(sequences) >= 1)
    assert len(states) >= 0.9 * (sequences[-1] - sequences[0] + 1)
    assert report.states_published >= sequences[-1] + 1
    assert np.all(np.diff([s.time for s in states]) > 0)
    assert report.setpoints == cut and report.sequence_gaps == 0 and report.violations == 0
    assert report.stale_holds == 1
    assert process_after_hold == (False, 0.0)  # the hold switched the process off
    assert any(np.max(np.abs(qd)) > 0.1 for _, qd in moving)  # it did move
    # Held near the last setpoint (the physics robot brakes under its servo).
    assert np.max(np.abs(held - rows[cut - 1, 0])) < (1e-9 if kind == "sim" else 0.03)
    assert report.driver["process_switches"] == 2  # on, then off at the hold


def test_the_guard_rejects_malformed_setpoints_and_counts_gaps():
    report = DriverReport()
    guard = SetpointGuard(LIMITS, report)
    zero = np.zeros(6)
    for sequence in (0, 1, 4):
        command, found = guard.take(sequence, sequence * PERIOD, (ROBOT.home, zero, zero))
        assert command is not None and not found
    assert (report.setpoints, report.sequence_gaps, report.sequence_lost) == (3, 1, 2)
    for q in ([0.1, np.nan, 0, 0, 0, 0], [0.1] * 5):
        command, _ = guard.take(5, 0.0, (np.array(q), np.array([]), np.array([])))
        assert command is None
    assert report.rejected_setpoints == 2 and "setpoint 5" in report.last_error


def test_the_guard_flags_a_jump_and_a_refused_stream_restarts_only_at_rest_at_the_robot():
    report = DriverReport()
    guard = SetpointGuard(LIMITS, report)
    zero = np.zeros(6)
    guard.take(0, 0.0, (ROBOT.home, zero, zero))
    command, found = guard.take(1, PERIOD, (ROBOT.home + 0.05, zero, zero))
    assert {v.quantity for v in found} >= {"velocity"} and report.violations >= 1
    assert not guard.restarts_at(command, ROBOT.home)
    assert guard.restarts_at(guard.take(2, 2 * PERIOD, (ROBOT.home, zero, zero))[0], ROBOT.home)
