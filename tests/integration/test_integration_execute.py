"""Execute skills over real Zenoh: service and sim-robot as separate processes on loopback.

Skills are stored directly through the store API (short noise-free painting segments) before the
service starts; everything else goes through the real service, control process and sim-robot.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import zenoh

from harness.processes import execute_when_ready, poll_until
from harness.scheduler_probe import fifo_allowed, thread_policies
from skillcell.learning.skill import FeatureSetScore, GeneralizedTrajectory, LearnReport, Skill
from skillcell.learning.synthetic import generate
from skillcell.proto import skillcell_pb2 as pb
from skillcell.robot.limit_check import SetpointLimitChecker
from skillcell.robot.limits import JointLimits
from skillcell.robot.model import RobotModel
from skillcell.service.client.session import ClientError, ServiceClient
from skillcell.service.node.config import ZenohSection, load
from skillcell.service.node.zenoh_config import client_config, free_port
from skillcell.service.runtime.scheduling import ZENOH_THREAD_NAME
from skillcell.service.sim.showcase import stop_process
from skillcell.service.storage.store import Store
from watchers import StreamWatch

pytestmark = pytest.mark.integration


def store_skill(store: Store, name: str, n_samples: int, offset=(0.0, 0.0, 0.0)) -> None:
    intended = generate("painting", n_demos=1).intended
    times = intended.times[:n_samples] - intended.times[0]
    positions = intended.positions[:n_samples] + np.asarray(offset)
    trajectory = GeneralizedTrajectory.from_path(times, positions)
    report = LearnReport("pos,vel", 1, 2, 1, FeatureSetScore((1.0,)), None, 0, ((0.0,),))
    store.store_skill(name, Skill(trajectory, report), demo_ids=[], task="painting")


def start(args: list[str], log: Path, capture: bool = False) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "skillcell.service.cli", *args],
        stdout=subprocess.PIPE if capture else log.open("w"),
        stderr=log.open("a"),
        text=True,
    )


@contextlib.contextmanager
def running_cell(
    tmp: Path, realtime_priority: int = 0, prepare: Callable[[Store], None] | None = None
):
    """``serve`` + ``sim-robot`` on loopback with three stored skills (and what ``prepare``
    adds to the store), until the executor has robot feedback; yields the client side (a
    recorder of setpoints and events)."""
    data = tmp / "data"
    data.mkdir()
    store = Store(data / "skillcell.sqlite")
    store_skill(store, "paint", 250)
    store_skill(store, "paint_long", 900)
    store_skill(store, "far_away", 250, offset=(4.0, 0.0, 0.0))
    if prepare is not None:
        prepare(store)
    store.close()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config_path = tmp / "cell.toml"
    config_path.write_text(
        f'[service]\ndata_dir = "{data.as_posix()}"\n[zenoh]\nlisten = ["{endpoint}"]\n'
        "[robot]\nspeed_scale = 1.0\ncontrol_rate_hz = 500.0\nstale_feedback_ms = 100.0\n"
        f"realtime_priority = {realtime_priority}\n[preview]\nenabled = false\n"
    )
    service = start(["serve", "--config", str(config_path)], tmp / "service.log")
    robot = start(
        ["sim-robot", "--config", str(config_path), "--json"], tmp / "robot.log", capture=True
    )
    recorder = StreamWatch()
    conf = client_config(ZenohSection(listen=[endpoint]), timeout_s=20.0)
    try:
        deadline = time.monotonic() + 60
        session = None
        while session is None:
            try:
                session = zenoh.open(conf)
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.3)
        with session:
            keys = load(config_path).keys
            session.declare_subscriber(keys.robot_setpoint, recorder.setpoints.on_sample)
            session.declare_subscriber(keys.events, recorder.events.on_sample)
            client = ServiceClient(session, keys, timeout_s=30.0)

            def executor_details() -> dict[str, str]:
                status = client.status()
                return next(dict(c.details) for c in status.components if c.name == "executor")

            while True:
                try:  # the status queryable appears once every component started
                    details = executor_details()
                except ClientError:
                    details = {}
                if details.get("control_process", "").startswith("pid") and (
                    details.get("robot_feedback", "never") != "never"
                ):
                    break
                assert time.monotonic() < deadline, f"service not ready: {details}"
                time.sleep(0.3)
            time.sleep(1.0)  # gossip: let this session reach the control process directly
            yield {
                "client": client,
                "recorder": recorder,
                "config": config_path,
                "tmp": tmp,
                "robot": robot,
                "service": service,
                "details": executor_details,
            }
    finally:
        if robot.poll() is None:
            stop_process(robot)
        stop_process(service)


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    with running_cell(tmp_path_factory.mktemp("execute")) as opened:
        yield opened


LIMITS = JointLimits.for_robot(RobotModel.load("ur5"))
ENDED = ("execution.finished", "execution.stopped", "execution.failed")  # an execution's last


def execute(cell, name: str, wait_for_state: bool = True) -> pb.ExecuteReply:
    """Execute ``name`` at speed 1; asked again for up to 3 s while the service refuses with
    "robot state unknown", unless ``wait_for_state`` is False (a test of that refusal)."""
    return execute_when_ready(
        cell["client"], name, while_refused=("robot state unknown",) if wait_for_state else ()
    )


def assert_stream_clean(setpoints) -> None:
    """No sequence gaps, within the robot's limits by differencing, ends at rest."""
    assert len(setpoints) > 50
    sequences = np.array([s[0] for s in setpoints])
    assert np.all(np.diff(sequences) == 1), "sequence gaps in the setpoint stream"
    checker = SetpointLimitChecker(LIMITS)
    violations = [v for s in setpoints for v in checker.check(s[0], s[1], s[2])]
    assert violations == [], violations[:3]
    _, _, _, qd_last, qdd_last = setpoints[-1]
    assert np.max(np.abs(qd_last)) < 1e-9
    assert np.max(np.abs(qdd_last)) < 1e-9
    # At rest by differencing too: the last two positions agree.
    assert np.max(np.abs(setpoints[-1][2] - setpoints[-2][2])) < 1e-6


