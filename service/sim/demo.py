"""The one-command demo: service, simulated tracker and robot as separate processes on loopback.

Order: write a config (free loopback ports, the data folder) → ``skillcell serve`` → wait until
the executor's control loop is ready → ``skillcell sim-robot`` → wait for its feedback to reach
the service → ``skillcell sim-tracker`` records the demonstrations → learn (the CR table) →
execute and follow the events to the end → keep the preview open → stop sim-robot (its JSON
report counts limit violations) and the service, by PID → summary.
"""

from __future__ import annotations

import contextlib
import json
import signal
import socket
import subprocess
import sys
import threading
import time
import webbrowser
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client import ClientError, ServiceClient
from skillcell.service.config import Config, ZenohSection
from skillcell.service.zenoh_config import client_config, free_port

EXECUTION_END = ("execution.finished", "execution.stopped", "execution.failed")


class DemoError(RuntimeError):
    """A step of the demo failed; the message says which and why."""


@dataclass
class DemoOptions:
    task: str = "painting"
    tracker_speed: float = 10.0  # demonstrations replayed this many times faster
    robot_speed: float = 1.0  # execution speed scale
    demos: int | None = None  # the task's count by default
    data_dir: Path = Path("skillcell-data")
    browser: bool = True
    preview_seconds: float = 30.0
    robot: str = "ur5"
    control_rate_hz: float = 500.0
    timeout_s: float = 900.0


@dataclass
class DemoSummary:
    task: str
    skill: str
    version: int = 0
    n_demos: int = 0
    crf_per_demo: list[float] = field(default_factory=list)
    hmm_per_demo: list[float] = field(default_factory=list)
    crf_mean: float = 0.0
    crf_std: float = 0.0
    hmm_mean: float | None = None
    n_keypoints: int = 0
    learn_seconds: float = 0.0
    planned_duration: float = 0.0
    executed_duration: float = 0.0
    outcome: str = ""
    outcome_reason: str = ""
    max_tracking_error_rad: float = 0.0
    missed_cycles: int = 0
    late_cycles: int = 0
    setpoints_received: int = 0
    limit_violations: int = -1
    sequence_gaps: int = -1
    control_scheduler: str = ""  # the control loop's, e.g. "SCHED_FIFO 40"
    preview_url: str = ""
    data_dir: str = ""
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.outcome == "finished" and self.limit_violations == 0 and self.sequence_gaps == 0


def write_config(options: DemoOptions, endpoint: str, preview_port: int) -> Path:
    data = options.data_dir.resolve()
    data.mkdir(parents=True, exist_ok=True)
    path = data / "demo.toml"
    preview = options.preview_seconds > 0
    path.write_text(
        "# Written by skillcell demo.\n"
        f'[service]\ndata_dir = "{data.as_posix()}"\n\n'
        f'[zenoh]\nlisten = ["{endpoint}"]\n\n'
        f'[learner]\ntask = "{options.task}"\n\n'
        f'[robot]\nname = "{options.robot}"\ncontrol_rate_hz = {options.control_rate_hz!r}\n'
        f"speed_scale = {options.robot_speed!r}\n\n"
        f"[preview]\nenabled = {'true' if preview else 'false'}\nport = {preview_port}\n"
    )
    return path


def stop_process(process: subprocess.Popen, timeout: float = 10.0) -> str:
    """SIGINT, wait, SIGKILL if needed; returns the captured stdout (when captured)."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
    try:
        out, _ = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        out, _ = process.communicate()
    return out or ""


class Processes:
    """Child processes started by the demo, stopped by PID (SIGINT, then SIGKILL)."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.children: dict[str, subprocess.Popen] = {}

    def start(self, name: str, *args: str, capture: bool = False) -> subprocess.Popen:
        log = (self.log_dir / f"{name}.log").open("w")
        process = subprocess.Popen(
            [sys.executable, "-m", "skillcell.service.cli", *args],
            stdout=subprocess.PIPE if capture else log,
            stderr=log,
            text=True,
        )
        self.children[name] = process
        return process

    def stop(self, name: str, timeout: float = 10.0) -> str:
        """SIGINT, wait, SIGKILL if needed; returns the captured stdout (when captured)."""
        process = self.children.pop(name, None)
        return "" if process is None else stop_process(process, timeout)

    def stop_all(self) -> None:
        for name in list(self.children)[::-1]:
            self.stop(name)

    def log_tail(self, name: str, lines: int = 15) -> str:
        path = self.log_dir / f"{name}.log"
        if not path.exists():
            return ""
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])


def wait_for(what: str, check: Callable[[], bool], timeout: float, alive=None) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if check():
            return
        if alive is not None and alive.poll() is not None:
            raise DemoError(f"{what}: the process exited with status {alive.returncode}")
        time.sleep(0.2)
    raise DemoError(f"{what}: not within {timeout:g} s")


