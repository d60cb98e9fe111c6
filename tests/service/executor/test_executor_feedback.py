"""Robot feedback: the monitor's staleness and refusals, and RobotFeedback on a real Zenoh session
(the newest JointState, decoded when asked, with its real arrival time; malformed payloads
counted, good feedback kept)."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest
import zenoh

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.executor.feedback import (
    FeedbackMonitor,
    JointFeedback,
    RobotFeedback,
    decode_joint_state,
)
from skillcell.service.node.config import ZenohSection
from skillcell.service.node.zenoh_config import free_port, service_config

KEY = "test/feedback/robot/state"


@pytest.fixture
def session():
    settings = ZenohSection(listen=[f"tcp/127.0.0.1:{free_port()}"])
    with zenoh.open(service_config(settings)) as opened:
        yield opened


def state(k: int) -> bytes:
    return pb.JointState(time=0.001 * k, q=[0.1 * k, 0.2], qd=[0.0, 0.0]).SerializeToString()


def wait_until(predicate, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.01)


@pytest.mark.parametrize("polled", [False, True])
def test_poll_gives_the_newest_state_with_its_arrival_time(session, polled):
    monitor = FeedbackMonitor(0.1, n_joints=2)
    feedback = RobotFeedback(session, KEY, monitor, decode_joint_state, polled=polled)
    publisher = session.declare_publisher(KEY)
    try:
        for k in range(1, 51):
            publisher.put(state(k))
        sent = time.perf_counter()
        assert monitor.latest() is None  # nothing decoded until asked
        time.sleep(0.3)
        wait_until(lambda: (feedback.poll(), monitor.latest())[1] is not None)
        latest = monitor.latest()
        assert latest.stamp == pytest.approx(0.050)
        np.testing.assert_allclose(latest.q, [5.0, 0.2])
        if not polled:  # the callback noted when it came, not when we looked
            assert latest.received_at <= sent + 0.2
            assert monitor.is_stale()
        publisher.put(b"\xff\x00 not a JointState")
        time.sleep(0.1)
        wait_until(lambda: (feedback.poll(), monitor.rejected)[1] == 1)
        assert monitor.rejected == 1
        assert "undecodable robot state" in monitor.last_error
        assert monitor.latest() is latest  # the good state is kept
    finally:
        publisher.undeclare()
        feedback.close()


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


def test_seen_at_rest_needs_the_position_still_not_only_a_zero_velocity():
    """A driver that differences its positions (the sim) reports qd = 0 in every cycle without a
    new setpoint: mid-move under another commander's stream, such states are not "at rest"."""
    monitor = FeedbackMonitor(stale_after_s=0.1, n_joints=2)
    period = 0.002
    for k in range(60):  # 120 ms standing at 0
        monitor.update(feedback([0.0, 0.0], at=k * period))
    assert monitor.rest_q.tolist() == [0.0, 0.0]
    q = 0.0
    for k in range(60, 1060):  # 2 s moving at 0.15 rad/s, every other state reporting qd = 0
        q += 0.0006 if k % 2 else 0.0
        monitor.update(feedback([q, 0.0], at=k * period, qd=[0.0 if k % 2 == 0 else 0.3, 0.0]))
    assert q == pytest.approx(0.3)
    assert monitor.rest_q.tolist() == [0.0, 0.0], "a moving robot was taken as at rest"
    for k in range(1060, 1100):  # 80 ms still: not long enough
        monitor.update(feedback([q, 0.0], at=k * period))
    assert monitor.rest_q.tolist() == [0.0, 0.0]
    for k in range(1100, 1120):  # 120 ms still in all
        monitor.update(feedback([q, 0.0], at=k * period))
    assert monitor.rest_q.tolist() == [pytest.approx(0.3), 0.0]


def test_the_state_callback_keeps_no_memory_per_state(session):
    """Issue 25's soak: the callback parsed every state into one scratch message, and upb keeps
    each parse in the message's arena until the message is freed (+457 bytes a state: the
    service's RSS grew ~12 MB a minute at the robot's 500 Hz). Counted by malloc itself: the
    upb arenas are C memory, invisible to tracemalloc."""
    from harness.native_heap import c_heap_in_use

    monitor = FeedbackMonitor(0.1, n_joints=2, driver_id="driver")
    RobotFeedback(session, KEY, monitor, decode_joint_state)
    publisher = session.declare_publisher(KEY)
    payload = pb.JointState(
        q=[0.1, 0.2], qd=[0.0, 0.0], joint_names=["a", "b"], driver_id="driver"
    ).SerializeToString()
    foreign = pb.JointState(q=[0.1, 0.2], driver_id="other").SerializeToString()

    def send(n: int) -> None:  # then one foreign state: all n were taken once it is counted
        counted = monitor.foreign
        for _ in range(n):
            publisher.put(payload)
        publisher.put(foreign)
        wait_until(lambda: monitor.foreign > counted, timeout_s=30.0)
        assert monitor.foreign == counted + 1

    send(2_000)  # warm-up: Zenoh's and the interpreter's first allocations
    before = c_heap_in_use()
    send(20_000)
    grown = c_heap_in_use() - before
    # Was 20 000 x ~300 bytes = ~6 MB; now the same messages come and go.
    assert grown < 1_000_000, f"the C heap grew {grown / 1e6:.1f} MB over 20 000 states"


def test_the_robot_fault_of_the_driver_s_last_state_holds_until_a_state_without_one():
    monitor = FeedbackMonitor(stale_after_s=0.1, n_joints=2, driver_id="sim")
    monitor.set_driver_alive(True)
    monitor.update(replace(feedback([0.1, 0.2], at=1.0), driver_id="sim", sequence=1))
    assert monitor.robot_fault() == ""
    last = replace(
        feedback([0.1, 0.2], at=1.002), driver_id="sim", sequence=2, fault="protective_stop: x"
    )
    assert monitor.update(last)
    assert monitor.robot_fault() == "protective_stop: x"
    # Another publisher's state says nothing about the robot, and changes nothing here.
    other = replace(feedback([0.1, 0.2], at=1.004), driver_id="rogue", sequence=3, fault="")
    assert not monitor.update(other)
    assert monitor.robot_fault() == "protective_stop: x"
    # The driver restarted (after a silence, its states are taken afresh): no fault any more.
    restarted = replace(feedback([0.1, 0.2], at=5.0), driver_id="sim", sequence=0)
    assert monitor.update(restarted)
    assert monitor.robot_fault() == ""


def test_a_joint_state_s_fault_is_decoded():
    message = pb.JointState(q=[0.1, 0.2], driver_id="ur", sequence=4, fault="emergency_stop: y")
    decoded = decode_joint_state(message.SerializeToString(), 1.0)
    assert decoded.fault == "emergency_stop: y" and decoded.sequence == 4