def test_unreachable_skill_is_rejected_before_any_setpoint(cell):
    recorder = cell["recorder"]
    before, _ = recorder.mark()
    reply = execute(cell, "far_away")
    assert not reply.accepted
    assert "unreachable" in reply.reason
    assert reply.HasField("failing_waypoint") and reply.failing_waypoint == 0
    assert reply.failing_pose.position.y > 3.0  # tracker x (+4 m) is base y
    time.sleep(0.5)
    assert recorder.mark()[0] == before


def test_unknown_skill_is_rejected(cell):
    reply = execute(cell, "no_such_skill")
    assert not reply.accepted
    assert "unknown skill" in reply.reason


def test_skill_executes_to_completion_within_limits(cell):
    recorder = cell["recorder"]
    since_setpoints, since_events = recorder.mark()
    reply = execute(cell, "paint")
    assert reply.accepted, reply.reason
    assert 2.0 < reply.planned_duration < 30.0
    busy = execute(cell, "paint")
    assert not busy.accepted and "another execution" in busy.reason
    finished = recorder.events.wait_for(ENDED, since_events, reply.planned_duration + 20)
    assert finished.kind == "execution.finished", finished.message
    time.sleep(0.3)
    setpoints = recorder.setpoints.since(since_setpoints)
    assert_stream_clean(setpoints)
    # One setpoint per period of the planned motion (approach + skill), none lost.
    assert len(setpoints) == pytest.approx(reply.planned_duration * 500, abs=3)
    assert int(finished.details["cycles"]) == len(setpoints)
    kinds = recorder.events.kinds(since_events)
    assert kinds.index("execution.planned") < kinds.index("execution.started")
    assert "execution.progress" in kinds


def test_stop_request_mid_motion_ends_at_rest_within_limits(cell):
    recorder = cell["recorder"]
    client = cell["client"]
    since_setpoints, since_events = recorder.mark()
    reply = execute(cell, "paint_long")
    assert reply.accepted, reply.reason
    recorder.events.wait_for(("execution.started",), since_events, 10)
    time.sleep(2.5)
    stop = client.query(client.keys.robot_stop, pb.StopReply, pb.StopRequest(reason="test"))
    assert stop.accepted
    assert 0.0 < stop.stop_duration < 3.0
    ended = recorder.events.wait_for(ENDED, since_events, 10)
    assert ended.kind == "execution.stopped"
    assert ended.details["reason"] == "test"
    assert float(ended.details["executed_duration"]) < reply.planned_duration - 1.0
    time.sleep(0.3)
    assert_stream_clean(recorder.setpoints.since(since_setpoints))


