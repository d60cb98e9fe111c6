"""The real service behind mutual TLS and access control: allowed devices work, denied ones can't.

`skillcell serve --config service-mtls.toml` (configs/security/, certificates made at run time)
on 127.0.0.1 with a free port; devices are the real client commands with their own
`<device>-mtls.toml`, and raw zenoh sessions (probes) for what an attacker would send. Zenoh
drops denied puts silently, so the checks look at what the service kept or sent: the recorded
demo, the executor's robot feedback, the setpoint stream, the skill library.
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh
from _security_support import (
    Deployment,
    Probe,
    make_pki,
    probes,
    skillcell,
    stop,
    talker,
    wait_for_line,
)

from skillcell.learning.skill import FeatureSetScore, GeneralizedTrajectory, LearnReport, Skill
from skillcell.learning.synthetic import generate
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import Keys
from skillcell.robot.model import RobotModel
from skillcell.service.client.session import ServiceClient
from skillcell.service.node.config import load
from skillcell.service.node.zenoh_config import client_config, free_port
from skillcell.service.storage.store import Store
from watchers import StreamWatch

pytestmark = pytest.mark.integration

KEYS = Keys.for_cell("cell1")
NOT_TRACKERS = ("operator1", "viewer1", "robot-driver")
NOT_OPERATORS = ("viewer1", "tracker1", "robot-driver")
NOT_DRIVERS = ("operator1", "viewer1", "tracker1")
NO_REPLY = dict.fromkeys(NOT_OPERATORS, 0)
END_KINDS = ("execution.finished", "execution.stopped", "execution.failed")


def store_skill(store: Store, name: str, n_samples: int) -> None:
    """A short stretch of the painting path as a skill, straight into the store."""
    path = generate("painting", n_demos=1).intended
    times = path.times[:n_samples] - path.times[0]
    positions = path.positions[:n_samples]
    trajectory = GeneralizedTrajectory.from_path(times, positions)
    report = LearnReport("pos,vel", 1, 2, 1, FeatureSetScore((1.0,)), None, 0, ((0.0,),))
    store.store_skill(name, Skill(trajectory, report), demo_ids=[], task="painting")


class Cell:
    """The service, its devices' configs, an operator's observer session; sim-robot on demand."""

    def __init__(self, deployment: Deployment, service_toml: Path, logs: Path) -> None:
        self.deployment = deployment
        self.service_toml = service_toml
        self.logs = logs
        self.service: subprocess.Popen | None = None
        self.robot: subprocess.Popen | None = None
        self.observer = StreamWatch()
        self.kept_demo = 0
        self.client: ServiceClient

    def toml(self, device: str) -> Path:
        return self.deployment.etc / f"{device}-mtls.toml"

    def run(self, device: str, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
        """A client command as ``device`` (its own certificate and TOML)."""
        command = skillcell(*args, "--config", str(self.toml(device)))
        return subprocess.run(command, capture_output=True, text=True, timeout=timeout)

    def run_together(self, *commands: tuple[str, ...]) -> list[subprocess.CompletedProcess]:
        """Several client commands at once, each ``(device, *args)``; results in order."""
        running = [
            subprocess.Popen(
                skillcell(*args, "--config", str(self.toml(device))),
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for device, *args in commands
        ]
        done = []
        for process in running:
            try:
                out, err = process.communicate(timeout=90)
            finally:
                stop(process)
            done.append(subprocess.CompletedProcess(process.args, process.returncode, out, err))
        return done

    def replies(self, devices: tuple[str, ...], selector: str, payload: bytes = b"") -> dict:
        """How many replies each device's raw session gets to one query (all at once)."""
        action = f"get:{selector}" + (f"@{payload.hex()}" if payload else "")
        with probes() as running:
            asked = {d: Probe(device_probe(self, d, [action])) for d in devices}
            running.extend(asked.values())
            for device, probe in asked.items():
                assert probe.wait_exit(30) == 0, probe.output()
                assert probe.named("connected"), (device, probe.output())
            return {d: sum(e["replies"] for e in p.named("get_done")) for d, p in asked.items()}

    def start_robot(self) -> None:
        if self.robot is not None and self.robot.poll() is None:
            return
        log = self.logs / "sim-robot.log"
        self.robot = subprocess.Popen(
            skillcell("sim-robot", "--config", str(self.toml("robot-driver"))),
            stdout=log.open("w"), stderr=subprocess.STDOUT,
        )  # fmt: skip
        deadline = time.monotonic() + 40
        while self.feedback_age_ms() is None or self.feedback_age_ms() > 500:
            assert self.robot.poll() is None, log.read_text()[-3000:]
            assert time.monotonic() < deadline, f"no robot state: {log.read_text()[-3000:]}"
            time.sleep(0.2)

    def stop_robot(self) -> None:
        if self.robot is not None:
            stop(self.robot)
            self.robot = None

    def executor_details(self) -> dict[str, str]:
        status = self.client.query(KEYS.status, pb.ServiceStatus)
        for component in status.components:
            if component.name == "executor":
                return dict(component.details)
        raise AssertionError(f"no executor in {status}")

    def feedback_age_ms(self) -> float | None:
        """The executor's robot feedback age (None: never had any)."""
        text = self.executor_details()["robot_feedback"]
        return None if text == "never" else float(text.split()[0])


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cell]:
    root = tmp_path_factory.mktemp("secure-cell")
    deployment = Deployment(root=root, pki=make_pki(root / "pki"), port=free_port())
    deployment.install()
    deployment.data.mkdir()
    store = Store(deployment.data / "skillcell.sqlite")
    store_skill(store, "paint", 200)
    store_skill(store, "keep", 120)
    demo_id = store.create_demo("keep", "wand", note="kept for the delete test")
    store.finish_demo(demo_id, "discarded", 0, 0.0, {})
    store.close()
    # The example service TOML as is, except: no browser preview in tests, full speed.
    service_toml = deployment.config(
        "service-mtls.toml",
        **{"[preview]\n": "[robot]\nspeed_scale = 1.0\n\n[preview]\nenabled = false\n"},
    )
    cell = Cell(deployment, service_toml, root)
    cell.kept_demo = demo_id
    log = root / "service.log"
    cell.service = subprocess.Popen(
        skillcell("serve", "--config", str(service_toml)), stdout=log.open("w"),
        stderr=subprocess.STDOUT,
    )  # fmt: skip
    try:
        wait_for_line(log, "skillcell serve: ready", cell.service, timeout=60)
        operator = load(cell.toml("operator1")).zenoh
        with zenoh.open(client_config(operator, timeout_s=10.0)) as session:
            cell.client = ServiceClient(session, KEYS, timeout_s=10.0)
            session.declare_subscriber(KEYS.robot_setpoint, cell.observer.setpoints.on_sample)
            session.declare_subscriber(KEYS.events, cell.observer.events.on_sample)
            yield cell
    finally:
        cell.stop_robot()
        stop(cell.service)


