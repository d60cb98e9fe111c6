"""Calibrate over real Zenoh: ``serve`` + ``sim-robot`` + ``sim-tracker --marker`` with a hidden
calibration, then ``skillcell calibrate``; the stored result meets the goal, is answered on
``<prefix>/calibration``, and the next execution plans with it and says which version. Then a
pose measured badly once (``sim-tracker --reflection-at``, a reflection on the marker at that
pose's joints): ``skillcell calibrate`` measures it again, the service leaves nothing out and
stores the calibration, within the goal of the hidden truth.

The service and sim-robot are started once for the module (each test starts its own
sim-tracker, which holds the truth and the reflection); each test stores one version more.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zenoh

from harness.processes import (
    ProcessGroup,
    ServiceProcess,
    open_client_session,
    poll_until,
    skillcell_argv,
    write_service_config,
)
from skillcell.learning.skill import FeatureSetScore, GeneralizedTrajectory, LearnReport, Skill
from skillcell.learning.synthetic import generate
from skillcell.proto import skillcell_pb2 as pb
from skillcell.robot.calibration import CellCalibration
from skillcell.robot.calibration_poses import PoseGenerationError, generate_calibration_poses
from skillcell.robot.handeye import se3_distance
from skillcell.robot.model import RobotModel
from skillcell.service.calibration.component import pose_se3
from skillcell.service.calibration.procedure import Sensors, prior_frames
from skillcell.service.client.session import ClientError, ServiceClient
from skillcell.service.commands.calibrate import run_options
from skillcell.service.node.config import load
from skillcell.service.node.zenoh_config import free_port, worker_config
from skillcell.service.sim.marker import parse_frame
from skillcell.service.storage.store import Store

pytestmark = pytest.mark.integration

# The hidden truth: only sim-tracker gets it (the service has the default layout, 3 cm off).
TRUE_BASE_T_TRACKER = "0.47,0.018,-0.238,1.2,-0.8,92.0"
TRUE_FLANGE_T_MARKER = "0.025,-0.03,0.07,12,-6,25"
MARKER = "m7"


def store_painting(store: Store, name: str, n_samples: int = 250) -> None:
    intended = generate("painting", n_demos=1).intended
    times = intended.times[:n_samples] - intended.times[0]
    trajectory = GeneralizedTrajectory.from_path(times, intended.positions[:n_samples])
    report = LearnReport("pos,vel", 1, 2, 1, FeatureSetScore((1.0,)), None, 0, ((0.0,),))
    store.store_skill(name, Skill(trajectory, report), demo_ids=[], task="painting")


@dataclass
class Cell:
    """``serve`` and ``sim-robot`` running; a client session on the service."""

    root: Path
    config: Path
    group: ProcessGroup
    client: ServiceClient
    events: list[pb.Event]

    def start_tracker(self, log: str, *extra: str) -> subprocess.Popen:
        """``sim-tracker --marker`` with the hidden truth (and ``extra`` options), publishing."""
        process = self.group.start(
            skillcell_argv(
                "sim-tracker", "--config", str(self.config), "--marker", MARKER,
                "--true-base-T-tracker", TRUE_BASE_T_TRACKER,
                "--true-flange-T-marker", TRUE_FLANGE_T_MARKER,
                "--noise-mm", "0.1", "--noise-deg", "0.05", "--latency-ms", "25", *extra,
            ),
            self.root / log,
        )  # fmt: skip
        self.wait_for_marker()
        return process

    def wait_for_marker(self, timeout_s: float = 60.0) -> None:
        """Until the marker's first sample arrives (the tracker is up and sees the robot)."""
        samples = self.client.session.declare_subscriber(
            self.client.keys.tracker_pose(MARKER), zenoh.handlers.FifoChannel(16)
        )
        try:
            assert poll_until(lambda: samples.handler.try_recv() is not None, timeout_s)
        finally:
            samples.undeclare()

    def calibrate(self, *extra: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            skillcell_argv("calibrate", "--config", str(self.config), "--json", *extra),
            capture_output=True, text=True, timeout=240, cwd=self.root, check=False,
        )  # fmt: skip

    def newest_version(self) -> int:
        try:
            return self.client.query(self.client.keys.calibration, pb.Calibration).version
        except ClientError:
            return 0


