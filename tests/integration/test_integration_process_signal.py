"""The tool's process signal over real Zenoh processes on loopback.

``skillcell demo`` records painting with its spray trigger, learns it and executes it: the
switches executed at sim-robot land within millimetres of the learned ones. With a stored skill
(the intended trigger) on ``serve`` + ``sim-robot``: a pause, a stop and lost robot feedback
each switch the process off first, with the reason, before that cycle's setpoint.
"""

from __future__ import annotations

import os
import signal
import threading
import time

import numpy as np
import pytest
import zenoh

from harness.processes import (
    ProcessGroup,
    ServiceProcess,
    execute_when_ready,
    open_client_session,
    poll_until,
    skillcell_argv,
    write_service_config,
)
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ClientError, ServiceClient
from skillcell.service.node.config import Config
from skillcell.service.node.zenoh_config import free_port
from skillcell.service.sim.intended import intended_skill
from skillcell.service.storage.store import Store

pytestmark = pytest.mark.integration

LEAD_MS = 40.0


def test_demo_records_learns_and_replays_the_trigger_within_millimetres(finished_demo):
    data, summary = finished_demo.data, finished_demo.summary  # the demo test's run
    assert summary["outcome"] == "finished", summary["outcome_reason"]
    # 9 strokes: 18 switches learned from the demos' triggers, each executed.
    assert len(summary["process_switches"]) == 18
    errors = summary["switching_errors_mm"]
    assert len(errors) == 18 and None not in errors
    assert max(abs(e) for e in errors) < 5.0, errors
    # The lead, on the executor's clock: exactly the configured 40 ms before its setpoint.
    lead_s = LEAD_MS / 1e3
    executor = summary["process_leads_executor_s"]
    assert len(executor) >= 18  # every command along the path, switches or levels
    assert all(lead == pytest.approx(lead_s, abs=1e-6) for lead in executor), executor
    # At sim-robot each command arrived beside the setpoint of its own control cycle: the I/O
    # channel adds no delay of its own. sim-robot reads its channels once a cycle, so an
    # arrival is known to the window since its previous poll (a late poll widens it); 0 lies
    # in every window, give or take 1 ms of loopback delivery between the two streams.
    beside = summary["process_with_setpoint_bounds_s"]
    assert len(beside) == len(executor)
    assert all(lo - 0.001 <= 0.0 <= hi + 0.001 for lo, hi in beside), beside
    # The lead to the command's own setpoint, measured at sim-robot, also moves with the setpoint
    # stream (a control cycle the machine ran late delays its setpoint; docs/execution.md):
    # typically the configured lead, within one control cycle (2 ms).
    leads = summary["process_leads_s"]
    assert abs(float(np.median(leads)) - lead_s) <= 0.002, leads
    store = Store(data / "skillcell.sqlite")
    try:
        _, skill = store.load_skill("painting")
        demo = store.load_demonstration(store.list_demos("painting")[0].id)
    finally:
        store.close()
    assert skill.trajectory.process is not None and len(skill.report.process_switches) == 18
    assert demo.process_on is not None and demo.process_level is not None  # recorded with it


class Watch:
    """Process commands, each with the last setpoint sequence seen before it arrived."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.last_setpoint = -1
        self.setpoint_time: dict[int, float] = {}
        self.commands: list[tuple[int, pb.ProcessCommand]] = []

    def on_setpoint(self, sample: zenoh.Sample) -> None:
        message = pb.JointSetpoint()
        message.ParseFromString(sample.payload.to_bytes())
        with self.lock:
            self.last_setpoint = max(self.last_setpoint, message.sequence)
            self.setpoint_time[message.sequence] = message.time

    def on_io(self, sample: zenoh.Sample) -> None:
        message = pb.ProcessCommand()
        message.ParseFromString(sample.payload.to_bytes())
        with self.lock:
            self.commands.append((self.last_setpoint, message))

    def count(self) -> int:
        with self.lock:
            return len(self.commands)

    def wait(self, since: int, on: bool, timeout: float) -> tuple[int, pb.ProcessCommand]:
        found: list[tuple[int, pb.ProcessCommand]] = []

        def seen() -> bool:
            with self.lock:
                found[:] = [c for c in self.commands[since:] if c[1].on == on]
            return bool(found)

        assert poll_until(seen, timeout), f"no process {'on' if on else 'off'} command"
        return found[0]


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory):
    """One ``serve`` + ``sim-robot`` for the module's tests (each one's execution is ended by
    the stop, or by the stale feedback, it tests; :func:`execute` waits out an ending one)."""
    tmp_path = tmp_path_factory.mktemp("process_signal")
    data = tmp_path / "data"
    data.mkdir()
    store = Store(data / "skillcell.sqlite")
    # The contour's first side and a half: strokes from ~0.1 s on.
    store.store_skill("paint", intended_skill("painting", 900), demo_ids=[], task="painting")
    store.close()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = write_service_config(
        tmp_path / "cell.toml",
        data,
        endpoint,
        f"[robot]\nspeed_scale = 1.0\nrealtime_priority = 0\nprocess_lead_ms = {LEAD_MS}\n",
    )
    group = ProcessGroup()
    service = ServiceProcess(group, config, tmp_path / "service.log", endpoint)
    try:
        service.start()
        robot = group.start(
            skillcell_argv("sim-robot", "--config", str(config), "--realtime-priority", "0"),
            tmp_path / "robot.log",
        )
        with open_client_session(endpoint) as session:
            keys = Config().keys
            watch = Watch()
            session.declare_subscriber(keys.robot_setpoint, watch.on_setpoint)
            session.declare_subscriber(keys.robot_io, watch.on_io)
            client = ServiceClient(session, keys, timeout_s=30.0)
            service.wait_ready(client, timeout=90)

            def ready() -> bool:
                try:
                    status = client.status()
                except ClientError:
                    return False
                details = next(dict(c.details) for c in status.components if c.name == "executor")
                return details.get("control_process", "").startswith("pid") and (
                    details.get("robot_feedback", "never") != "never"
                )

            assert poll_until(ready, 90, 0.3), "executor without robot feedback"
            time.sleep(1.0)  # gossip: this session reaches the control process directly
            yield client, watch, robot
    finally:
        group.close()


def execute(client: ServiceClient) -> pb.ExecuteReply:
    """Execute "paint"; asked again while the robot state is not known yet or the previous
    test's execution is still stopping (jerk-limited), for up to 10 s."""
    reply = execute_when_ready(
        client,
        "paint",
        while_refused=("robot state unknown", "another execution"),
        timeout_s=10.0,
    )
    assert reply.accepted, reply.reason
    return reply