def executor_details(client: ServiceClient) -> dict[str, str]:
    try:
        status = client.status()
    except ClientError:
        return {}
    for component in status.components:
        if component.name == "executor":
            return dict(component.details)
    return {}


def run_demo(options: DemoOptions, say: Callable[[str], None] = print) -> DemoSummary:
    """Run the whole demo; returns the summary (raises DemoError for a failed step)."""
    skill = options.task
    summary = DemoSummary(task=options.task, skill=skill)
    started = time.perf_counter()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config_path = write_config(options, endpoint, free_port())
    summary.data_dir = str(options.data_dir.resolve())
    processes = Processes(options.data_dir.resolve())
    common = ["--config", str(config_path)]
    try:
        service = processes.start("service", "serve", *common)
        conf = client_config(ZenohSection(listen=[endpoint]), timeout_s=10.0)
        wait_for("service start", lambda: _port_open(endpoint), 60, alive=service)
        with zenoh.open(conf) as session:
            client = ServiceClient(session, Config().keys, timeout_s=10.0)
            wait_for(
                "executor control loop",
                lambda: executor_details(client).get("control_process", "").startswith("pid"),
                60,
                alive=service,
            )
            executor = executor_details(client)
            summary.control_scheduler = executor.get("control_scheduler", "")
            say(
                f"service up on {endpoint} (data in {summary.data_dir}; control loop "
                f"{summary.control_scheduler or 'scheduler unknown'})"
            )
            # Announce the preview now, so the recording and the execution can be watched live.
            summary.preview_url = executor.get("preview", "")
            if summary.preview_url:
                say(f"preview (live): {summary.preview_url}")
                if options.browser:
                    with contextlib.suppress(Exception):
                        webbrowser.open(summary.preview_url)
            processes.start("sim-robot", "sim-robot", *common, "--json", capture=True)
            wait_for(
                "sim-robot feedback",
                lambda: (
                    executor_details(client).get("robot_feedback", "never").endswith("ago")
                    and not executor_details(client)["robot_feedback"].startswith("never")
                ),
                60,
                alive=service,
            )
            say("sim-robot connected")
            summary.seconds["startup"] = time.perf_counter() - started
            tracker_args = [
                "sim-tracker",
                *common,
                "--task",
                options.task,
                "--speed",
                str(options.tracker_speed),
            ]
            if options.demos:
                tracker_args += ["--demos", str(options.demos)]
            t0 = time.perf_counter()
            say(f"recording {options.task} demonstrations (tracker x{options.tracker_speed:g})...")
            tracker = processes.start("sim-tracker", *tracker_args)
            try:
                tracker.wait(timeout=options.timeout_s)
            except subprocess.TimeoutExpired as error:
                raise DemoError("sim-tracker did not finish") from error
            if tracker.returncode != 0:
                raise DemoError(
                    f"sim-tracker failed ({tracker.returncode}):\n"
                    + processes.log_tail("sim-tracker")
                )
            processes.children.pop("sim-tracker", None)
            summary.seconds["recording"] = time.perf_counter() - t0
            say("learning...")
            t0 = time.perf_counter()
            report = client.learn(skill, pb.LearnRequest(task=options.task))
            summary.seconds["learning"] = time.perf_counter() - t0
            _take_report(summary, report)
            say(format_cr_table(report))
            _execute(client, session, summary, options, say)
            summary.preview_url = executor_details(client).get("preview", summary.preview_url)
            if summary.preview_url and options.preview_seconds > 0:
                say(f"preview: {summary.preview_url} (open for {options.preview_seconds:g} s)")
                time.sleep(options.preview_seconds)
        robot_report = processes.stop("sim-robot")
        _take_robot_report(summary, robot_report)
    finally:
        processes.stop_all()
    summary.seconds["total"] = time.perf_counter() - started
    return summary


def _port_open(endpoint: str) -> bool:
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex((host, int(port))) == 0


def _take_report(summary: DemoSummary, report: pb.LearnReport) -> None:
    summary.version = report.version
    summary.n_demos = report.n_demos
    summary.n_keypoints = report.n_keypoints
    summary.crf_per_demo = list(report.crf.per_demo)
    summary.crf_mean, summary.crf_std = report.crf.mean, report.crf.std
    if report.HasField("hmm"):
        summary.hmm_per_demo = list(report.hmm.per_demo)
        summary.hmm_mean = report.hmm.mean
    summary.learn_seconds = report.seconds.get("total", report.elapsed)


