"""The crash loop: SIGKILL ``skillcell serve`` at random moments, restart, check the store.

Used by tests/reliability/test_reliability_crash.py (six kills) and benchmarks/crash_loop.py.
"""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from harness.processes import (
    ProcessGroup,
    ServiceProcess,
    describe,
    open_client_session,
    poll_until,
    skillcell_argv,
    wait_gone,
    write_service_config,
)
from harness.seeding import seed_crash_store
from harness.snapshots import demo_digest, integrity_check
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import Keys
from skillcell.service.client.session import ClientError, ServiceClient
from skillcell.service.node.zenoh_config import free_port
from watchers import EventLog

CRASH_MOMENTS = ("recording", "learning", "writing_skill", "executing")
CRASH_LEARN_OPTIONS = {
    "run_hmm": "false",
    "crf_max_iter": "10",
    "n_symbols": "8",
    "n_keypoint_clusters": "8",
    "n_jobs": "1",
}


@dataclass
class CrashFigures:
    runs: int = 0
    by_moment: Counter = field(default_factory=Counter)
    demos_completed: int = 0
    demos_interrupted: int = 0
    skills_reported: int = 0
    learns_interrupted: int = 0
    stale_holds: int = 0
    rest_stops: int = 0  # the control process stopped the robot itself when the service died
    orphans: int = 0
    orphan_exit_s: float = 0.0  # longest time a child of the killed service took to exit
    integrity: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, object]:
        return {
            "runs": self.runs,
            "by_moment": dict(self.by_moment),
            "demos_completed": self.demos_completed,
            "demos_interrupted": self.demos_interrupted,
            "skills_reported_learned": self.skills_reported,
            "learns_interrupted": self.learns_interrupted,
            "sim_robot_stale_holds": self.stale_holds,
            "control_rest_stops": self.rest_stops,
            "orphan_processes": self.orphans,
            "max_child_exit_s": round(self.orphan_exit_s, 2),
            "integrity_ok": self.integrity.count("ok"),
        }