def command(client: ServiceClient, key: str) -> None:
    client.query(key, pb.StopReply, pb.StopRequest(reason="test"))


def assert_off_first(watch: Watch, seen_before: int, off: pb.ProcessCommand, reason: str) -> None:
    assert reason in off.reason, off.reason
    assert off.level == 0.0
    # Published in the cycle the stop or pause began, with (before, in the code) that cycle's
    # setpoint: the same executor time stamp. The order in which two subscribers' callbacks
    # see them is Zenoh's (measured: the setpoint's sometimes first), hence no strict order
    # here, but the off left with its cycle, not cycles later.
    assert poll_until(lambda: off.sequence in watch.setpoint_time, 2)
    assert watch.setpoint_time[off.sequence] == pytest.approx(off.time, abs=1e-9)
    assert seen_before <= off.sequence + 2, (seen_before, off.sequence)


def test_pause_and_stop_switch_the_process_off_first(cell):
    client, watch, _ = cell
    execute(client)
    since = watch.count()
    _, on = watch.wait(since, True, 60)
    assert on.lead_time == pytest.approx(LEAD_MS / 1e3)
    since = watch.count()
    command(client, client.keys.robot_pause)
    seen, off = watch.wait(since, False, 5)
    assert_off_first(watch, seen, off, "paused")
    since = watch.count()
    command(client, client.keys.robot_resume)
    watch.wait(since, True, 10)  # the stroke goes on: the process with it
    since = watch.count()
    command(client, client.keys.robot_stop)
    seen, off = watch.wait(since, False, 5)
    assert_off_first(watch, seen, off, "test")


def test_lost_feedback_switches_the_process_off_first(cell):
    client, watch, robot = cell
    execute(client)
    since = watch.count()
    watch.wait(since, True, 60)
    since = watch.count()
    os.kill(robot.pid, signal.SIGSTOP)  # the driver goes silent
    try:
        seen, off = watch.wait(since, False, 5)
    finally:
        os.kill(robot.pid, signal.SIGCONT)
    assert_off_first(watch, seen, off, "robot feedback stale")


def test_a_bad_process_level_is_rejected_with_an_error_event(cell):
    client, _, _ = cell
    session = client.session
    keys = client.keys
    events: list[pb.Event] = []
    lock = threading.Lock()

    def on_event(sample: zenoh.Sample) -> None:
        message = pb.Event()
        message.ParseFromString(sample.payload.to_bytes())
        with lock:
            events.append(message)

    subscriber = session.declare_subscriber(keys.events, on_event)
    publisher = session.declare_publisher(
        keys.tracker_pose("gun"), congestion_control=zenoh.CongestionControl.BLOCK
    )
    try:
        start = client.record(pb.RecordRequest.START, tool="gun", skill="spray")
        for i in range(20):
            sample = pb.TrackerSample(time=0.01 * i, position=pb.Vector3(x=0.1, y=0.0, z=0.2))
            sample.process_on = True
            sample.process_level = 1.5 if i == 10 else (float("nan") if i == 11 else 0.5)
            publisher.put(sample.SerializeToString())
        stop = client.record(pb.RecordRequest.STOP, tool="gun", skill="spray", end_time=0.19)
    finally:
        publisher.undeclare()

    def rejected() -> list[pb.Event]:
        with lock:
            return [e for e in events if e.kind == "record.sample_rejected"]

    assert poll_until(lambda: bool(rejected()), 5)
    subscriber.undeclare()
    event = rejected()[0]
    assert event.level == pb.Event.ERROR and "process level outside 0..1" in event.message
    quality = stop.demo.quality
    assert stop.demo.n_samples == 18 and quality.n_invalid == 2
    assert dict(quality.reasons) == {
        "process level outside 0..1": 1,
        "non-finite process level": 1,
    }
    assert start.accepted
