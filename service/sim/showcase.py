"""The one-command demo: service, simulated tracker and robot as separate processes on loopback.

Order: write a config (free loopback ports, the data folder) → ``skillcell serve`` → wait until
the executor's control loop is ready → the robot driver (``skillcell sim-robot``, or ``skillcell
driver physics`` with ``--driver physics``) → wait for its feedback to reach
the service → choose the skill (:func:`choose_skill`) → ``skillcell sim-tracker`` records the
demonstrations → learn (the CR table) →
execute and follow the events to the end → keep the preview open → stop sim-robot (its JSON
report counts limit violations) and the service, by PID → summary.

The children run in process groups of their own, so a Ctrl-C in the terminal reaches the demo
only, and the demo ends them in order. SIGINT, SIGTERM and SIGHUP to the demo (see
:func:`stop_on_signals`) end the run the same way wherever it is: the tracker first, then the
service, whose executor brings a moving robot to rest with a jerk-limited stop while sim-robot
still follows, then sim-robot (its report says whether the stream ended at rest).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import webbrowser
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import zenoh

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ClientError, ServiceClient
from skillcell.service.drivers.process_log import switching_errors
from skillcell.service.node.config import Config, ZenohSection
from skillcell.service.node.zenoh_config import client_config, free_port

T = TypeVar("T")

EXECUTION_END = ("execution.finished", "execution.stopped", "execution.failed")


class ShowcaseError(RuntimeError):
    """A step of the demo failed; the message says which and why."""


class ShowcaseInterrupted(BaseException):
    """A signal asked the demo to end (a BaseException, like KeyboardInterrupt, so that no
    ``except Exception`` on the way takes it for a failed step)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.summary: ShowcaseSummary | None = None


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

# Python runs a signal handler in the main thread, between bytecodes. The kernel may deliver the
# signal to any thread (Zenoh's, the subscribers'), which does not wake a main thread blocked in
# a long wait or in a Zenoh query: so the main thread only ever waits in slices this long, and
# long client calls run in a helper thread (see :func:`interruptible`).
WAIT_SLICE_S = 0.2


@contextlib.contextmanager
def stop_on_signals() -> Iterator[None]:
    """SIGINT, SIGTERM and SIGHUP raise :class:`ShowcaseInterrupted` in the main thread, once.

    Further signals are ignored meanwhile, so that the ordered stop of the children (bounded:
    SIGINT, then SIGKILL after a timeout) is not cut short; the handlers are restored after.
    """

    def interrupt(signum: int, _frame: object) -> None:
        for other in STOP_SIGNALS:
            signal.signal(other, signal.SIG_IGN)
        raise ShowcaseInterrupted(signum)

    previous = {signum: signal.signal(signum, interrupt) for signum in STOP_SIGNALS}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@dataclass
class ShowcaseOptions:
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
    # Learn the skill again while it executes: the control loop beside a learning worker.
    learn_during_execution: bool = False
    # The spray gun's opening time: the executor publishes each switch this much ahead, and
    # sim-robot's simulated gun acts this long after a command arrives.
    process_lead_ms: float = 40.0
    # The robot driver kind the job runs on (DRIVERS): the sim stand-in, or MuJoCo's robot.
    driver: str = "sim"
    # The Foxglove live view on this loopback port (0: off, as in the service's default).
    foxglove_port: int = 0


# The control loop's goals in the demo (issue 15): no missed cycle with the machine otherwise
# idle, at most this share of the cycles missed while a learn request runs.
MISSED_GOAL_IDLE = 0
MISSED_GOAL_LEARNING = 0.0005


