"""Service, sim-tracker and client as separate OS processes over real Zenoh on loopback.

Records 14 painting demos (20× speed), learns on request, reads the library in protobuf and
JSON, then SIGKILLs the service in the middle of a recording and restarts it: every completed
demo and skill is still there and the interrupted demo is marked incomplete.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import Keys
from skillcell.service.client.session import ClientError, ServiceClient
from skillcell.service.node.config import Config
from skillcell.service.node.zenoh_config import client_config, free_port

pytestmark = pytest.mark.integration

N_DEMOS = 14
LEARN_OPTIONS = ["--option", "run_hmm=false", "--option", "crf_max_iter=20"]


def skillcell(*args: str) -> list[str]:
    return [sys.executable, "-m", "skillcell.service.cli", *args]


class Processes:
    """Started processes, killed by PID at the end."""

    def __init__(self) -> None:
        self.started: list[subprocess.Popen] = []

    def start(self, argv: list[str], log: Path) -> subprocess.Popen:
        handle = log.open("ab")
        process = subprocess.Popen(argv, stdout=handle, stderr=subprocess.STDOUT, cwd=log.parent)
        handle.close()
        self.started.append(process)
        return process

    def kill_all(self) -> None:
        for process in self.started:
            if process.poll() is None:
                os.kill(process.pid, signal.SIGKILL)
                process.wait(timeout=10)


@pytest.fixture
def processes() -> Iterator[Processes]:
    procs = Processes()
    try:
        yield procs
    finally:
        procs.kill_all()


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def start_service(processes: Processes, data: Path, endpoint: str, log: Path) -> subprocess.Popen:
    return processes.start(
        skillcell("serve", "--data", str(data), "--listen", endpoint, "--quiet"), log
    )


def wait_ready(client: ServiceClient, service: subprocess.Popen, log: Path) -> pb.ServiceStatus:
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        assert service.poll() is None, f"service exited: {log.read_text()[-2000:]}"
        try:
            return client.query(client.keys.status, pb.ServiceStatus, timeout_s=1.0)
        except ClientError:
            time.sleep(0.2)
    raise AssertionError(f"service not ready in 30 s: {log.read_text()[-2000:]}")


def client_session(endpoint: str) -> zenoh.Session:
    config = Config()
    # The service may still be starting: let the client retry its connection for a while.
    return zenoh.open(client_config(config.zenoh, connect=[endpoint], timeout_s=20.0))


def test_record_learn_query_crash_restart(tmp_path: Path, processes: Processes, endpoint: str):
    data = tmp_path / "data"
    log = tmp_path / "service.log"
    keys = Keys()
    service = start_service(processes, data, endpoint, log)
    with client_session(endpoint) as session:
        client = ServiceClient(session, keys, timeout_s=10.0)
        wait_ready(client, service, log)

        # 1. sim-tracker records 14 painting demos through the service.
        tracker = subprocess.run(
            skillcell(
                "sim-tracker",
                "--task",
                "painting",
                "--demos",
                str(N_DEMOS),
                "--speed",
                "20",
                "--connect",
                endpoint,
                "--json",
            ),
            capture_output=True,
            text=True,
            timeout=120,
            cwd=tmp_path,
        )
        assert tracker.returncode == 0, tracker.stderr
        lines = [json.loads(line) for line in tracker.stdout.splitlines()]
        assert len(lines) == N_DEMOS
        for line in lines:
            assert line["reply"]["state"] == "COMPLETE"
            assert int(line["reply"]["demo"]["n_samples"]) == line["published"]  # no loss

        demos = client.demos("painting")
        assert [pb.DemoState.Name(d.state) for d in demos.demos] == ["COMPLETE"] * N_DEMOS
        complete_ids = [d.id for d in demos.demos]

        # 2. Learning on request, in the service's worker process.
        learn = subprocess.run(
            skillcell("learn-remote", "painting", "--connect", endpoint, "--json", *LEARN_OPTIONS),
            capture_output=True,
            text=True,
            timeout=300,
            cwd=tmp_path,
        )
        assert learn.returncode == 0, learn.stderr
        report = json.loads(learn.stdout)
        assert report["version"] == 1
        assert report["n_demos"] == N_DEMOS
        assert len(report["crf"]["per_demo"]) == N_DEMOS
        assert 0.5 < report["crf"]["mean"] <= 1.0
        assert [int(i) for i in report["demo_ids"]] == complete_ids

        # 3. The library answers in protobuf and in JSON, with the same content.
        skill_pb = client.skill("painting", trajectory=True)
        json_client = ServiceClient(session, keys, fmt=codec.WireFormat.JSON)
        skill_json = json_client.skill("painting", trajectory=True)
        assert skill_pb == skill_json
        raw = session.get(f"{keys.skill('painting')}?encoding=json", timeout=10).recv().ok
        assert str(raw.encoding) == "application/json"
        assert json.loads(raw.payload.to_bytes())["summary"]["version"] == 1
        n = len(skill_pb.trajectory.times)
        assert n > 100 and len(skill_pb.trajectory.positions) == 3 * n
        assert len(skill_pb.keypoints.positions) == 3 * len(skill_pb.keypoints.times)
        assert [s.name for s in client.skills().skills] == ["painting"]

        # 4. SIGKILL the service in the middle of a recording.
        slow = processes.start(
            skillcell(
                "sim-tracker",
                "--task",
                "painting",
                "--demos",
                "1",
                "--speed",
                "1",
                "--tool",
                "tool2",
                "--connect",
                endpoint,
            ),
            tmp_path / "slow-tracker.log",
        )
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            status = client.status()
            if status.recordings and status.recordings[0].n_samples > 50:
                break
            time.sleep(0.1)
        else:
            raise AssertionError("the slow recording did not start")
        time.sleep(0.3)  # let at least one more batch reach the disk
        os.kill(service.pid, signal.SIGKILL)
        service.wait(timeout=10)
        os.kill(slow.pid, signal.SIGKILL)
        slow.wait(timeout=10)

        # 5. Restart on the same data: everything completed is there, the interrupted demo is
        #    incomplete and keeps its samples.
        service = start_service(processes, data, endpoint, log)
        wait_ready(client, service, log)
        demos = client.demos("painting")
        states = {d.id: pb.DemoState.Name(d.state) for d in demos.demos}
        assert [states[i] for i in complete_ids] == ["COMPLETE"] * N_DEMOS
        interrupted = [d for d in demos.demos if d.id not in complete_ids]
        assert len(interrupted) == 1
        assert pb.DemoState.Name(interrupted[0].state) == "INCOMPLETE"
        assert interrupted[0].n_samples > 50
        assert "interrupted" in interrupted[0].quality.note
        assert client.skill("painting").summary.version == 1
        assert client.skill("painting", trajectory=True).trajectory == skill_pb.trajectory
        # The incomplete demo is never learned from: learning still sees 14 complete demos.
        assert len(client.demos("painting", state="complete").demos) == N_DEMOS