def tracker_samples(tool: str, n: int, start: float) -> list[str]:
    """Valid TrackerSample puts (100 Hz, moving), as probe actions."""
    actions = []
    for i in range(n):
        sample = pb.TrackerSample(time=start + i * 0.01, tool=tool, sequence=i)
        sample.position.x, sample.position.y, sample.position.z = 0.5 + 0.001 * i, 0.1, 0.3
        sample.orientation.w = 1.0
        actions.append(f"put:{KEYS.tracker_pose(tool)}={sample.SerializeToString().hex()}")
    return actions


def joint_states(n: int, q: float) -> list[str]:
    actions = []
    names = RobotModel.load("ur5").joint_names
    for i in range(n):
        state = pb.JointState(time=i * 0.01, joint_names=names, q=[q] * len(names))
        state.qd.extend([0.0] * len(names))
        actions += [f"put:{KEYS.robot_state}={state.SerializeToString().hex()}", "sleep:0.01"]
    return actions


def device_probe(cell: Cell, device: str, actions: list[str]) -> list[str]:
    config = cell.deployment.etc / f"{device}-mtls.json5"
    # Let the service's subscriber declarations arrive before publishing.
    return talker(config, "sleep:0.5", *actions, "sleep:0.3")


# ---------------------------------------------------------------- tracker samples


def test_only_trackers_inject_tracker_samples(cell: Cell) -> None:
    started = cell.client.record(pb.RecordRequest.START, tool="wand", skill="injected")
    assert started.accepted, started
    with probes() as running:
        for device in NOT_TRACKERS:
            running.append(Probe(device_probe(cell, device, tracker_samples("wand", 20, 100.0))))
        running.append(Probe(device_probe(cell, "tracker1", tracker_samples("wand", 30, 0.0))))
        for probe in running:
            assert probe.wait_exit(30) == 0, probe.output()
            assert probe.named("connected"), probe.output()
    stopped = cell.client.record(pb.RecordRequest.STOP, tool="wand")
    # Exactly the tracker's 30 samples: the 60 others never reached the recorder.
    assert stopped.demo.quality.n_received == 30, stopped
    assert stopped.demo.n_samples == 30
    assert stopped.demo.state == pb.COMPLETE


