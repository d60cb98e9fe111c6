"""Foxglove sees the cell, checked from outside on a real cell on loopback (issue 28).

``skillcell serve`` (with ``[foxglove] enabled``, a free port) and ``sim-robot`` as OS
processes; a skill stored through the store API (as tests/integration/test_integration_mcap.py).
During one execution an outside client on ``@foxglove/ws-protocol`` (npm) is connected to the
live view: it sees the advertised channels and decodes their messages with the advertised
schemas (tests/foxglove/js/check_live.mjs). The same execution's recording is read with
``@mcap/core`` and protobufjs (check_recording.mjs). In both, the transform tree has one root
and every frame a spatial message names, and the robot's link poses are those of Pinocchio's
forward kinematics of the joints published at the same instant.

Not verified here: Foxglove's own rendering (no Foxglove app on these machines); what it draws
follows from the schemas, frames and media types checked here (docs/recording.md).
"""

from __future__ import annotations

import json
import math
import subprocess
import time

import pytest
from test_integration_mcap import prepare

from harness.foxglove_checks import assert_robot_look, assert_samples_match_fk, assert_tree
from harness.node_checks import ensure_node_modules, run_node
from harness.processes import (
    ProcessGroup,
    ServiceProcess,
    executor_ready,
    open_client_session,
    poll_until,
    skillcell_argv,
    write_service_config,
)
from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.robot.model import RobotModel
from skillcell.service.client.session import ServiceClient
from skillcell.service.files import foxglove as fx
from skillcell.service.node.config import load
from skillcell.service.node.zenoh_config import free_port

pytestmark = pytest.mark.integration

FOXGLOVE_TOPICS = set(fx.TOPIC_TYPES)
# Finished, or stopped when a loaded machine starves the robot's feedback: streamed alike.
ENDED = r"^\[execution\.(finished|stopped|failed)\]"
TOOL = "wand"
DEMO_SAMPLES = 200
OWN_TOPICS = {"/robot/setpoint", "/robot/state", "/robot/io", "/events", "/tracker"}


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    folder = ensure_node_modules()
    tmp = tmp_path_factory.mktemp("foxglove")
    data = tmp / "data"
    data.mkdir()
    prepare(data)
    endpoint, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    config = write_service_config(
        tmp / "cell.toml", data, endpoint,
        "[robot]\nspeed_scale = 1.0\nrealtime_priority = 0\n"
        f'[foxglove]\nenabled = true\nport = {port}\nservices = ["pause", "resume"]\n',
    )  # fmt: skip
    group = ProcessGroup()
    service = ServiceProcess(group, config, tmp / "service.log", endpoint)
    try:
        service.start()
        group.start(skillcell_argv("sim-robot", "--config", str(config)), tmp / "robot.log")
        with open_client_session(endpoint) as session:
            client = ServiceClient(session, load(config).keys, timeout_s=30.0)
            service.wait_ready(client)
            assert poll_until(lambda: executor_ready(client), 60.0, 0.3), "executor not ready"
            ready_file = tmp / "live.ready"
            live = subprocess.Popen(
                ["node", str(folder / "check_live.mjs"), f"ws://127.0.0.1:{port}", "60",
                 ENDED, str(ready_file), "resume"],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=folder,
            )  # fmt: skip
            try:
                poll_until(lambda: ready_file.exists() or live.poll() is not None, 20.0)
                assert ready_file.exists(), f"the live client did not connect: {live.stderr}"
                demo_id = record_a_demo(client, session, load(config).keys)
                reply = client.query(
                    client.keys.execute("paint"),
                    pb.ExecuteReply,
                    pb.ExecuteRequest(speed_scale=1.0),
                )
                assert reply.accepted, reply.reason
                out, err = live.communicate(timeout=90)
                assert live.returncode == 0, err
            finally:
                if live.poll() is None:
                    live.kill()
                    live.wait()
            recordings = data / "recordings"
            assert poll_until(lambda: list(recordings.glob("*.mcap")), 10.0), "no recording"
            yield {
                "live": json.loads(out),
                "recording": next(recordings.glob("*.mcap")),
                "demo_id": demo_id,
            }
    finally:
        group.close()


def record_a_demo(client: ServiceClient, session, keys) -> int:
    """A short demonstration of tool ``wand`` recorded through the service (the test's session
    is the tracker): a 1 s arc at 200 Hz."""
    reply = client.record(pb.RecordRequest.START, tool=TOOL, skill="live")
    assert reply.accepted, reply.reason
    publisher = session.declare_publisher(
        keys.tracker_pose(TOOL), encoding=codec.encoding_for(pb.TrackerSample)
    )
    t0 = time.time()
    for i in range(DEMO_SAMPLES):
        angle = i / DEMO_SAMPLES
        sample = pb.TrackerSample(time=t0 + i * 0.005, tool=TOOL, sequence=i)
        p = sample.position
        p.x, p.y, p.z = math.cos(angle), math.sin(angle), 0.1
        sample.orientation.w = 1.0
        publisher.put(sample.SerializeToString())
        time.sleep(0.005)
    reply = client.record(
        pb.RecordRequest.STOP, tool=TOOL, end_time=t0 + (DEMO_SAMPLES - 1) * 0.005
    )
    assert reply.accepted, reply.reason
    publisher.undeclare()
    return int(reply.demo_id)


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.load("ur5")