def test_pause_holds_the_stream_at_rest_and_resume_finishes(cell):
    recorder = cell["recorder"]
    client = cell["client"]
    rate = 500.0
    since_setpoints, since_events = recorder.mark()
    reply = execute(cell, "paint_long")
    assert reply.accepted, reply.reason
    recorder.events.wait_for(("execution.started",), since_events, 10)
    time.sleep(2.0)
    pause = client.query(client.keys.robot_pause, pb.StopReply, pb.StopRequest())
    assert pause.accepted, pause.reason
    paused_from, _ = recorder.mark()
    recorder.events.wait_for(("execution.paused",), since_events, 5)

    def a_second_held_at_rest() -> bool:
        """Decelerated (jerk-limited, ~1 s) and then a whole second of setpoints at rest: the
        stream goes on while paused (counted in setpoints, not wall time, which a loaded
        machine stretches)."""
        last_second = recorder.setpoints.since(paused_from)[-int(rate) :]
        return len(last_second) == int(rate) and all(
            np.max(np.abs(s[3])) < 1e-9 and np.max(np.abs(s[4])) < 1e-9 for s in last_second
        )

    assert poll_until(a_second_held_at_rest, 10.0), "not at rest while paused"
    held = recorder.setpoints.since(paused_from)
    last_second = held[-int(rate) :]
    q = np.array([s[2] for s in last_second])
    assert np.max(np.abs(q - q[0])) < 1e-9, "the paused position drifts"
    resume = client.query(client.keys.robot_resume, pb.StopReply, pb.StopRequest())
    assert resume.accepted, resume.reason
    ended = recorder.events.wait_for(ENDED, since_events, reply.planned_duration + 20)
    assert ended.kind == "execution.finished", ended.message
    kinds = recorder.events.kinds(since_events)
    assert "execution.resumed" in kinds
    time.sleep(0.3)
    setpoints = recorder.setpoints.since(since_setpoints)
    assert_stream_clean(setpoints)
    # The pause added setpoints at the same rate; the motion itself was not cut short.
    assert len(setpoints) > (reply.planned_duration + 2.0) * rate
    # Nothing moves now: pause and resume are refused with a reason.
    idle = client.query(client.keys.robot_pause, pb.StopReply, pb.StopRequest())
    assert not idle.accepted and idle.reason


def test_killing_the_robot_triggers_the_stale_feedback_stop(cell):
    recorder = cell["recorder"]
    since_setpoints, since_events = recorder.mark()
    reply = execute(cell, "paint_long")
    assert reply.accepted, reply.reason
    recorder.events.wait_for(("execution.started",), since_events, 10)
    time.sleep(2.0)
    robot: subprocess.Popen = cell["robot"]
    robot.kill()  # by PID: the driver dies without a word
    killed_at = time.monotonic()
    robot.wait(timeout=5)
    ended = recorder.events.wait_for(ENDED, since_events, 10)
    assert time.monotonic() - killed_at < 3.0
    assert ended.kind == "execution.stopped"
    assert "robot feedback stale" in ended.details["reason"]
    stopping = recorder.events.wait_for(("execution.stopping",), since_events, 1)
    assert "stale" in stopping.message
    time.sleep(0.3)
    assert_stream_clean(recorder.setpoints.since(since_setpoints))
    # Without a robot there is no state: the next execution is refused before planning.
    time.sleep(0.3)
    refused = execute(cell, "paint", wait_for_state=False)
    assert not refused.accepted
    assert "robot state unknown" in refused.reason


def test_realtime_priority_runs_the_control_loop_and_the_robot_real_time(tmp_path):
    with running_cell(tmp_path, realtime_priority=10) as rt:
        scheduler = rt["details"]()["control_scheduler"]
        robot_policy = os.sched_getscheduler(rt["robot"].pid)
        service = thread_policies(rt["service"].pid)
        zenoh_threads = {n: p for n, p in service.items() if ZENOH_THREAD_NAME.fullmatch(n)}
        # Python threads stay out of the real-time class: normal, and SCHED_IDLE for the
        # learner's starter thread (it lowered itself to spawn the kept worker and stays its
        # parent thread, which PR_SET_PDEATHSIG needs).
        assert zenoh_threads and service["python"] <= {os.SCHED_OTHER, os.SCHED_IDLE}
        assert os.SCHED_OTHER in service["python"]
        if fifo_allowed():
            assert scheduler == "SCHED_FIFO 10"
            assert robot_policy == os.SCHED_FIFO
            assert os.sched_getparam(rt["robot"].pid).sched_priority == 10
            # The service routes the setpoints: its Zenoh threads are real-time too.
            assert set().union(*zenoh_threads.values()) == {os.SCHED_FIFO}, zenoh_threads
        else:  # falls back to normal scheduling, and says why
            assert scheduler.startswith("SCHED_OTHER (SCHED_FIFO not allowed")
            assert robot_policy == os.SCHED_OTHER
        # Both real-time on the same cores: the driver is not starved, the motion finishes.
        recorder = rt["recorder"]
        since_setpoints, since_events = recorder.mark()
        reply = execute(rt, "paint")
        assert reply.accepted, reply.reason
        finished = recorder.events.wait_for(ENDED, since_events, reply.planned_duration + 20)
        assert finished.kind == "execution.finished", finished.message
        time.sleep(0.3)
        assert_stream_clean(recorder.setpoints.since(since_setpoints))