@dataclass
class ShowcaseSummary:
    task: str
    skill: str
    skill_note: str = ""  # why the skill is not named after the task (a repeated run)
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
    cycles: int = 0  # control cycles the execution ran
    max_lateness_ms: float = 0.0
    learned_during_execution: bool = False
    load_average: tuple[float, float, float] = (0.0, 0.0, 0.0)  # at the execution's end
    setpoints_received: int = 0
    # The process signal: the learned switches (on, mm along the path, spread across demos in
    # mm), the error along the path of each executed one (mm; None: not executed), the leads
    # measured at sim-robot (s).
    process_switches: list[tuple[bool, float, float]] = field(default_factory=list)
    switching_errors_mm: list[float | None] = field(default_factory=list)
    process_leads_s: list[float] = field(default_factory=list)
    # The same commands' leads on the executor's clock (s), and each one's arrival at sim-robot
    # relative to the setpoint of its own control cycle (bounds, s: 0 inside when the I/O
    # channel added no delay of its own).
    process_leads_executor_s: list[float] = field(default_factory=list)
    process_with_setpoint_bounds_s: list[tuple[float, float]] = field(default_factory=list)
    limit_violations: int = -1
    sequence_gaps: int = -1
    robot_stale_holds: int = -1  # the driver held for want of setpoints during motion
    driver: str = "sim"
    # From the driver's report: the largest lag of the measured joints behind their setpoint
    # (rad), the measured TCP's distance from the setpoints' path (mm: p50, p99, max), and
    # (physics) the physics steps whose torque was clipped at an effort limit.
    driver_tracking_error_rad: float = -1.0
    tcp_deviation_mm: dict[str, float] = field(default_factory=dict)
    torque_saturated_steps: int = -1
    control_scheduler: str = ""  # the control loop's, e.g. "SCHED_FIFO 40"
    preview_url: str = ""
    data_dir: str = ""
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def missed_fraction(self) -> float:
        return self.missed_cycles / self.cycles if self.cycles else 0.0

    @property
    def cycles_within_goal(self) -> bool:
        """Missed cycles within the goal of this run's situation (idle, or learning)."""
        if self.learned_during_execution:
            return self.missed_fraction <= MISSED_GOAL_LEARNING
        return self.missed_cycles <= MISSED_GOAL_IDLE

    @property
    def ok(self) -> bool:
        return self.outcome == "finished" and self.limit_violations == 0 and self.sequence_gaps == 0


def write_config(options: ShowcaseOptions, endpoint: str, preview_port: int) -> Path:
    data = options.data_dir.resolve()
    data.mkdir(parents=True, exist_ok=True)
    path = data / "demo.toml"
    preview = options.preview_seconds > 0
    path.write_text(
        "# Written by skillcell demo.\n"
        f'[service]\ndata_dir = "{data.as_posix()}"\n\n'
        f'[zenoh]\nlisten = ["{endpoint}"]\n\n'
        f'[learner]\ntask = "{options.task}"\n\n'
        f'[robot]\nname = "{options.robot}"\ndriver_id = "{options.driver}"\n'
        f"control_rate_hz = {options.control_rate_hz!r}\n"
        f"speed_scale = {options.robot_speed!r}\nprocess_lead_ms = {options.process_lead_ms!r}\n\n"
        f"[preview]\nenabled = {'true' if preview else 'false'}\nport = {preview_port}\n"
        + (
            f"\n[foxglove]\nenabled = true\nport = {options.foxglove_port}\n"
            if options.foxglove_port
            else ""
        )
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
    """Child processes started by the demo, stopped by PID (SIGINT, then SIGKILL).

    Each child leads a process group of its own (a terminal's Ctrl-C reaches the demo only);
    :meth:`stop_all` ends them in :data:`STOP_ORDER`.
    """

    # The tracker first; the service before the robot driver: the service's executor stops a
    # moving robot jerk-limited on shutdown, and sim-robot must still be there to follow.
    STOP_ORDER = ("sim-tracker", "service", "sim-robot", "driver-physics")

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
            process_group=0,
        )
        self.children[name] = process
        return process

    def stop(self, name: str, timeout: float = 10.0) -> str:
        """SIGINT, wait, SIGKILL if needed; returns the captured stdout (when captured)."""
        process = self.children.pop(name, None)
        return "" if process is None else stop_process(process, timeout)

    def stop_all(self) -> dict[str, str]:
        """Stop every child still running, in :data:`STOP_ORDER`; their captured output."""
        names = sorted(
            self.children,
            key=lambda n: self.STOP_ORDER.index(n) if n in self.STOP_ORDER else -1,
        )
        return {name: self.stop(name) for name in names}

    def log_tail(self, name: str, lines: int = 15) -> str:
        path = self.log_dir / f"{name}.log"
        if not path.exists():
            return ""
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])