class CrashLoop:
    """SIGKILL ``skillcell serve`` at random moments; after each kill check the store.

    Ground truth kept by the loop: every demo a STOP reply called complete (its sample rows'
    digest), every skill version a learn reply reported (its LearnReport), and every skill's
    trajectory once it was seen after a restart.
    """

    def __init__(self, workdir: Path, seed: int = 0) -> None:
        import random

        self.workdir = workdir
        self.rng = random.Random(seed)
        self.data = workdir / "data"
        self.data.mkdir(parents=True, exist_ok=True)
        self.db = self.data / "skillcell.sqlite"
        seed_crash_store(self.db)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.config_path = write_service_config(
            workdir / "cell.toml",
            self.data,
            self.endpoint,
            # The learner at normal priority (SCHED_BATCH, nice 0), not the default SCHED_IDLE:
            # this loop checks what a kill leaves behind, and a SCHED_IDLE worker gets no CPU
            # at all while other work saturates both cores, so its learn could outlast the
            # loop's waits (a flake seen in full-suite runs). Scheduling has its own tests.
            '[learner]\nnice = 0\nscheduler = "batch"\n'
            "[robot]\nspeed_scale = 1.0\nstale_feedback_ms = 100.0\n",
        )
        self.group = ProcessGroup()
        self.service = ServiceProcess(
            self.group, self.config_path, workdir / "service.log", self.endpoint
        )
        self.complete: dict[int, tuple[str, int, str]] = {}
        self.reported: dict[tuple[str, int], pb.LearnReport] = {}
        self.trajectories: dict[tuple[str, int], bytes] = {}
        self.figures = CrashFigures()
        self._tools = 0

    def close(self) -> None:
        self.group.close()

    # --- one run ------------------------------------------------------------------------------
    def run(self, moment: str) -> None:
        self.service.start()
        with open_client_session(self.endpoint) as session:
            client = ServiceClient(session, Keys(), timeout_s=10.0)
            self.service.wait_ready(client)
            self.verify(client)
            events = EventLog()
            sub = session.declare_subscriber(client.keys.events, events.on_sample)
            try:
                getattr(self, f"_crash_while_{moment}")(session, client, events)
            finally:
                sub.undeclare()
        self.figures.runs += 1
        self.figures.by_moment[moment] += 1
        self.figures.integrity.append(integrity_check(self.db))
        assert self.figures.integrity[-1] == "ok", self.figures.integrity[-1]

    def _kill(self) -> None:
        children = self.service.kill()
        # Workers (learning, control loop) must not outlive the service.
        began = time.monotonic()
        survivors = wait_gone(children, timeout=5.0)
        self.figures.orphan_exit_s = max(self.figures.orphan_exit_s, time.monotonic() - began)
        self.figures.orphans += len(survivors)
        assert not survivors, f"processes outlived the killed service: {describe(survivors)}"

    def _record_one(self, session: zenoh.Session, client: ServiceClient, n: int) -> int:
        self._tools += 1
        tool = f"tool{self._tools}"
        start = client.record(pb.RecordRequest.START, tool=tool, skill="scratch")
        publisher = session.declare_publisher(
            client.keys.tracker_pose(tool), congestion_control=zenoh.CongestionControl.BLOCK
        )
        for k in range(n):
            sample = pb.TrackerSample(
                time=0.01 * k, tool=tool, position=pb.Vector3(x=0.001 * k, y=0.2, z=0.3)
            )
            publisher.put(sample.SerializeToString())
        publisher.undeclare()
        stop = client.record(pb.RecordRequest.STOP, tool=tool, end_time=0.01 * (n - 1))
        assert stop.state == pb.COMPLETE and stop.demo.n_samples == n, stop
        self.complete[start.demo_id] = demo_digest(self.db, start.demo_id)
        self.figures.demos_completed += 1
        return start.demo_id

    def _crash_while_recording(self, session, client, events) -> None:
        self._record_one(session, client, self.rng.randint(20, 200))
        self._tools += 1
        tool = f"tool{self._tools}"
        demo_id = client.record(pb.RecordRequest.START, tool=tool, skill="scratch").demo_id
        publisher = session.declare_publisher(client.keys.tracker_pose(tool))
        kill_at = time.monotonic() + self.rng.uniform(0.2, 1.5)
        k = 0
        while time.monotonic() < kill_at:
            sample = pb.TrackerSample(time=0.01 * k, position=pb.Vector3(x=0.01, y=0.2, z=0.3))
            publisher.put(sample.SerializeToString())
            k += 1
            time.sleep(0.01)
        self._kill()
        publisher.undeclare()
        self.interrupted_demo = demo_id
        self.figures.demos_interrupted += 1

    def _learn_async(self, session, client) -> tuple[threading.Thread, list]:
        outcome: list = []

        def ask() -> None:
            try:
                outcome.append(
                    client.learn("paint", pb.LearnRequest(options=CRASH_LEARN_OPTIONS), 60.0)
                )
            except ClientError as exc:
                outcome.append(exc)

        thread = threading.Thread(target=ask, daemon=True)
        thread.start()
        return thread, outcome

    def _note_learn(self, thread: threading.Thread, outcome: list) -> None:
        thread.join(timeout=15)
        if outcome and isinstance(outcome[0], pb.LearnReport):
            report = outcome[0]
            self.reported[(report.skill, report.version)] = report
            self.figures.skills_reported += 1
        else:
            self.figures.learns_interrupted += 1

    def _crash_while_learning(self, session, client, events) -> None:
        # One learn to the end (a reported version), then a second one killed at random.
        thread, outcome = self._learn_async(session, client)
        thread.join(timeout=60)
        self._note_learn(thread, outcome)
        assert outcome and isinstance(outcome[0], pb.LearnReport), outcome
        since = events.mark()
        thread, outcome = self._learn_async(session, client)
        events.wait_for(("learn.started",), since, timeout=10)
        time.sleep(self.rng.uniform(0.0, 3.0))
        self._kill()
        self._note_learn(thread, outcome)

    def _crash_while_writing_skill(self, session, client, events) -> None:
        thread, outcome = self._learn_async(session, client)
        # The worker's last progress comes right before the service stores the skill.
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            done = [e for e in events.of_kind("learn.progress") if e.details.get("stage") == "done"]
            if done or outcome:
                break
            time.sleep(0.002)
        time.sleep(self.rng.uniform(0.0, 0.03))
        self._kill()
        self._note_learn(thread, outcome)

    def _crash_while_executing(self, session, client, events) -> None:
        robot_log = self.workdir / "sim-robot.log"
        robot = subprocess.Popen(
            skillcell_argv("sim-robot", "--config", str(self.config_path), "--json"),
            stdout=subprocess.PIPE,
            stderr=robot_log.open("ab"),
            text=True,
        )
        self.group.popens.append(robot)
        seen: list[tuple[float, float]] = []  # (arrival, max |qd|) of every setpoint

        def on_setpoint(sample: zenoh.Sample) -> None:
            message = pb.JointSetpoint()
            message.ParseFromString(sample.payload.to_bytes())
            seen.append((time.monotonic(), max((abs(v) for v in message.qd), default=0.0)))

        subscriber = session.declare_subscriber(client.keys.robot_setpoint, on_setpoint)
        try:
            deadline = time.monotonic() + 30
            while True:
                reply = client.query(
                    client.keys.execute("move"),
                    pb.ExecuteReply,
                    pb.ExecuteRequest(skill="move", speed_scale=1.0),
                )
                if reply.accepted or time.monotonic() > deadline:
                    break
                time.sleep(0.3)  # robot state not there yet
            assert reply.accepted, reply.reason
            # Kill in the skill phase, while the robot moves (at rest a lost stream needs no
            # hold: the approach ends at rest before the skill starts).
            deadline = time.monotonic() + 20
            while not [
                e for e in events.of_kind("execution.phase") if e.details.get("phase") == "skill"
            ]:
                assert time.monotonic() < deadline, f"no skill phase: {events.kinds()}"
                time.sleep(0.01)
            time.sleep(self.rng.uniform(0.2, 1.5))
            killed_at = time.monotonic()
            self._kill()
            # The stream must end: quiet for 0.3 s (> sim-robot's 100 ms stale limit).
            assert poll_until(lambda: seen and time.monotonic() - seen[-1][0] > 0.3, 10.0)
            robot.send_signal(signal.SIGINT)
            out, _ = robot.communicate(timeout=15)
        finally:
            subscriber.undeclare()
            if robot.poll() is None:
                robot.kill()
                robot.wait(timeout=5)
        report = json.loads(out.strip().splitlines()[-1])
        assert report["violations"] == 0 and report["sequence_gaps"] == 0, report
        # Either the stream stopped mid-motion and the driver held, or the control process
        # brought the robot to rest itself (jerk-limited: no violations) before it went quiet.
        after_kill = [qd for arrival, qd in seen if arrival > killed_at]
        stopped_at_rest = bool(after_kill) and after_kill[-1] < 1e-9
        assert report["stale_holds"] >= 1 or stopped_at_rest, (report, after_kill[-3:])
        self.figures.stale_holds += report["stale_holds"]
        self.figures.rest_stops += int(report["stale_holds"] == 0 and stopped_at_rest)

    # --- after a restart ------------------------------------------------------------------------
    def verify(self, client: ServiceClient) -> None:
        """Everything completed or reported is there, identical; nothing is half-written."""
        demos = {d.id: d for d in client.demos().demos}
        assert not [d.id for d in demos.values() if d.state == pb.RECORDING], "still recording"
        for demo_id, truth in self.complete.items():
            assert demo_digest(self.db, demo_id) == truth, f"demo {demo_id} changed"
        interrupted = getattr(self, "interrupted_demo", None)
        if interrupted is not None:
            demo = demos[interrupted]
            assert demo.state == pb.INCOMPLETE and "interrupted" in demo.quality.note, demo
            self.interrupted_demo = None
        for (name, version), report in self.reported.items():
            skill = client.skill(name, version=version)
            assert list(skill.report.crf.per_demo) == list(report.crf.per_demo)
            assert skill.summary.n_keypoints == report.n_keypoints
        for summary in client.skills(all_versions=True).skills:
            skill = client.skill(summary.name, version=summary.version, trajectory=True)
            n = len(skill.trajectory.times)
            assert n > 1 and len(skill.trajectory.positions) == 3 * n, "half-written skill"
            wire = skill.trajectory.SerializeToString(deterministic=True)
            known = self.trajectories.setdefault((summary.name, summary.version), wire)
            assert known == wire, f"{summary.name} v{summary.version} changed"