def stop(process: subprocess.Popen) -> None:
    os.kill(process.pid, signal.SIGTERM)
    process.wait(timeout=20)


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cell]:
    root = tmp_path_factory.mktemp("calibration")
    data = root / "data"
    data.mkdir()
    store = Store(data / "skillcell.sqlite")
    store_painting(store, "paint")
    store.close()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = write_service_config(
        root / "cell.toml",
        data,
        endpoint,
        # A loaded 2-core CI machine can starve sim-robot for 100 ms (the executor then stops the
        # move, and the procedure asks again); what is tested here is the calibration.
        "[robot]\nrealtime_priority = 0\nspeed_scale = 1.0\nstale_feedback_ms = 300.0\n"
        f'[calibration]\nmarker = "{MARKER}"\n',
    )
    group = ProcessGroup()
    events: list[pb.Event] = []
    try:
        service = ServiceProcess(group, config, root / "service.log", endpoint)
        service.start()
        robot = group.start(
            skillcell_argv("sim-robot", "--config", str(config), "--json"), root / "robot.log"
        )
        with open_client_session(endpoint) as session:
            client = ServiceClient(session, load(config).keys, timeout_s=10.0)
            service.wait_ready(client)
            session.declare_subscriber(client.keys.events, lambda s: events.append(parse_event(s)))
            # Nothing stored yet: the key says so.
            with pytest.raises(ClientError, match="no cell calibration"):
                client.query(client.keys.calibration, pb.Calibration)
            assert poll_until(lambda: executor_has_feedback(client), 60.0)
            yield Cell(root, config, group, client, events)
        stop(robot)
        assert '"violations": 0' in (root / "robot.log").read_text()
        os.kill(service.pid, signal.SIGTERM)
        service.process.wait(timeout=30)
    finally:
        group.close()


def test_calibrate_against_a_hidden_truth_then_execute_with_it(cell: Cell) -> None:
    client, events = cell.client, cell.events
    version = cell.newest_version() + 1
    tracker = cell.start_tracker("tracker.log")
    try:
        began = time.monotonic()
        out = cell.calibrate()
        seconds = time.monotonic() - began
        assert out.returncode == 0, f"{out.stdout[-2000:]}\n{out.stderr[-3000:]}"
        reply = json.loads(out.stdout.strip().splitlines()[-1])
        assert reply["accepted"] is True
        calibration = reply["calibration"]
        assert calibration["version"] == version and calibration["n_poses"] == 12
        assert calibration["marker"] == "m7"
        assert "pose 12/12" in out.stderr
        # The goal: within 0.5 mm and 0.1° of the hidden truth.
        stored = client.query(client.keys.calibration, pb.Calibration)
        assert stored.version == version and len(stored.residuals) == 12
        distance, angle = se3_distance(
            pose_se3(stored.base_T_tracker), parse_frame(TRUE_BASE_T_TRACKER)
        )
        assert distance < 0.5e-3 and math.degrees(angle) < 0.1, (distance, angle, seconds)
        marker_distance, _ = se3_distance(
            pose_se3(stored.flange_T_marker), parse_frame(TRUE_FLANGE_T_MARKER)
        )
        assert marker_distance < 1e-3
        assert stored.max_position_mm < 1.0 and stored.loo_max_position_mm > 0.0
        assert (
            client.query(
                client.keys.calibration, pb.Calibration, params={"version": version}
            ).version
            == version
        )
        # The TOML export reads back as the calibration with the estimated tracker frame.
        toml_out = subprocess.run(
            skillcell_argv("calibrate", "--config", str(cell.config), "--show", "--toml", "-"),
            capture_output=True, text=True, timeout=60, cwd=cell.root, check=False,
        )  # fmt: skip
        assert toml_out.returncode == 0, toml_out.stderr
        (cell.root / "calibration.toml").write_text(toml_out.stdout)
        exported = CellCalibration.load(cell.root / "calibration.toml")
        assert (
            se3_distance(exported.base_T_tracker.to_se3(), pose_se3(stored.base_T_tracker))[0]
            < 1e-12
        )
        # The next execution plans with this version and says so.
        execute = client.query(
            client.keys.execute("paint"), pb.ExecuteReply, pb.ExecuteRequest(), timeout_s=60
        )
        assert execute.accepted, execute.reason
        assert execute.calibration_version == version
        ends = ("execution.finished", "execution.stopped", "execution.failed")
        assert poll_until(lambda: any(e.kind in ends for e in events), 60), "no end event"
        ended = [e for e in events if e.kind in ends]
        assert ended[-1].kind == "execution.finished", ended[-1].message
        planned = [e for e in events if e.kind == "execution.planned"]
        assert planned and planned[-1].details["calibration_version"] == str(version)
    finally:
        stop(tracker)


#: Poses of the reflection test: at least the 8 the bad-pose screen needs, fewer than the
#: default 12 to keep the test short.
REFLECTION_POSES = 8
BAD_POSE = 3