def interruptible(call: Callable[[], T]) -> T:
    """``call()`` in a helper thread, the main thread joining it in slices (signals stay live).

    On :class:`ShowcaseInterrupted` the helper is left to finish on its own (a daemon thread whose
    Zenoh query ends with its timeout or its session).
    """
    result: list[T] = []
    failure: list[BaseException] = []

    def run() -> None:
        try:
            result.append(call())
        except BaseException as error:  # re-raised in the main thread
            failure.append(error)

    helper = threading.Thread(target=run, name="demo-call", daemon=True)
    helper.start()
    while helper.is_alive():
        helper.join(WAIT_SLICE_S)
    if failure:
        raise failure[0]
    return result[0]


def wait_event(event: threading.Event, timeout: float) -> bool:
    """``event.wait(timeout)`` in slices, so that a signal is handled at once."""
    deadline = time.monotonic() + timeout
    while not event.is_set():
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        event.wait(min(WAIT_SLICE_S, left))
    return True


def wait_for(what: str, check: Callable[[], bool], timeout: float, alive=None) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if check():
            return
        if alive is not None and alive.poll() is not None:
            raise ShowcaseError(f"{what}: the process exited with status {alive.returncode}")
        time.sleep(0.2)
    raise ShowcaseError(f"{what}: not within {timeout:g} s")


def executor_details(client: ServiceClient) -> dict[str, str]:
    try:
        status = client.status()
    except ClientError:
        return {}
    for component in status.components:
        if component.name == "executor":
            return dict(component.details)
    return {}


DRIVERS = ("sim", "physics")  # the kinds that run here (ur needs a robot or URSim)


def robot_process(driver: str) -> tuple[str, list[str]]:
    """The robot driver child's name and command for a kind (``sim``: ``skillcell sim-robot``)."""
    if driver == "sim":
        return "sim-robot", ["sim-robot"]
    return f"driver-{driver}", ["driver", driver]


def run_showcase(options: ShowcaseOptions, say: Callable[[str], None] = print) -> ShowcaseSummary:
    """Run the whole demo; returns the summary (raises ShowcaseError for a failed step).

    Set-up (:func:`_start_cell`: config, service, robot driver), the job (:func:`_run_job`:
    record, learn, execute, preview), the report (:func:`_take_robot_report` from the driver's
    JSON once it is stopped), apart.
    """
    summary = ShowcaseSummary(task=options.task, skill=options.task, driver=options.driver)
    started = time.perf_counter()
    processes = Processes(options.data_dir.resolve())
    robot_name, _ = robot_process(options.driver)
    try:
        endpoint, common = _start_service(options, processes, summary)
        conf = client_config(ZenohSection(listen=[endpoint]), timeout_s=10.0)
        with zenoh.open(conf) as session:
            client = ServiceClient(session, Config().keys, timeout_s=10.0)
            _start_cell(client, options, processes, common, summary, say)
            summary.seconds["startup"] = time.perf_counter() - started
            _run_job(client, session, options, processes, common, summary, say)
        _take_robot_report(summary, processes.stop(robot_name))
    except ShowcaseInterrupted as interrupted:
        say(
            f"interrupted by {interrupted}: stopping the tracker, the service (a moving robot "
            f"stops jerk-limited), then {robot_name}"
        )
        _take_robot_report(summary, processes.stop_all().get(robot_name, ""))
        summary.seconds["total"] = time.perf_counter() - started
        interrupted.summary = summary
        raise
    finally:
        processes.stop_all()
    summary.seconds["total"] = time.perf_counter() - started
    return summary