def test_sim_tracker_records_as_a_tracker_and_not_as_a_viewer(cell: Cell) -> None:
    args = ("sim-tracker", "--task", "painting", "--demos", "1", "--speed", "25", "--json")
    denied, allowed = cell.run_together(
        ("viewer1", *args, "--skill", "by_viewer", "--timeout", "3"),
        ("tracker1", *args, "--skill", "by_tracker"),
    )
    assert allowed.returncode == 0, allowed.stderr
    assert denied.returncode != 0
    assert "no reply" in denied.stderr
    demos = cell.client.query(KEYS.demos, pb.DemoList).demos
    by_skill = {d.skill: d for d in demos}
    assert "by_viewer" not in by_skill
    assert by_skill["by_tracker"].state == pb.COMPLETE
    assert by_skill["by_tracker"].n_samples > 1000


# ---------------------------------------------------------------- robot state


def test_only_the_robot_driver_sets_the_robot_state(cell: Cell) -> None:
    cell.stop_robot()
    before = cell.feedback_age_ms()
    measured = time.monotonic()
    with probes() as running:
        for device in NOT_DRIVERS:
            running.append(Probe(device_probe(cell, device, joint_states(60, 0.3))))
        for probe in running:
            assert probe.wait_exit(30) == 0, probe.output()
            assert probe.named("connected"), probe.output()
    # The executor heard none of those 180 states (its feedback is as old as before, or
    # older)...
    age = cell.feedback_age_ms()
    if before is None:
        assert age is None, age
    else:
        elapsed_ms = (time.monotonic() - measured) * 1e3
        assert age is not None and age > before + elapsed_ms - 250, (before, elapsed_ms, age)
    # ...while the driver's states arrive.
    cell.start_robot()
    assert cell.feedback_age_ms() < 500


# ---------------------------------------------------------------- execute and delete


def test_only_operators_execute_skills(cell: Cell) -> None:
    cell.start_robot()
    setpoints, events = cell.observer.mark()
    executions = cell.executor_details()["executions"]
    request = pb.ExecuteRequest(skill="paint").SerializeToString()
    assert cell.replies(NOT_OPERATORS, KEYS.execute("paint"), request) == NO_REPLY
    as_viewer = cell.run("viewer1", "execute", "paint", "--timeout", "3")
    assert as_viewer.returncode != 0 and "no reply" in as_viewer.stderr, as_viewer.stderr
    # The requests never reached the executor: nothing planned, nothing streamed.
    assert cell.executor_details()["executions"] == executions
    assert not [k for k in cell.observer.events.kinds(events) if k.startswith("execution")]
    assert cell.observer.mark()[0] == setpoints, "a denied execute moved the robot"
    assert "paint" in {s.name for s in cell.client.query(KEYS.skills, pb.SkillList).skills}
    # The operator's request is executed: setpoints stream through the service, gap-free.
    allowed = cell.run("operator1", "execute", "paint")
    assert allowed.returncode == 0 and "accepted" in allowed.stdout, allowed.stderr
    cell.observer.events.wait_for(END_KINDS, events, 60)
    assert cell.observer.mark()[0] > setpoints + 100, "the operator's execute sent no motion"
    assert np.all(np.diff(cell.observer.setpoints.sequences(setpoints)) == 1), "sequence gaps"


def test_only_operators_delete_skills(cell: Cell) -> None:
    assert cell.replies(NOT_OPERATORS, f"{KEYS.skill('keep')}?delete=1") == NO_REPLY
    as_viewer, listing = cell.run_together(
        ("viewer1", "skills", "delete", "keep", "--version", "1", "--timeout", "3"),
        ("viewer1", "skills", "list", "--json"),
    )
    assert as_viewer.returncode != 0 and "no reply" in as_viewer.stderr, as_viewer.stderr
    names = {s.name for s in cell.client.query(KEYS.skills, pb.SkillList).skills}
    assert "keep" in names
    # Reading one skill goes with deleting it (same key): viewers get the list only.
    assert listing.returncode == 0 and "keep" in listing.stdout, listing.stderr
    assert cell.replies(("viewer1",), KEYS.skill("keep")) == {"viewer1": 0}
    allowed = cell.run("operator1", "skills", "delete", "keep", "--version", "1")
    assert allowed.returncode == 0, allowed.stderr
    names = {s.name for s in cell.client.query(KEYS.skills, pb.SkillList).skills}
    assert "keep" not in names


def test_only_operators_delete_demos(cell: Cell) -> None:
    demo = str(cell.kept_demo)
    assert cell.replies(NOT_OPERATORS, f"{KEYS.demos}?delete={demo}") == NO_REPLY
    assert cell.kept_demo in {d.id for d in cell.client.query(KEYS.demos, pb.DemoList).demos}
    allowed = cell.run("operator1", "demos", "delete", demo)
    assert allowed.returncode == 0, allowed.stderr
    assert cell.kept_demo not in {d.id for d in cell.client.query(KEYS.demos, pb.DemoList).demos}
