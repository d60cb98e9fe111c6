"""The simulated robot's joints: following setpoints, lag, holding on a stale stream, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from skillcell.robot.limits import JointLimits
from skillcell.service.sim.robot import SimRobotCore

LIMITS = JointLimits(
    lower=np.array([-1.0, -2.0]),
    upper=np.array([1.0, 2.0]),
    velocity=np.array([1.0, 2.0]),
    acceleration=np.array([4.0, 8.0]),
    jerk=np.array([40.0, 80.0]),
)


def make_core(**kwargs):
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


def test_sim_robot_stamps_its_states_and_announces_its_driver_id():
    """Over real Zenoh on loopback: the states carry the driver id, sequence numbers one apart
    and a clock that never goes back, and the driver's liveliness token is there while it runs."""
    import threading
    import time

    import zenoh

    from skillcell.proto import skillcell_pb2 as pb
    from skillcell.proto.keys import Keys
    from skillcell.service.node.config import ZenohSection
    from skillcell.service.node.zenoh_config import client_config, free_port, service_config
    from skillcell.service.sim.robot import run_sim_robot

    keys = Keys("skillcell/test-driver")
    listen = ZenohSection(listen=[f"tcp/127.0.0.1:{free_port()}"])
    stop = threading.Event()
    with zenoh.open(service_config(listen)) as robot_session:
        runner = threading.Thread(
            target=run_sim_robot,
            args=(robot_session, keys, make_core(), ("a", "b"), 200.0, stop),
            kwargs={"driver_id": "cell-ur5"},
            daemon=True,
        )
        with zenoh.open(client_config(listen, timeout_s=5.0)) as session:
            states = session.declare_subscriber(keys.robot_state, zenoh.handlers.FifoChannel(1024))
            runner.start()
            seen: list[pb.JointState] = []
            deadline = time.monotonic() + 10
            while len(seen) < 20 and time.monotonic() < deadline:
                sample = states.handler.try_recv()
                if sample is None:
                    time.sleep(0.005)
                    continue
                seen.append(pb.JointState.FromString(sample.payload.to_bytes()))
            tokens = [
                str(reply.ok.key_expr)
                for reply in session.liveliness().get(f"{keys.prefix}/alive/**", timeout=2.0)
                if reply.ok is not None
            ]
            stop.set()
            runner.join(timeout=5)
    assert len(seen) == 20
    assert {s.driver_id for s in seen} == {"cell-ur5"}
    assert np.all(np.diff([s.sequence for s in seen]) == 1)
    assert np.all(np.diff([s.time for s in seen]) > 0)
    assert tokens == [keys.alive_driver("cell-ur5")]
    assert not runner.is_alive()
