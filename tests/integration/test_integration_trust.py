"""Trust nothing on the wire (issue 25): real ``serve`` and ``sim-robot`` on loopback, and a
second Zenoh session (:class:`harness.spoofer.Spoofer`) publishing forged robot states.

Each test failed before the robot-state checks (``FeedbackMonitor`` with the configured
``[robot] driver_id``) and passes with them. Not verifiable here: a forger that uses the
driver's own id from another host — only access control closes that (docs/security.md).
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time

import pytest
from test_integration_execute import ENDED, execute, running_cell, start

from harness.demo_sets import store_short_demos
from harness.jog import Jog
from harness.processes import poll_until
from harness.spoofer import Spoofer
from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ClientError
from skillcell.service.node.config import load
from skillcell.service.sim.showcase import stop_process

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    demo_ids: list[int] = []
    with running_cell(
        tmp_path_factory.mktemp("trust"),
        prepare=lambda store: demo_ids.extend(store_short_demos(store, "wave")),
    ) as opened:
        opened["wave_demos"] = demo_ids
        config = load(opened["config"])
        with Spoofer(config.zenoh.listen[0], config.keys) as spoofer:
            opened["spoofer"] = spoofer
            yield opened
        # Whatever was forged, the real driver never saw a setpoint outside its limits: its own
        # report says so (its Events reach the service, no other peer: docs/security.md).
        if opened["robot"].poll() is None:
            assert_no_violation(driver_report(opened["robot"]))


def driver_report(robot) -> dict:
    """``sim-robot --json``'s report, printed when it ends (stopped here if still running)."""
    out = stop_process(robot) if robot.poll() is None else robot.communicate(timeout=20)[0]
    return json.loads(out.strip().splitlines()[-1])


def assert_no_violation(report: dict) -> None:
    assert report["kind"] == "sim" and report["violations"] == 0, report["first_violations"]


def far_away_bogus(real: pb.JointState, index: int) -> pb.JointState:
    """The issue's spoofer: 3 rad from the robot, joint names 'bogus', no driver id."""
    return pb.JointState(
        time=real.time, joint_names=["bogus"] * len(real.q), q=[v + 3.0 for v in real.q],
        qd=[0.0] * len(real.q), sequence=real.sequence + 1,
    )  # fmt: skip


def plausible(driver_id: str):
    """The robot's own state, its names and next sequence, under another id."""

    def forge(real: pb.JointState, index: int) -> pb.JointState:
        state = pb.JointState()
        state.CopyFrom(real)
        state.driver_id = driver_id
        state.sequence = real.sequence + 1
        return state

    return forge