def _start_service(
    options: ShowcaseOptions, processes: Processes, summary: ShowcaseSummary
) -> tuple[str, list[str]]:
    """Config on free loopback ports, ``skillcell serve``, until its port answers."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config_path = write_config(options, endpoint, free_port())
    summary.data_dir = str(options.data_dir.resolve())
    service = processes.start("service", "serve", "--config", str(config_path))
    wait_for("service start", lambda: _port_open(endpoint), 60, alive=service)
    return endpoint, ["--config", str(config_path)]


def _start_cell(
    client: ServiceClient,
    options: ShowcaseOptions,
    processes: Processes,
    common: list[str],
    summary: ShowcaseSummary,
    say: Callable[[str], None],
) -> None:
    """Wait for the control loop, announce the preview, start the robot driver, until its
    feedback reaches the service; choose the skill."""
    service = processes.children["service"]
    wait_for(
        "executor control loop",
        lambda: executor_details(client).get("control_process", "").startswith("pid"),
        60,
        alive=service,
    )
    executor = executor_details(client)
    summary.control_scheduler = executor.get("control_scheduler", "")
    say(
        f"service up (data in {summary.data_dir}; control loop "
        f"{summary.control_scheduler or 'scheduler unknown'})"
    )
    # Announce the preview now, so the recording and the execution can be watched live.
    summary.preview_url = executor.get("preview", "")
    if summary.preview_url:
        say(f"preview (live): {summary.preview_url}")
        if options.browser:
            try:
                webbrowser.open(summary.preview_url)
            except webbrowser.Error as error:  # no browser here: the URL is printed
                say(f"no browser opened: {error}")
    if options.foxglove_port:
        say(f"Foxglove live view: ws://127.0.0.1:{options.foxglove_port} (docs/recording.md)")
    name, command = robot_process(options.driver)
    processes.start(
        name,
        *command,
        *common,
        "--json",
        "--process-response-ms",
        str(options.process_lead_ms),
        capture=True,
    )
    robot = processes.children[name]
    wait_for(
        f"{name} feedback",
        lambda: (
            executor_details(client).get("robot_feedback", "never").endswith("ago")
            and not executor_details(client)["robot_feedback"].startswith("never")
        ),
        120 if options.driver != "sim" else 60,
        alive=robot,
    )
    say(f"{name} connected")
    summary.skill, summary.skill_note = choose_skill(client, options.task)
    if summary.skill_note:
        say(summary.skill_note)


def _run_job(
    client: ServiceClient,
    session: zenoh.Session,
    options: ShowcaseOptions,
    processes: Processes,
    common: list[str],
    summary: ShowcaseSummary,
    say: Callable[[str], None],
) -> None:
    """Record the demonstrations, learn (the CR table), execute, keep the preview open."""
    tracker_args = [
        "sim-tracker",
        *common,
        "--task",
        options.task,
        "--speed",
        str(options.tracker_speed),
        "--skill",
        summary.skill,
    ]
    if options.demos:
        tracker_args += ["--demos", str(options.demos)]
    t0 = time.perf_counter()
    say(f"recording {options.task} demonstrations (tracker x{options.tracker_speed:g})...")
    tracker = processes.start("sim-tracker", *tracker_args)
    try:
        tracker.wait(timeout=options.timeout_s)
    except subprocess.TimeoutExpired as error:
        raise ShowcaseError("sim-tracker did not finish") from error
    if tracker.returncode != 0:
        raise ShowcaseError(
            f"sim-tracker failed ({tracker.returncode}):\n" + processes.log_tail("sim-tracker")
        )
    processes.children.pop("sim-tracker", None)
    summary.seconds["recording"] = time.perf_counter() - t0
    say("learning...")
    t0 = time.perf_counter()
    skill = summary.skill
    report = interruptible(lambda: client.learn(skill, pb.LearnRequest(task=options.task)))
    summary.seconds["learning"] = time.perf_counter() - t0
    _take_report(summary, report)
    say(format_cr_table(report))
    _execute(client, session, summary, options, say)
    summary.preview_url = executor_details(client).get("preview", summary.preview_url)
    if summary.preview_url and options.preview_seconds > 0:
        say(f"preview: {summary.preview_url} (open for {options.preview_seconds:g} s)")
        wait_event(threading.Event(), options.preview_seconds)


def choose_skill(client: ServiceClient, task: str) -> tuple[str, str]:
    """The skill this run records into and learns, and a note when it is not ``task``.

    The demo records the same seeded synthetic demonstrations every run. Recorded again into a
    skill that has them already, they would be learned from twice (exact copies inflate the
    leave-one-out CR): a data folder that already has demonstrations or a skill named ``task``
    gets a fresh skill ``<task>-2``, ``<task>-3``... and the figures stay those of one run.
    """
    used: dict[str, int] = {}
    for demo in client.demos().demos:
        used[demo.skill] = used.get(demo.skill, 0) + 1
    for skill in client.skills().skills:
        used.setdefault(skill.name, 0)
    if task not in used:
        return task, ""
    number = 2
    while f"{task}-{number}" in used:
        number += 1
    fresh = f"{task}-{number}"
    return fresh, (
        f"a fresh skill {fresh!r}: {task!r} in this data folder has {used[task]} demonstrations "
        "from an earlier run already, the same seeded ones this run records; learned together "
        "they would count copies"
    )


def _port_open(endpoint: str) -> bool:
    host, port = endpoint.removeprefix("tcp/").rsplit(":", 1)
    with socket.socket() as sock:
        sock.settimeout(0.2)
        return sock.connect_ex((host, int(port))) == 0


def _take_report(summary: ShowcaseSummary, report: pb.LearnReport) -> None:
    summary.version = report.version
    summary.n_demos = report.n_demos
    summary.n_keypoints = report.n_keypoints
    summary.crf_per_demo = list(report.crf.per_demo)
    summary.crf_mean, summary.crf_std = report.crf.mean, report.crf.std
    if report.HasField("hmm"):
        summary.hmm_per_demo = list(report.hmm.per_demo)
        summary.hmm_mean = report.hmm.mean
    summary.learn_seconds = report.seconds.get("total", report.elapsed)
    summary.process_switches = [(s.on, s.path_mm, s.spread_mm) for s in report.process_switches]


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


def _execute(client, session, summary: ShowcaseSummary, options: ShowcaseOptions, say) -> None:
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
        reply = interruptible(
            lambda: client.query(
                client.keys.execute(summary.skill), pb.ExecuteReply, request, timeout_s=60.0
            )
        )
        if not reply.accepted:
            raise ShowcaseError(f"execution rejected: {reply.reason}")
        summary.planned_duration = reply.planned_duration
        say(f"executing: {reply.planned_duration:.1f} s planned")
        if options.learn_during_execution:
            summary.learned_during_execution = True
            learner = threading.Thread(
                target=_learn_again, args=(client, summary.skill, options.task, say), daemon=True
            )
            learner.start()
        if not wait_event(done, reply.planned_duration * 3 + 30):
            raise ShowcaseError("the execution did not end in time")
        summary.load_average = os.getloadavg()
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
    summary.cycles = int(details.get("cycles", 0))
    summary.max_lateness_ms = float(details.get("max_lateness_ms", 0.0))
    summary.setpoints_received = setpoints[0]
    say(event.message)


def _learn_again(client: ServiceClient, skill: str, task: str, say) -> None:
    """A learn request beside the execution (a new version of the skill); its outcome is told."""
    try:
        report = client.learn(skill, pb.LearnRequest(task=task))
    except ClientError as error:
        say(f"learning during the execution failed: {error}")
        return
    say(f"learned {skill!r} v{report.version} during the execution")


def format_cycles(summary: ShowcaseSummary) -> str:
    """Late and missed control cycles against the goal of the run's situation."""
    if summary.learned_during_execution:
        goal = f"goal while learning <= {100 * MISSED_GOAL_LEARNING:.2f} %"
    else:
        goal = f"goal with the machine idle: {MISSED_GOAL_IDLE}"
    verdict = "within" if summary.cycles_within_goal else "NOT within"
    load = ", ".join(f"{v:.2f}" for v in summary.load_average)
    return (
        f"control cycles: {summary.cycles}, missed {summary.missed_cycles} "
        f"({100 * summary.missed_fraction:.3f} %), late {summary.late_cycles}, max lateness "
        f"{summary.max_lateness_ms:.2f} ms: {verdict} the {goal} (load average {load}; "
        "a loaded machine misses more)"
    )