def test_the_live_view_streams_an_execution_to_an_outside_client(cell, robot):
    live = cell["live"]
    assert live["serverInfo"]["name"].startswith("skillcell ")
    assert set(live["advertised"]) == FOXGLOVE_TOPICS | OWN_TOPICS
    assert {live["advertised"][t]["schema"] for t in FOXGLOVE_TOPICS} == {
        "foxglove.FrameTransforms", "foxglove.SceneUpdate", "foxglove.Log",
        "foxglove.JointStates",
    }  # fmt: skip
    assert sorted(live["services"]) == ["pause", "resume"]  # only what the config enables
    # A call goes to the executor and back: nothing is paused, so resume is refused, saying why.
    (call,) = live["serviceCalls"]
    assert call["response"]["accepted"] is False and call["response"]["reason"], call
    topics = live["topics"]
    drawn = FOXGLOVE_TOPICS - {"/scene/demos"} | {"/robot/state", "/robot/setpoint"}
    for topic in sorted(drawn):
        assert topics.get(topic, {}).get("count", 0) > 0, topic
    assert_tree(live, fx.CellScene(robot, _calibration()))
    assert_robot_look(live, robot)
    assert_samples_match_fk(live, robot, minimum=3)
    # The demonstration recorded meanwhile: the tool's frame under the tracker, its line.
    assert live["parents"][f"tool/{TOOL}"] == [fx.TRACKER]
    assert topics["/tracker"]["count"] >= DEMO_SAMPLES // 2
    line = live["entities"][f"/scene/demos:demo/{cell['demo_id']}"]
    assert line["frame"] == fx.WORKPIECE and line["points"] >= DEMO_SAMPLES // 2
    kinds = [log["message"].split("]")[0][1:] for log in live["logs"]]
    assert "execution.planned" in kinds and kinds.index("execution.started") < len(kinds) - 1
    assert kinds[-1] in ("execution.finished", "execution.stopped"), kinds[-1]


def test_the_execution_recording_read_from_outside_draws_the_robot_moving(cell, robot):
    report = run_node("check_recording.mjs", str(cell["recording"]), timeout_s=120.0)
    assert report["messages"] == report["summaryCount"] and report["ordered"]
    topics = report["topics"]
    assert set(topics) >= FOXGLOVE_TOPICS
    assert_tree(report, fx.CellScene(robot, _calibration()))
    assert_robot_look(report, robot)
    assert_samples_match_fk(report, robot, minimum=10)
    # Every Event is a Log line; the demos it was learned from are drawn; the trace is there.
    assert topics["/log"]["count"] == topics["/events"]["count"]
    assert any(key.startswith("/scene/demos:demo/") for key in report["entities"])
    trace = [e for k, e in report["entities"].items() if k.startswith("/scene/trace:")]
    assert trace and sum(e["points"] for e in trace) > 10
    # One clock: the service's, over the execution (seconds, not decades).
    assert (int(report["end"]) - int(report["start"])) / 1e9 < 120
    assert abs(int(report["start"]) / 1e9 - time.time()) < 600


def test_a_demo_runs_recording_draws_the_demos_path_and_moving_robot(finished_demo, robot):
    """``skillcell demo``'s own execution recording (the run the demo tests share)."""
    (path,) = (finished_demo.data / "recordings").glob("*.mcap")
    report = run_node("check_recording.mjs", str(path), timeout_s=180.0)
    assert report["messages"] == report["summaryCount"]
    assert_tree(report, fx.CellScene(robot, _calibration()))
    assert_robot_look(report, robot)
    assert_samples_match_fk(report, robot, minimum=50)
    entities = report["entities"]
    demos = [e for k, e in entities.items() if k.startswith("/scene/demos:demo/")]
    assert len(demos) == finished_demo.summary["n_demos"] and all(e["points"] > 100 for e in demos)
    (path_entity,) = [e for k, e in entities.items() if k.endswith("/path")]
    assert path_entity["colors"] == path_entity["points"]  # coloured by the process signal
    (keypoints,) = [e for k, e in entities.items() if k.endswith("/keypoints")]
    assert keypoints["spheres"] == finished_demo.summary["n_keypoints"]
    assert report["topics"]["/log"]["count"] == report["topics"]["/events"]["count"]


def _calibration():
    from skillcell.robot.calibration import CellCalibration

    return CellCalibration.default("ur5")


def test_a_whole_demo_run_streams_live_to_an_outside_client(finished_demo, robot):
    """``skillcell demo --foxglove PORT``: the outside client, connected from the service's
    start to the execution's end, sees the demonstrations recorded, the robot moving and the
    events of the whole run."""
    live = finished_demo.foxglove_live
    assert "error" not in live, live.get("error")
    assert set(live["advertised"]) >= FOXGLOVE_TOPICS | OWN_TOPICS
    assert live["services"] == []  # read-only unless the config enables a service
    topics = live["topics"]
    for topic in ("/tf", "/joints/state", "/joints/setpoint", "/scene/demos", "/log"):
        assert topics.get(topic, {}).get("count", 0) > 0, topic
    demos = [k for k in live["entities"] if k.startswith("/scene/demos:demo/")]
    assert len(demos) == finished_demo.summary["n_demos"]
    kinds = [log["message"].split("]")[0][1:] for log in live["logs"]]
    for kind in ("record.started", "execution.planned", "execution.started"):
        assert kind in kinds, (kind, kinds[:20])
    assert kinds[-1] == "execution.finished", kinds[-1]
    assert_tree(live, fx.CellScene(robot, _calibration()))
    assert_samples_match_fk(live, robot, minimum=3)