def format_cr_table(report: pb.LearnReport) -> str:
    """Leave-one-out classification rate per demonstration, CRF beside the HMM baseline."""
    has_hmm = report.HasField("hmm") and len(report.hmm.per_demo) > 0
    lines = [
        f"classification rate (leave-one-out, features {report.features}):",
        f"  {'demo':>6}  {'CRF %':>7}" + (f"  {'HMM %':>7}" if has_hmm else ""),
    ]
    for i, demo_id in enumerate(report.used_demo_ids):
        row = f"  {demo_id:>6}  {100 * report.crf.per_demo[i]:7.2f}"
        if has_hmm:
            row += f"  {100 * report.hmm.per_demo[i]:7.2f}"
        lines.append(row)
    mean = f"  {'mean':>6}  {100 * report.crf.mean:7.2f}"
    if has_hmm:
        mean += f"  {100 * report.hmm.mean:7.2f}"
    lines.append(mean)
    std = f"  {'std':>6}  {100 * report.crf.std:7.2f}"
    if has_hmm:
        std += f"  {100 * report.hmm.std:7.2f}"
    lines.append(std)
    lines.append(f"  key points: {report.n_keypoints}, reference demo {report.reference_demo_id}")
    lines.extend(f"  excluded demo {e.demo_id}: {e.reason}" for e in report.excluded_demos)
    return "\n".join(lines)


def _execute(client, session, summary: DemoSummary, options: DemoOptions, say) -> None:
    ended: list[pb.Event] = []
    done = threading.Event()
    setpoints = [0]

    def on_event(sample: zenoh.Sample) -> None:
        event = pb.Event()
        event.ParseFromString(sample.payload.to_bytes())
        if event.kind in EXECUTION_END:
            ended.append(event)
            done.set()

    def on_setpoint(_sample: zenoh.Sample) -> None:
        setpoints[0] += 1

    events = session.declare_subscriber(client.keys.events, on_event)
    stream = session.declare_subscriber(client.keys.robot_setpoint, on_setpoint)
    try:
        request = pb.ExecuteRequest(skill=summary.skill, speed_scale=options.robot_speed)
        reply = client.query(
            client.keys.execute(summary.skill), pb.ExecuteReply, request, timeout_s=60.0
        )
        if not reply.accepted:
            raise DemoError(f"execution rejected: {reply.reason}")
        summary.planned_duration = reply.planned_duration
        say(f"executing: {reply.planned_duration:.1f} s planned")
        if not done.wait(timeout=reply.planned_duration * 3 + 30):
            raise DemoError("the execution did not end in time")
    finally:
        events.undeclare()
        stream.undeclare()
    event = ended[-1]
    details = dict(event.details)
    summary.outcome = details.get("outcome", event.kind.removeprefix("execution."))
    summary.outcome_reason = details.get("reason", "")
    summary.executed_duration = float(details.get("executed_duration", 0.0))
    summary.max_tracking_error_rad = float(details.get("max_tracking_error_rad", 0.0))
    summary.missed_cycles = int(details.get("missed_cycles", 0))
    summary.late_cycles = int(details.get("late_cycles", 0))
    summary.setpoints_received = setpoints[0]
    say(event.message)


def _take_robot_report(summary: DemoSummary, output: str) -> None:
    for line in reversed(output.strip().splitlines()):
        with contextlib.suppress(ValueError):
            report = json.loads(line)
            summary.limit_violations = int(report["violations"])
            summary.sequence_gaps = int(report["sequence_gaps"])
            return


def format_summary(summary: DemoSummary) -> str:
    hmm = f", HMM {100 * summary.hmm_mean:.2f} %" if summary.hmm_mean is not None else ""
    lines = [
        f"skill {summary.skill!r} v{summary.version} from {summary.n_demos} demonstrations",
        f"  CR (CRF, leave-one-out): {100 * summary.crf_mean:.2f} ± "
        f"{100 * summary.crf_std:.2f} %{hmm}",
        f"  key points: {summary.n_keypoints}",
        f"  planned duration: {summary.planned_duration:.2f} s, executed: "
        f"{summary.executed_duration:.2f} s ({summary.outcome}"
        + (f": {summary.outcome_reason}" if summary.outcome_reason else "")
        + ")",
        f"  max tracking error: {summary.max_tracking_error_rad:.5f} rad",
        f"  setpoints received: {summary.setpoints_received}, sequence gaps: "
        f"{summary.sequence_gaps}, missed cycles: {summary.missed_cycles} (control loop "
        f"{summary.control_scheduler or 'scheduler unknown'})",
        f"  limit violations: {summary.limit_violations}",
        f"  data: {summary.data_dir}"
        + (f", preview {summary.preview_url}" if summary.preview_url else ""),
        "  time: " + ", ".join(f"{k} {v:.1f} s" for k, v in summary.seconds.items()),
    ]
    return "\n".join(lines)


def summary_json(summary: DemoSummary) -> str:
    from dataclasses import asdict

    return json.dumps({**asdict(summary), "ok": summary.ok})