def _take_robot_report(summary: ShowcaseSummary, output: str) -> None:
    for line in reversed(output.strip().splitlines()):
        with contextlib.suppress(ValueError):
            report = json.loads(line)
            summary.limit_violations = int(report["violations"])
            summary.sequence_gaps = int(report["sequence_gaps"])
            summary.robot_stale_holds = int(report["stale_holds"])
            summary.driver_tracking_error_rad = float(report.get("max_tracking_error", -1.0))
            summary.tcp_deviation_mm = report.get("tcp_deviation_mm") or {}
            summary.torque_saturated_steps = int(
                report.get("driver", {}).get("torque_saturated_steps", -1)
            )
            executed = report.get("process_switches", [])
            # Where the measured robot was when the tool acted (the sim's is its setpoints').
            at = "path_mm" if summary.driver == "sim" else "measured_path_mm"
            summary.switching_errors_mm = switching_errors(
                [(on, mm) for on, mm, _ in summary.process_switches], executed, at
            )
            measured = [e for e in executed if not e["reason"] and e["lead_measured_s"] is not None]
            summary.process_leads_s = [e["lead_measured_s"] for e in measured]
            summary.process_leads_executor_s = [e["lead_executor_s"] for e in measured]
            summary.process_with_setpoint_bounds_s = [
                tuple(e["with_setpoint_bounds_s"] or (float("nan"), float("nan"))) for e in measured
            ]
            return


