"""Calibrate over real Zenoh: ``serve`` + ``sim-robot`` + ``sim-tracker --marker`` with a hidden
calibration, then ``skillcell calibrate``; the stored result meets the goal, is answered on
``<prefix>/calibration``, and the next execution plans with it and says which version.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time
from pathlib import Path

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
from skillcell.robot.handeye import se3_distance
from skillcell.service.calibration.component import pose_se3
from skillcell.service.client.session import ClientError, ServiceClient
from skillcell.service.node.zenoh_config import free_port
from skillcell.service.sim.marker import parse_frame
from skillcell.service.storage.store import Store

pytestmark = pytest.mark.integration

# The hidden truth: only sim-tracker gets it (the service has the default layout, 3 cm off).
TRUE_BASE_T_TRACKER = "0.47,0.018,-0.238,1.2,-0.8,92.0"
TRUE_FLANGE_T_MARKER = "0.025,-0.03,0.07,12,-6,25"


def store_painting(store: Store, name: str, n_samples: int = 250) -> None:
    intended = generate("painting", n_demos=1).intended
    times = intended.times[:n_samples] - intended.times[0]
    trajectory = GeneralizedTrajectory.from_path(times, intended.positions[:n_samples])
    report = LearnReport("pos,vel", 1, 2, 1, FeatureSetScore((1.0,)), None, 0, ((0.0,),))
    store.store_skill(name, Skill(trajectory, report), demo_ids=[], task="painting")


def test_calibrate_against_a_hidden_truth_then_execute_with_it(tmp_path: Path) -> None:
    data = tmp_path / "data"
    data.mkdir()
    store = Store(data / "skillcell.sqlite")
    store_painting(store, "paint")
    store.close()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = write_service_config(
        tmp_path / "cell.toml",
        data,
        endpoint,
        # A loaded 2-core CI machine can starve sim-robot for 100 ms (the executor then stops the
        # move, and the procedure asks again); what is tested here is the calibration.
        "[robot]\nrealtime_priority = 0\nspeed_scale = 1.0\nstale_feedback_ms = 300.0\n"
        '[calibration]\nmarker = "m7"\n',
    )
    group = ProcessGroup()
    events: list[pb.Event] = []
    try:
        service = ServiceProcess(group, config, tmp_path / "service.log", endpoint)
        service.start()
        robot = group.start(
            skillcell_argv("sim-robot", "--config", str(config), "--json"), tmp_path / "robot.log"
        )
        tracker = group.start(
            skillcell_argv(
                "sim-tracker", "--config", str(config), "--marker", "m7",
                "--true-base-T-tracker", TRUE_BASE_T_TRACKER,
                "--true-flange-T-marker", TRUE_FLANGE_T_MARKER,
                "--noise-mm", "0.1", "--noise-deg", "0.05", "--latency-ms", "25",
            ),
            tmp_path / "tracker.log",
        )  # fmt: skip
        with open_client_session(endpoint) as session:
            client = ServiceClient(session, pb_keys(config), timeout_s=10.0)
            service.wait_ready(client)
            session.declare_subscriber(client.keys.events, lambda s: events.append(parse_event(s)))
            # Nothing stored yet: the key says so.
            with pytest.raises(ClientError, match="no cell calibration"):
                client.query(client.keys.calibration, pb.Calibration)
            assert poll_until(lambda: executor_has_feedback(client), 60.0)
            began = time.monotonic()
            out = subprocess.run(
                skillcell_argv("calibrate", "--config", str(config), "--json"),
                capture_output=True, text=True, timeout=240, cwd=tmp_path, check=False,
            )  # fmt: skip
            seconds = time.monotonic() - began
            assert out.returncode == 0, f"{out.stdout[-2000:]}\n{out.stderr[-3000:]}"
            reply = json.loads(out.stdout.strip().splitlines()[-1])
            assert reply["accepted"] is True
            calibration = reply["calibration"]
            assert calibration["version"] == 1 and calibration["n_poses"] == 12
            assert calibration["marker"] == "m7"
            assert "pose 12/12" in out.stderr
            # The goal: within 0.5 mm and 0.1° of the hidden truth.
            stored = client.query(client.keys.calibration, pb.Calibration)
            assert stored.version == 1 and len(stored.residuals) == 12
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
                client.query(client.keys.calibration, pb.Calibration, params={"version": 1}).version
                == 1
            )
            # The TOML export reads back as the calibration with the estimated tracker frame.
            toml_out = subprocess.run(
                skillcell_argv("calibrate", "--config", str(config), "--show", "--toml", "-"),
                capture_output=True, text=True, timeout=60, cwd=tmp_path, check=False,
            )  # fmt: skip
            assert toml_out.returncode == 0, toml_out.stderr
            (tmp_path / "calibration.toml").write_text(toml_out.stdout)
            from skillcell.robot.calibration import CellCalibration

            exported = CellCalibration.load(tmp_path / "calibration.toml")
            assert (
                se3_distance(exported.base_T_tracker.to_se3(), pose_se3(stored.base_T_tracker))[0]
                < 1e-12
            )
            # The next execution plans with version 1 and says so.
            execute = client.query(
                client.keys.execute("paint"), pb.ExecuteReply, pb.ExecuteRequest(), timeout_s=60
            )
            assert execute.accepted, execute.reason
            assert execute.calibration_version == 1
            ends = ("execution.finished", "execution.stopped", "execution.failed")
            assert poll_until(lambda: any(e.kind in ends for e in events), 60), "no end event"
            ended = [e for e in events if e.kind in ends]
            assert ended[-1].kind == "execution.finished", ended[-1].message
            planned = [e for e in events if e.kind == "execution.planned"]
            assert planned and planned[-1].details["calibration_version"] == "1"
        for process in (tracker, robot):
            os.kill(process.pid, signal.SIGTERM)
            process.wait(timeout=20)
        assert '"violations": 0' in (tmp_path / "robot.log").read_text()
        os.kill(service.pid, signal.SIGTERM)
        service.process.wait(timeout=30)
    finally:
        group.close()


def pb_keys(config: Path):
    from skillcell.service.node.config import load

    return load(config).keys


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