def test_a_pose_measured_badly_once_is_measured_again_and_kept(cell: Cell) -> None:
    """sim-tracker measures the marker 5 mm and 2° off the first time the robot is at pose 3's
    joints (``--reflection-at``); the service names that pose, ``skillcell calibrate`` moves
    there again and the second, clean measurement is kept: nothing left out, the calibration
    stored as the newest version (the one planning uses) and within the goal of the truth."""
    client = cell.client
    version = cell.newest_version() + 1
    # The poses skillcell calibrate will generate: the same inputs as run_calibration's.
    config = load(cell.config)
    robot = RobotModel.load(config.robot.name)
    arguments = {"poses": REFLECTION_POSES, "seed": None, "marker": None, "speed": None}
    options = run_options(
        argparse.Namespace(**arguments, settle=None, average=None), config.section("calibration")
    )
    # A Zenoh client of the service, as skillcell calibrate is: sim-robot's states reach the
    # service's clients, not its other peers.
    with zenoh.open(worker_config(config.zenoh)) as routed:
        sensors = Sensors(ServiceClient(routed, config.keys), MARKER)
        try:
            start = np.array(sensors.latest_state(timeout_s=10.0).q, dtype=float)  # at rest
        finally:
            sensors.close()
    prior_tracker, prior_marker = prior_frames(
        client, CellCalibration.load(config.robot.calibration, config.robot.name)
    )
    poses = generate_calibration_poses(
        robot, prior_tracker, options.volume, options.poses, prior_marker, q_start=start
    )
    assert not isinstance(poses, PoseGenerationError), poses
    bad_q = ",".join(repr(float(v)) for v in poses.q[BAD_POSE])
    tracker = cell.start_tracker("tracker_reflection.log", "--reflection-at", bad_q)
    since = len(cell.events)
    try:
        out = cell.calibrate("--poses", str(REFLECTION_POSES))
    finally:
        stop(tracker)
    assert out.returncode == 0, f"{out.stdout[-2000:]}\n{out.stderr[-3000:]}"
    # Named, measured again (the pose's progress line twice), and why: the bad measurement.
    # Which pose it is follows calibrate's own tour from the state it starts at (pose 3 of
    # the poses generated here, or a neighbour in the tour: once pose 2), so the pose is the
    # one the service named, and its 5 mm tie it to the reflection.
    remeasure = [e for e in cell.events[since:] if e.kind == "calibration.remeasure"]
    assert len(remeasure) == 1, remeasure
    named = int(remeasure[0].details["pose"])
    assert f"measuring again: pose {named} stands out" in out.stderr, out.stderr[-3000:]
    lines = out.stderr.splitlines()
    assert sum(line.startswith(f"pose {named + 1}/{REFLECTION_POSES}:") for line in lines) == 2
    off_mm = float(remeasure[0].message.split(" is ", 1)[1].split(" mm", 1)[0])
    assert off_mm > 3.0, remeasure[-1].message  # the reflection's 5 mm, seen from the others
    # Kept: nothing left out, the newest version, within 0.5 mm and 0.1° of the truth.
    reply = json.loads(out.stdout.strip().splitlines()[-1])
    assert reply["accepted"] is True, reply
    calibration = reply["calibration"]
    assert calibration["version"] == version and calibration["n_poses"] == REFLECTION_POSES
    assert calibration.get("left_out", []) == []
    stored = client.query(client.keys.calibration, pb.Calibration)
    assert stored.version == version and list(stored.left_out) == []
    assert stored.residuals[named].position_mm < 0.5 and stored.max_position_mm < 1.0
    distance, angle = se3_distance(
        pose_se3(stored.base_T_tracker), parse_frame(TRUE_BASE_T_TRACKER)
    )
    assert distance < 0.5e-3 and math.degrees(angle) < 0.1, (distance, angle)
    status = client.query(client.keys.status, pb.ServiceStatus, timeout_s=5.0)
    (component,) = [c for c in status.components if c.name == "calibration"]
    assert component.details["version"] == str(version)
    stored_events = [e for e in cell.events if e.kind == "calibration.stored"]
    assert stored_events and stored_events[-1].details["version"] == str(version)
    assert "left out" not in stored_events[-1].message


def parse_event(sample: zenoh.Sample) -> pb.Event:
    event = pb.Event()
    event.ParseFromString(sample.payload.to_bytes())
    return event


def executor_has_feedback(client: ServiceClient) -> bool:
    status = client.query(client.keys.status, pb.ServiceStatus, timeout_s=2.0)
    for component in status.components:
        if component.name == "executor":
            feedback = component.details.get("robot_feedback", "never")
            ready = component.details.get("control_process", "").startswith("pid")
            return ready and feedback != "never" and float(feedback.split()[0]) < 200
    return False