def format_summary(summary: ShowcaseSummary) -> str:
    hmm = f", HMM {100 * summary.hmm_mean:.2f} %" if summary.hmm_mean is not None else ""
    lines = [
        f"skill {summary.skill!r} v{summary.version} from {summary.n_demos} demonstrations"
        + (f" ({summary.skill_note})" if summary.skill_note else ""),
        f"  CR (CRF, leave-one-out): {100 * summary.crf_mean:.2f} ± "
        f"{100 * summary.crf_std:.2f} %{hmm}",
        f"  key points: {summary.n_keypoints}",
        f"  planned duration: {summary.planned_duration:.2f} s, executed: "
        f"{summary.executed_duration:.2f} s ({summary.outcome}"
        + (f": {summary.outcome_reason}" if summary.outcome_reason else "")
        + ")",
        f"  max tracking error: {summary.max_tracking_error_rad:.5f} rad",
        *format_driver(summary),
        f"  setpoints received: {summary.setpoints_received}, sequence gaps: "
        f"{summary.sequence_gaps} (control loop "
        f"{summary.control_scheduler or 'scheduler unknown'})",
        "  " + format_cycles(summary),
        f"  limit violations: {summary.limit_violations}",
        *format_switching(summary),
        f"  data: {summary.data_dir}"
        + (f", preview {summary.preview_url}" if summary.preview_url else ""),
        "  time: " + ", ".join(f"{k} {v:.1f} s" for k, v in summary.seconds.items()),
    ]
    return "\n".join(lines)


def format_driver(summary: ShowcaseSummary) -> list[str]:
    """The robot driver's own figures: its kind, tracking and the TCP off the setpoints' path."""
    lines = [f"  robot driver: {summary.driver}"]
    if summary.driver_tracking_error_rad >= 0:
        lines[0] += (
            f", joints behind their setpoint at most {summary.driver_tracking_error_rad:.5f} rad"
        )
    deviation = summary.tcp_deviation_mm
    if deviation:
        lines.append(
            f"  TCP off the setpoints' path: p50 {deviation['p50']:.3f} mm, p99 "
            f"{deviation['p99']:.3f} mm, max {deviation['max']:.3f} mm"
        )
    if summary.torque_saturated_steps >= 0:
        lines.append(f"  torque-saturated physics steps: {summary.torque_saturated_steps}")
    return lines


def format_switching(summary: ShowcaseSummary) -> list[str]:
    """The process signal's lines of the summary (none without one)."""
    if not summary.process_switches:
        return []
    errors = [e for e in summary.switching_errors_mm if e is not None]
    missing = len(summary.switching_errors_mm) - len(errors)
    spread = max(s for _, _, s in summary.process_switches)
    lines = [
        f"  process signal: {len(summary.process_switches)} switches learned (spread across "
        f"demos up to {spread:.1f} mm along the path)"
    ]
    if errors:
        worst = max(errors, key=abs)
        mean = sum(abs(e) for e in errors) / len(errors)
        lines.append(
            f"  switching error along the path: mean |e| {mean:.2f} mm, worst {worst:+.2f} mm "
            f"over {len(errors)} executed switches"
            + (f", {missing} not executed" if missing else "")
        )
        lines.append(
            "    per switch (mm): "
            + " ".join(f"{e:+.1f}" if e is not None else "--" for e in summary.switching_errors_mm)
        )
    elif summary.switching_errors_mm:
        lines.append("  switching error: no switch was executed")
    if summary.process_leads_s:
        lines.append(
            f"  lead at the driver: {1e3 * min(summary.process_leads_s):.1f}–"
            f"{1e3 * max(summary.process_leads_s):.1f} ms"
        )
    return lines


def summary_json(summary: ShowcaseSummary) -> str:
    from dataclasses import asdict

    return json.dumps(
        {
            **asdict(summary),
            "ok": summary.ok,
            "missed_fraction": summary.missed_fraction,
            "cycles_within_goal": summary.cycles_within_goal,
        }
    )