def wait_until_trusted(cell, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while cell["details"]().get("robot_state_trust", "ok") != "ok":
        assert time.monotonic() < deadline, cell["details"]()
        time.sleep(0.2)


def test_a_spoofed_state_never_starts_a_motion(cell):
    recorder, spoofer = cell["recorder"], cell["spoofer"]
    since_setpoints, since_events = recorder.mark()
    spoofer.start(far_away_bogus, 2000.0)
    try:
        time.sleep(0.5)
        reply = execute(cell, "paint")
        details = cell["details"]()
    finally:
        spoofer.stop()
    assert not reply.accepted, "a motion was accepted while a spoofer spoke on robot/state"
    assert "not trusted" in reply.reason and "'<none>'" in reply.reason, reply.reason
    assert "another publisher" in details["robot_state_trust"], details
    assert "'<none>'" in details["robot_state_foreign"]
    error = recorder.events.wait_for(("robot.foreign_state",), since_events, 2)
    assert error.level == pb.Event.ERROR
    # Rate-limited: one a second, not one per forged state (~1000 of them).
    assert len(recorder.events.of_kind("robot.foreign_state", since_events)) <= 3
    assert recorder.mark()[0] == since_setpoints, "setpoints went out from a spoofed start"
    wait_until_trusted(cell)


def test_a_foreign_state_mid_motion_stops_jerk_limited(cell):
    recorder, spoofer = cell["recorder"], cell["spoofer"]
    wait_until_trusted(cell)
    _, since_events = recorder.mark()
    reply = execute(cell, "paint_long")
    assert reply.accepted, reply.reason
    recorder.events.wait_for(("execution.started",), since_events, 10)
    time.sleep(1.0)
    spoofer.start(plausible("rogue"), 50.0)  # right names, right place, another driver
    began = time.monotonic()
    try:
        ended = recorder.events.wait_for(ENDED, since_events, 10)
    finally:
        spoofer.stop()
    assert ended.kind == "execution.stopped", ended.message
    assert "not trusted" in ended.details["reason"] and "rogue" in ended.details["reason"]
    assert time.monotonic() - began < 5.0
    stopping = recorder.events.of_kind("execution.stopping", since_events)
    assert stopping and "not trusted" in stopping[0].message
    wait_until_trusted(cell)


def run_with_the_driver_frozen(cell, driver_id: str, sequence_ahead: int, time_ahead: float):
    """Execute ``paint_long``; mid-motion SIGSTOP the driver while a session publishes its last
    state under ``driver_id``, ahead by ``sequence_ahead`` states and ``time_ahead`` s; returns
    (the execute reply, the outcome Event, the first stopping Event)."""
    recorder, spoofer, robot = cell["recorder"], cell["spoofer"], cell["robot"]
    wait_until_trusted(cell)
    _, since_events = recorder.mark()
    reply = execute(cell, "paint_long")
    assert reply.accepted, reply.reason
    recorder.events.wait_for(("execution.started",), since_events, 10)
    time.sleep(0.5)
    frozen = spoofer.latest_real()
    robot.send_signal(signal.SIGSTOP)
    try:
        spoofer.start(lambda real, i: pb.JointState(
            time=frozen.time + time_ahead + i * 0.002, joint_names=frozen.joint_names,
            q=frozen.q, qd=[0.0] * len(frozen.q), sequence=frozen.sequence + sequence_ahead + i,
            driver_id=driver_id,
        ), 500.0)  # fmt: skip
        ended = recorder.events.wait_for(ENDED, since_events, reply.planned_duration + 10)
    finally:
        spoofer.stop()
        robot.send_signal(signal.SIGCONT)
    assert ended.kind == "execution.stopped", ended.message
    stopping = recorder.events.of_kind("execution.stopping", since_events)[0]
    time.sleep(1.5)  # the real driver resumes: its sequence restarts the checks after a silence
    wait_until_trusted(cell)
    return reply, ended, stopping


def test_another_publisher_does_not_keep_the_stale_watchdog_happy(cell):
    """The driver frozen (SIGSTOP), a session publishing its last state without an id: a
    stop, not a motion run on to a robot that does not move."""
    reply, ended, stopping = run_with_the_driver_frozen(cell, "", 1, 0.0)
    assert float(ended.details["executed_duration"]) < reply.planned_duration - 1.0
    assert "not trusted" in stopping.message or "stale" in stopping.message, stopping.message


def test_a_tracking_error_stops_the_motion_and_names_the_joint(cell):
    """A forger with the driver's own id holding the robot still (what only access control
    can keep off the keys): the setpoints move on, the measured state does not; above the
    tracking bound, a jerk-limited stop naming the joint and the error."""
    _, ended, stopping = run_with_the_driver_frozen(cell, "sim", 1000, 1.0)
    assert "tracking error" in stopping.message and "joint" in stopping.message, stopping.message
    assert float(ended.details["max_tracking_error_rad"]) > 0.15  # the default bound


def test_bad_states_of_the_driver_are_refused_and_counted(cell):
    """NaN, a wrong joint count, wrong names, time going back, a replayed sequence, an
    implausible jump: each refused by reason, the counts in status."""
    spoofer = cell["spoofer"]
    wait_until_trusted(cell)
    real = spoofer.latest_real()
    n = len(real.q)
    big = real.sequence + 10_000_000

    def bad(real_now: pb.JointState, i: int) -> pb.JointState:
        state = pb.JointState()
        state.CopyFrom(real_now)
        state.sequence = big + i
        kind = i % 6
        if kind == 0:
            state.q[0] = math.nan
        elif kind == 1:
            del state.q[-1]
            del state.qd[-1]
        elif kind == 2:
            state.joint_names[:] = [f"j{k}" for k in range(n)]
        elif kind == 3:
            state.time = -1.0
        elif kind == 4:
            state.sequence = max(real_now.sequence - 50, 0)  # replayed
        else:  # 2.5 rad in one state (the check allows 0.2 rad per lost state, 10 at most)
            state.time = real_now.time + 0.1  # ahead of the newest real state
            state.q[0] += 2.5
        return state

    spoofer.start(bad, 200.0)
    time.sleep(1.0)
    spoofer.stop()
    time.sleep(1.5)  # the control process sends its counts once a second
    counts = dict(
        item.rsplit(" ", 1) for item in cell["details"]()["robot_state_counts"].split(", ")
    )
    for reason in (
        "non_finite",
        "joint_count",
        "joint_names",
        "time_backwards",
        "sequence",
        "jump",
    ):
        assert int(counts.get(f"rejected_{reason}", 0)) > 0, str(counts)


def test_one_absurd_time_stamp_is_rejected_alone_and_the_demo_exports(cell):
    """t = 1e308 and t + 1 h in the middle of a recording (and a NaN quality): each rejected
    with its reason,
    the valid samples after it kept, the duration sane, and the export answers a file."""
    client = cell["client"]
    keys = client.keys
    started = client.record(pb.RecordRequest.START, tool="wand", skill="absurd_time")
    assert started.accepted, started.message
    publisher = client.session.declare_publisher(keys.tracker_pose("wand"))
    try:
        time.sleep(0.5)  # the recorder's subscriber reaches this session
        for i in range(60):
            sample = pb.TrackerSample(time=100.0 + i * 0.01, tool="wand", sequence=i)
            if i == 20:
                sample.time = 1e308  # the issue's: finite, absurd
            if i == 25:
                sample.time = 5000.0  # plausible as a number, an hour off the recording's
            if i == 30:
                sample.quality = math.nan
            sample.position.x, sample.position.y, sample.position.z = 0.5 + 0.001 * i, 0.1, 0.3
            sample.orientation.w = 1.0
            publisher.put(sample.SerializeToString())
            time.sleep(0.005)
        time.sleep(0.5)
    finally:
        publisher.undeclare()
    stopped = client.record(pb.RecordRequest.STOP, tool="wand", skill="absurd_time")
    demo = stopped.demo
    reasons = dict(demo.quality.reasons)
    assert demo.n_samples == 57, (demo.n_samples, reasons)
    assert reasons == {
        "time stamp out of range (beyond 1e10 s)": 1,
        "time stamp more than 60 s after the previous sample": 1,
        "non-finite quality": 1,
    }
    assert demo.duration == pytest.approx(0.59, abs=1e-6)
    exported = client.get(keys.export, params={"demo": stopped.demo_id})
    assert exported.payload.to_bytes()[:8] == b"\x89MCAP0\r\n"


def error_code(call) -> str:
    with pytest.raises(ClientError) as raised:
        call()
    return raised.value.code_name


def test_hostile_requests_get_clear_errors_never_internal(cell):
    """The issue's smaller defects, each over the real service."""
    client = cell["client"]
    keys = client.keys
    # A learn option nested 50 000 deep: a bad request, not a RecursionError as INTERNAL.
    deep = pb.LearnRequest(options={"lbg_position": "[" * 50_000 + "]" * 50_000})
    assert error_code(lambda: client.learn("paint", deep, timeout_s=30)) == "BAD_REQUEST"
    # The one name validator for copies too: names every other command refuses.
    for name in ("..", "record", "a" * 300):
        key = f"{keys.prefix}/skills/{name}/copy"
        assert (
            error_code(lambda key=key: client.query(key, pb.SkillCopyReply, pb.SkillCopyRequest()))
            == "BAD_REQUEST"
        ), name
    # A missing demo is not found, never an empty export.
    assert error_code(lambda: client.get(keys.export, params={"demo": 987654})) == "NOT_FOUND"
    # A 10 kB name is cut in the Event it causes.
    recorder = cell["recorder"]
    since = recorder.events.mark()
    long_key = f"{keys.prefix}/skills/{'n' * 10_000}/execute"  # raw: the client checks names
    refused = client.query(long_key, pb.ExecuteReply, pb.ExecuteRequest(speed_scale=1.0))
    assert not refused.accepted
    event = recorder.events.wait_for(("execution.rejected",), since, 5)
    assert len(event.message) < 1100 and "10" in event.message, len(event.message)
    # ... and in the service's log (the issue: logged whole, twice, at WARNING).
    logged = [
        line for line in (cell["tmp"] / "service.log").read_text().splitlines() if "nnn" in line
    ]
    assert len(logged) == 1 and len(logged[0]) < 2500, [len(line) for line in logged]


def test_the_executing_version_cannot_be_deleted_under_the_motion(cell):
    client, recorder = cell["client"], cell["recorder"]
    wait_until_trusted(cell)
    _, since_events = recorder.mark()
    reply = execute(cell, "paint_long")
    assert reply.accepted, reply.reason
    recorder.events.wait_for(("execution.started",), since_events, 10)
    try:
        assert error_code(lambda: client.delete_skill("paint_long", reply.version)) == "BUSY"
    finally:
        client.query(client.keys.robot_stop, pb.StopReply, pb.StopRequest(reason="test"))
    recorder.events.wait_for(ENDED, since_events, 10)
    assert "paint_long" in {s.name for s in client.skills().skills}


def test_a_demo_is_kept_while_a_learn_uses_it_and_while_a_skill_needs_it(cell):
    """Over the real ``serve`` and its learner worker process: deleting a demonstration of the
    running learn is refused naming that learn; once the learn stored its version, deleting a
    demo it was learned from is refused naming the skill version (its preview and export need
    it: the issue's skill whose preview then failed); a demo that does not exist is not
    found. Every demo is still there, and the skill exports with them."""
    client, recorder = cell["client"], cell["recorder"]
    demo_ids = cell["wave_demos"]
    since = recorder.events.mark()
    outcome: dict[str, object] = {}

    def learn() -> None:
        options = {"run_hmm": "false", "crf_max_iter": "20"}
        try:
            outcome["report"] = client.learn("wave", pb.LearnRequest(options=options), 300)
        except ClientError as error:
            outcome["error"] = error

    learning = threading.Thread(target=learn, name="learn-wave")
    learning.start()
    try:
        recorder.events.wait_for(("learn.started",), since, 30)
        with pytest.raises(ClientError) as during:
            client.delete_demo(demo_ids[0])
        finished = recorder.events.of_kind("learn.finished", since)
    finally:
        learning.join(timeout=300)
    assert not finished, "the learn ended before the delete was tried: make it longer"
    assert during.value.code_name == "BUSY", during.value
    assert "the running learn of skill wave" in str(during.value), during.value
    report = outcome.get("report")
    assert isinstance(report, pb.LearnReport), outcome
    assert demo_ids[0] in report.used_demo_ids
    with pytest.raises(ClientError) as after:
        client.delete_demo(demo_ids[0])
    assert after.value.code_name == "BUSY", after.value
    assert f"skill wave v{report.version}" in str(after.value), after.value
    assert error_code(lambda: client.delete_demo(987654)) == "NOT_FOUND"
    listed = {d.id for d in client.query(client.keys.demos_of("wave"), pb.DemoList).demos}
    assert set(demo_ids) <= listed
    exported = client.get(client.keys.export, params={"skill": "wave"})
    assert exported.payload.to_bytes()[:8] == b"\x89MCAP0\r\n"


def test_a_robot_moved_by_another_commander_does_not_start_a_motion(cell):
    """No state forged: the genuine driver follows another commander's setpoints (a pendant's
    jog, :class:`harness.jog.Jog`: wrist 3 by 0.4 rad over 8 s) while the service is idle. A
    motion asked for meanwhile is planned but never starts: the confirmed start state is beyond
    ``start_tolerance_rad`` (0.05) of the last state seen at rest, and the Event names the
    distance and the joint. Once the robot rests at the jog's end, a motion starts from there."""
    client, recorder = cell["client"], cell["recorder"]
    wait_until_trusted(cell)
    endpoint = load(cell["config"]).zenoh.listen[0]
    with Jog(endpoint, client.keys, joint=5, distance=0.4, duration_s=8.0) as jog:
        jog.start()
        while jog.offset_at(time.monotonic() - jog.began_at)[0] < 0.08:  # after 2.4 s
            time.sleep(0.02)
        _, since_events = recorder.mark()
        reply = execute(cell, "paint")
        assert reply.accepted, reply.reason  # planned from where the robot was then...
        ended = recorder.events.wait_for(("execution.started", *ENDED), since_events, 10)
        ended_after = time.monotonic() - jog.began_at
    # ... and refused at the start, before any setpoint of the service.
    assert ended.kind == "execution.failed", f"{ended.kind} while the robot was moved elsewhere"
    # (planning took 2.5 s here at load average 15: the jog leaves it 5.6 s)
    assert ended_after < jog.duration_s, "the jog ended before the start was checked: lengthen it"
    reason = ended.details["reason"]
    assert "rad from the last state commanded or seen at rest on joint wrist_3_joint" in reason
    distance = float(reason.split("robot state ", 1)[1].split(" rad", 1)[0])
    assert 0.05 < distance < 0.4, reason
    assert "execution.started" not in recorder.events.kinds(since_events)
    # At rest at the jog's end: within the tolerance of the state seen at rest, so it starts.
    time.sleep(0.3)
    jogged = jog.measured().q[5]
    assert jogged == pytest.approx(jog.start_q[5] + 0.4, abs=1e-3)
    since_setpoints, since_events = recorder.mark()
    reply = execute(cell, "paint")
    assert reply.accepted, reply.reason
    recorder.events.wait_for(("execution.started",), since_events, 10)
    time.sleep(0.2)
    client.query(client.keys.robot_stop, pb.StopReply, pb.StopRequest(reason="test"))
    recorder.events.wait_for(ENDED, since_events, 10)
    first = recorder.setpoints.since(since_setpoints)[0]
    assert first[2][5] == pytest.approx(jogged, abs=1e-3)  # from where the robot rests now


def test_nothing_a_client_sees_names_a_path_of_the_host(cell):
    """``status`` (read by any client of the cell), an export error and every Event this module
    saw: the data folder, configured as an absolute path here, is ``<data>``; the host's
    folders appear nowhere (docs/security.md)."""
    client, recorder = cell["client"], cell["recorder"]
    host = str(cell["tmp"].resolve())
    status = client.status()
    assert status.data_dir == "<data>"
    shown = json.dumps(codec.to_json_dict(status))
    assert host not in shown, shown
    executor = next(c for c in status.components if c.name == "executor")
    assert executor.details["recording"].startswith("<data>/recordings ("), executor.details
    with pytest.raises(ClientError) as missing:
        client.get(client.keys.export, params={"execution": "no-such-execution"})
    assert "<data>/recordings" in str(missing.value) and host not in str(missing.value)
    with recorder.events.lock:
        seen = [(e.message, dict(e.details)) for e in recorder.events.events]
    leaked = [event for event in seen if host in json.dumps(event)]
    assert not leaked, leaked[:3]


def test_a_protective_stop_ends_the_motion_at_once_and_names_the_fault(cell, tmp_path):
    """The robot's safety system stops it mid-motion (``sim-robot --protective-stop-after``,
    as a UR's protective stop ends ``skillcell driver ur``): the driver's last state names the
    fault, the control loop stops on it (before its feedback could go stale), the outcome
    names it, and a new execution is refused naming it. Last in this module: it replaces the
    cell's driver by one that stops."""
    recorder = cell["recorder"]
    assert_no_violation(driver_report(cell["robot"]))  # every test before this one
    robot = start(
        ["sim-robot", "--config", str(cell["config"]), "--json", "--protective-stop-after", "400"],
        tmp_path / "robot.log",
        capture=True,
    )
    try:

        def the_new_driver_is_heard() -> bool:
            details = cell["details"]()
            age = details["robot_feedback"]
            return age.endswith(" ms ago") and float(age.split()[0]) < 50

        assert poll_until(the_new_driver_is_heard, 30.0, 0.2), cell["details"]()
        assert cell["details"]()["robot_fault"] == "none"
        wait_until_trusted(cell)
        _, since_events = recorder.mark()
        reply = execute(cell, "paint_long")
        assert reply.accepted, reply.reason
        ended = recorder.events.wait_for(ENDED, since_events, reply.planned_duration + 10)
        report = driver_report(robot)  # it left by itself after the stop
    finally:
        if robot.poll() is None:
            stop_process(robot)
    assert ended.kind == "execution.stopped", ended.message
    reason = ended.details["reason"]
    assert reason.startswith("the robot stopped itself: protective_stop: "), reason
    (stopping, *_) = recorder.events.of_kind("execution.stopping", since_events)
    assert "protective_stop" in stopping.message and "stale" not in stopping.message
    assert report["fault"] == "protective_stop" and report["violations"] == 0, report
    assert report["setpoints"] >= 400, report
    refused = execute(cell, "paint", wait_for_state=False)
    assert not refused.accepted
    assert "the robot stopped itself: protective_stop" in refused.reason, refused.reason
    assert cell["details"]()["robot_fault"].startswith("protective_stop: ")
