"""Setpoint stream quality: rate, period jitter, late/missed cycles, sequence gaps.

Measured from a separate subscriber process over real Zenoh on loopback, at 500 Hz and 1 kHz:

- ``bare``: a pacing loop (service.control_loop.PacedLoop) that publishes a JointSetpoint of the
  same size with no other work, in its own process, peer to peer: the machine's own floor;
- ``bare via service``: the same loop as a Zenoh client of a running ``skillcell serve``, which
  routes every sample, as it routes the control process's setpoints (a second floor);
- ``bare+learn``: that, while learn requests run in the service (informative: how the machine
  itself fares under the load; not a floor of the goal);
- ``execute``: a skill executing through the real service (service + sim-robot processes), the
  setpoints coming from the executor's control-loop process;
- ``execute+learn``: the same while learn requests run in the service on the same machine.

Also the per-cycle cost of the ruckig update and of IK.

The bare loop gets the control process's set-up (GC frozen after start-up, collected between
cycles), so the ratio compares work, not privileges: with ``--realtime-priority N`` (default
40, as the cell's ``[robot] realtime_priority``; 0: normal scheduling) the bare loop, the
subscriber, the control process, the service's Zenoh threads and sim-robot all run SCHED_FIFO N
where allowed. The subscriber ends when told (stdin), not after an
idle second: a stall of the stream used to end it early (827 of ~5000 setpoints received once).

Goals (from issue 6): zero sequence gaps; at 1 kHz, p99 |jitter| within 1.25x the bare loop's,
late cycles at most the bare loop's + 0.1 % of cycles. Only ratios against the bare loop
measured in the same run are fair on a noisy machine.

With ``--repeat N`` every scenario runs N times, interleaved, and the goals are judged on the
medians (the floor of this machine moves by 2-3x from run to run).

Run: ``.venv/bin/python benchmarks/setpoints.py [--seconds 8] [--repeat 3] [--json] [--smoke]``
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from skillcell.service.node.zenoh_config import free_port  # noqa: E402

KEY = "skillcell/bench/robot/setpoint"
JOINTS = ("j1", "j2", "j3", "j4", "j5", "j6")


def loopback_config(*, listen: str | None = None, connect: str | None = None, mode: str = "peer"):
    import zenoh

    conf = {
        "mode": mode,
        "scouting": {"multicast": {"enabled": False}},
        "listen": {"endpoints": [listen] if listen else []},
        "connect": {"endpoints": [connect] if connect else []},
    }
    return zenoh.Config.from_json5(json.dumps(conf))


def realtime_priority() -> int:
    """``--realtime-priority``, handed to the child processes in the environment."""
    return int(os.environ.get("SETPOINTS_REALTIME_PRIORITY", "0"))


# ------------------------------------------------------------------------------- subscriber


def run_subscriber(
    listen: str | None,
    key: str,
    out: Path,
    timeout_s: float,
    connect: str | None = None,
) -> int:
    """Record (arrival time, sequence) of every setpoint until stdin says stop (or closes)."""
    import threading

    import zenoh

    from skillcell.proto import skillcell_pb2 as pb
    from skillcell.service.runtime.scheduling import enter_realtime

    enter_realtime(realtime_priority())  # before the session: its threads inherit it

    arrivals: list[float] = []
    sequences: list[int] = []
    clock = time.perf_counter
    message = pb.JointSetpoint()

    def on_sample(sample: zenoh.Sample) -> None:
        now = clock()
        message.ParseFromString(sample.payload.to_bytes())
        arrivals.append(now)
        sequences.append(message.sequence)

    told = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.readline(), told.set()), daemon=True).start()
    with zenoh.open(loopback_config(listen=listen, connect=connect)) as session:
        subscriber = session.declare_subscriber(key, on_sample)
        print("ready", flush=True)
        told.wait(timeout_s)
        subscriber.undeclare()
    np.savez(out, arrivals=np.asarray(arrivals), sequences=np.asarray(sequences, dtype=np.int64))
    return 0


def stream_figures(arrivals: np.ndarray, sequences: np.ndarray, rate_hz: float) -> dict:
    """Rate, jitter and gaps of one received stream (arrival times on the monotonic clock)."""
    period = 1.0 / rate_hz
    if arrivals.size < 3:
        return {"received": int(arrivals.size)}
    intervals = np.diff(arrivals)
    jitter = np.abs(intervals - period)
    steps = np.diff(sequences)
    return {
        "received": int(arrivals.size),
        "rate_hz": float((arrivals.size - 1) / (arrivals[-1] - arrivals[0])),
        "jitter_p50_ms": float(np.percentile(jitter, 50) * 1e3),
        "jitter_p99_ms": float(np.percentile(jitter, 99) * 1e3),
        "jitter_max_ms": float(jitter.max() * 1e3),
        "late_intervals": int(np.count_nonzero(intervals > 1.5 * period)),
        "sequence_gaps": int(np.count_nonzero(steps != 1)),
        "sequence_lost": int(np.sum(np.clip(steps - 1, 0, None))),
    }


# ------------------------------------------------------------------------------- bare loop


def run_bare_publisher(
    connect: str, key: str, rate_hz: float, seconds: float, mode: str = "peer"
) -> int:
    """Publish a JointSetpoint every period from a PacedLoop, with no other work.

    ``mode`` "peer": straight to the subscriber; "client": a Zenoh client of a running service,
    which routes every sample, as the control process's setpoints are routed.
    """
    import gc

    import zenoh

    from skillcell.proto import skillcell_pb2 as pb
    from skillcell.service.runtime.paced_loop import PacedLoop
    from skillcell.service.runtime.scheduling import enter_realtime

    enter_realtime(realtime_priority())  # as the control process does
    with zenoh.open(loopback_config(connect=connect, mode=mode)) as session:
        publisher = session.declare_publisher(
            key,
            encoding="application/protobuf;skillcell.v1.JointSetpoint",
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
        )
        waited = time.monotonic()
        while not publisher.matching_status and time.monotonic() - waited < 10:
            time.sleep(0.01)
        message = pb.JointSetpoint(joint_names=JOINTS)
        message.q.extend([0.0] * len(JOINTS))
        message.qd.extend([0.0] * len(JOINTS))
        message.qdd.extend([0.0] * len(JOINTS))
        n_cycles = round(seconds * rate_hz)
        loop = PacedLoop(rate_hz, collect_every=max(1, round(0.02 * rate_hz)))
        period = loop.period_s
        gc.freeze()

        def cycle(index: int) -> bool:
            message.sequence = index
            message.time = index * period
            publisher.put(message.SerializeToString())
            return True

        stats = loop.run(cycle, max_cycles=n_cycles)
        publisher.undeclare()
    print(json.dumps(stats.as_dict()), flush=True)
    return 0


def start_subscriber(
    listen: str | None,
    out: Path,
    timeout_s: float,
    connect: str | None = None,
    key: str = KEY,
) -> subprocess.Popen:
    """The subscriber process; returns once its subscription is declared."""
    where = ["--listen", listen] if listen else ["--connect", str(connect)]
    command = [sys.executable, __file__, "--role", "subscriber", *where, "--key", key]
    command += ["--out", str(out), "--timeout", str(timeout_s)]
    process = subprocess.Popen(
        command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT
    )
    line = process.stdout.readline().strip() if process.stdout else ""
    if line != "ready":
        process.kill()
        raise RuntimeError(f"subscriber did not start (said {line!r})")
    return process


def stop_subscriber(process: subprocess.Popen, linger_s: float = 0.5) -> None:
    """Tell the subscriber the stream is over (after the last samples had time to arrive)."""
    time.sleep(linger_s)
    with contextlib.suppress(OSError, ValueError):
        process.stdin.write("stop\n")
        process.stdin.flush()
    process.wait(timeout=30)


def run_bare(rate_hz: float, seconds: float, connect: str, mode: str) -> dict:
    """The bare publisher process, to its end; its PacedLoop's statistics."""
    command = [sys.executable, __file__, "--role", "bare", "--connect", connect]
    command += ["--rate", str(rate_hz), "--seconds", str(seconds), "--mode", mode]
    done = subprocess.run(
        command, capture_output=True, text=True, cwd=ROOT, timeout=seconds + 30, check=True
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def measure_bare(rate_hz: float, seconds: float, workdir: Path) -> dict:
    """Publisher and subscriber connected directly (peer to peer): the machine's floor."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = workdir / f"bare-{int(rate_hz)}.npz"
    subscriber = start_subscriber(endpoint, out, timeout_s=seconds + 30)
    return bare_into(subscriber, out, rate_hz, seconds, endpoint, "peer")


def bare_into(
    subscriber: subprocess.Popen,
    out: Path,
    rate_hz: float,
    seconds: float,
    endpoint: str,
    mode: str,
) -> dict:
    """Run the bare loop to its end into a started subscriber; the figures it received."""
    try:
        loop_stats = run_bare(rate_hz, seconds, endpoint, mode)
        stop_subscriber(subscriber)
    finally:
        if subscriber.poll() is None:
            subscriber.kill()
    return received_figures(out, rate_hz, loop_stats)


def received_figures(out: Path, rate_hz: float, loop_stats: dict) -> dict:
    data = np.load(out)
    figures = stream_figures(data["arrivals"], data["sequences"], rate_hz)
    figures.update({f"loop_{k}": v for k, v in loop_stats.items()})
    return figures


# ------------------------------------------------------------------------------- execution


def store_benchmark_skill(path: Path, seconds: float) -> None:
    """A noise-free painting segment of about ``seconds`` (played at speed 1)."""
    from skillcell.learning.skill import FeatureSetScore, GeneralizedTrajectory, LearnReport, Skill
    from skillcell.learning.synthetic import generate
    from skillcell.service.storage.store import Store

    intended = generate("painting", n_demos=1).intended
    n = min(intended.n_steps, int(seconds * 100) + 1)
    times = intended.times[:n] - intended.times[0]
    positions = intended.positions[:n]
    trajectory = GeneralizedTrajectory.from_path(times, positions)
    report = LearnReport("pos,vel", 1, 2, 1, FeatureSetScore((1.0,)), None, 0, ((0.0,),))
    store = Store(path)
    store.store_skill("bench", Skill(trajectory, report), demo_ids=[], task="painting")
    store.close()


def store_learning_demos(path: Path, skill: str = "learnload", n_demos: int = 8) -> None:
    """Complete painting demonstrations in the store, for the learn requests of the load."""
    from skillcell.learning.synthetic import generate
    from skillcell.service.storage.store import SampleBatch, Store

    store = Store(path)
    try:
        for k, demo in enumerate(generate("painting", n_demos=n_demos).demos):
            demo_id = store.create_demo(skill, f"wand{k}")
            rows = [
                (demo_id, i, float(t), *map(float, p), None, None, None, None, None)
                for i, (t, p) in enumerate(zip(demo.times, demo.positions, strict=True))
            ]
            store.write_batch(SampleBatch(rows=rows))
            duration = float(demo.times[-1] - demo.times[0])
            store.finish_demo(demo_id, "complete", len(rows), duration, {})
    finally:
        store.close()


LEARN_SKILL = "learnload"


@contextlib.contextmanager
def running_service(tag: str, rate_hz: float, seconds: float, workdir: Path, sim_robot: bool):
    """``skillcell serve`` (+ ``sim-robot``) as separate processes; yields (endpoint, keys,
    session, client) once the executor is ready (and has robot feedback)."""
    import zenoh

    from skillcell.service.client.session import ClientError, ServiceClient
    from skillcell.service.node.config import load

    data = workdir / tag
    data.mkdir()
    store_benchmark_skill(data / "skillcell.sqlite", seconds)
    store_learning_demos(data / "skillcell.sqlite", LEARN_SKILL)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = data / "cell.toml"
    config.write_text(
        f'[service]\ndata_dir = "{data.as_posix()}"\n[zenoh]\nlisten = ["{endpoint}"]\n'
        f"[robot]\ncontrol_rate_hz = {rate_hz!r}\nspeed_scale = 1.0\n"
        f"realtime_priority = {realtime_priority()}\n[preview]\nenabled = false\n"
    )
    keys = load(config).keys
    cli = [sys.executable, "-m", "skillcell.service.cli"]
    log = (data / "processes.log").open("w")
    children = [
        subprocess.Popen([*cli, "serve", "--config", str(config), "--quiet"], stderr=log, cwd=ROOT),
    ]
    try:
        time.sleep(1.0)
        if sim_robot:
            children.append(
                subprocess.Popen(
                    [*cli, "sim-robot", "--config", str(config)], stderr=log, stdout=log, cwd=ROOT
                )
            )
        with zenoh.open(loopback_config(connect=endpoint)) as session:
            client = ServiceClient(session, keys, timeout_s=10.0)
            deadline = time.monotonic() + 60
            while True:
                try:
                    status = client.status()
                    details = next(
                        dict(c.details) for c in status.components if c.name == "executor"
                    )
                    if details["control_process"].startswith("pid") and (
                        not sim_robot or details["robot_feedback"] != "never"
                    ):
                        break
                except (ClientError, StopIteration):
                    pass
                if time.monotonic() > deadline:
                    raise RuntimeError("service not ready")
                time.sleep(0.3)
            yield endpoint, keys, session, client
    finally:
        for child in reversed(children):
            if child.poll() is None:
                child.send_signal(signal.SIGINT)
        for child in reversed(children):
            try:
                child.wait(timeout=10)
            except subprocess.TimeoutExpired:
                child.kill()
        log.close()


def measure_bare_via_service(
    rate_hz: float, seconds: float, workdir: Path, learn_load: bool = False
) -> dict:
    """The bare loop as a Zenoh client of a running service: the setpoints' own route.

    With ``learn_load``, while learn requests run as in :func:`measure_execute`: the floor of
    the machine under that load (the same pacing and publishing, no control work).
    """
    tag = f"via-{int(rate_hz)}-{int(learn_load)}"
    service = running_service(tag, rate_hz, seconds, workdir, sim_robot=False)
    with service as (endpoint, _keys, _session, client), contextlib.ExitStack() as stack:
        if learn_load:
            stack.enter_context(LearnLoad(client))
            time.sleep(LEARN_SETTLE_S)
        out = workdir / f"{tag}.npz"
        subscriber = start_subscriber(None, out, timeout_s=seconds + 60, connect=endpoint)
        return bare_into(subscriber, out, rate_hz, seconds, endpoint, "client")


LEARN_SETTLE_S = 3.0  # a learn request's worker is past its start-up, in the CRF training


class LearnLoad:
    """Learn requests to the service, one after the other, until stopped (a thread)."""

    def __init__(self, client) -> None:
        import threading

        self.client = client
        self.finished = 0
        self.errors: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.client.learn(LEARN_SKILL, timeout_s=600.0)
                self.finished += 1
            except Exception as error:  # ClientError, or the session closing at the end
                if not self._stop.is_set():
                    self.errors.append(f"{type(error).__name__}: {error}")
                return

    def __enter__(self) -> LearnLoad:
        self._thread.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self._stop.set()  # the running request finishes (or the service's shutdown ends it)


def measure_execute(rate_hz: float, seconds: float, workdir: Path, learn_load: bool) -> dict:
    """Execute a skill through the real service + sim-robot; subscribe from another process.

    With ``learn_load``, learn requests (the service's niced, SCHED_IDLE worker, learning 8
    painting demos) run back to back from before the execution starts until it ends.
    """
    import zenoh

    from skillcell.proto import skillcell_pb2 as pb

    tag = f"exec-{int(rate_hz)}-{int(learn_load)}"
    service = running_service(tag, rate_hz, seconds, workdir, sim_robot=True)
    with service as (endpoint, keys, session, client), contextlib.ExitStack() as stack:
        load = stack.enter_context(LearnLoad(client)) if learn_load else None
        if load is not None:
            time.sleep(LEARN_SETTLE_S)
        out = workdir / f"{tag}.npz"
        subscriber = start_subscriber(
            None, out, timeout_s=seconds * 4 + 60, connect=endpoint, key=keys.robot_setpoint
        )
        time.sleep(0.5)  # the subscription reaches the service before the first setpoint
        ended: list[pb.Event] = []

        def on_event(sample: zenoh.Sample) -> None:
            event = pb.Event()
            event.ParseFromString(sample.payload.to_bytes())
            if event.kind in ("execution.finished", "execution.stopped", "execution.failed"):
                ended.append(event)

        session.declare_subscriber(keys.events, on_event)
        reply = client.query(
            keys.execute("bench"),
            pb.ExecuteReply,
            pb.ExecuteRequest(skill="bench", speed_scale=1.0),
            timeout_s=60.0,
        )
        if not reply.accepted:
            raise RuntimeError(f"execute rejected: {reply.reason}")
        deadline = time.monotonic() + reply.planned_duration * 3 + 30
        while not ended and time.monotonic() < deadline:
            time.sleep(0.1)
        stop_subscriber(subscriber)
        if load is not None and load.errors:
            raise RuntimeError(f"learn request failed: {load.errors[0]}")
    stream = np.load(out)
    figures = stream_figures(stream["arrivals"], stream["sequences"], rate_hz)
    if ended:
        details = dict(ended[-1].details)
        figures["outcome"] = details.get("outcome", "")
        figures["reason"] = details.get("reason", "")
        for name in (
            "late_cycles",
            "missed_cycles",
            "max_lateness_ms",
            "mean_work_ms",
            "max_work_ms",
            "cycles",
        ):
            if name in details:
                figures[f"loop_{name}"] = float(details[name])
    return figures


def per_cycle_costs() -> dict[str, float]:
    """The ruckig stream's update and the IK per waypoint, microseconds."""
    from skillcell.learning.skill import GeneralizedTrajectory
    from skillcell.learning.synthetic import generate
    from skillcell.robot.model import RobotModel
    from skillcell.robot.otg import warm_up
    from skillcell.robot.plan import plan_motion

    intended = generate("painting", n_demos=1).intended
    trajectory = GeneralizedTrajectory.from_path(
        intended.times - intended.times[0], intended.positions
    )
    robot = RobotModel.load("ur5")
    began = time.perf_counter()
    plan = plan_motion(trajectory, robot, rate_hz=1000.0)
    planning = time.perf_counter() - began
    warm_up()  # as the control process does at start-up
    stream = plan.stream()
    clock = time.perf_counter_ns
    costs = []
    while len(costs) < 20000:
        began = clock()
        done = stream.update().done
        costs.append(clock() - began)
        if done:
            break
    update = np.asarray(costs) * 1e-3
    waypoints = int(plan.joint_path.q.shape[0])
    return {
        "ruckig stream update per cycle, mean (us)": float(update.mean()),
        "ruckig stream update per cycle, p99 (us)": float(np.percentile(update, 99)),
        "ruckig stream update per cycle, max (us)": float(update.max()),
        f"plan_motion for {waypoints} waypoints (ms)": planning * 1e3,
        "plan_motion per waypoint (us)": planning / waypoints * 1e6,
    }


FLOORS = ("bare", "bare via service")  # no load: the goal's floors (bare+learn is informative)


def median_rows(rows: list[dict]) -> list[dict]:
    """One row per (scenario, rate): the median of each figure over the repeated runs."""
    groups: dict[tuple[str, float], list[dict]] = {}
    for row in rows:
        groups.setdefault((row["scenario"], row["rate"]), []).append(row)
    medians = []
    for (scenario, rate), group in groups.items():
        merged: dict = {"scenario": scenario, "rate": rate, "runs": len(group)}
        for name in group[0].keys() - merged.keys():
            values = [r[name] for r in group if isinstance(r.get(name), (int, float))]
            numeric = len(values) == len(group)  # else text (an outcome): the last run's
            merged[name] = float(np.median(values)) if numeric else group[-1].get(name)
        spread = [r["jitter_p99_ms"] for r in group if "jitter_p99_ms" in r]
        if spread:
            merged["jitter_p99_range_ms"] = (min(spread), max(spread))
        medians.append(merged)
    return medians


def goal_verdicts(rows: list[dict]) -> list[str]:
    """The issue's goals at 1 kHz, against the unloaded bare loops of the same run.

    Late cycles are compared as rates (the runs differ in length): allowed = the floor's late
    fraction + 0.1 %, times the row's cycles.
    """
    lines = []
    floors = [r for r in rows if r["scenario"] in FLOORS and r["rate"] == 1000.0]
    for row in rows:
        if row["scenario"].startswith("bare") or row["rate"] != 1000.0:
            continue
        if "jitter_p99_ms" not in row:
            continue
        cycles = row.get("loop_cycles", row.get("received", 0))
        late = row.get("loop_late_cycles", float("nan"))
        for floor in floors:
            if "jitter_p99_ms" not in floor:
                continue
            ratio = row["jitter_p99_ms"] / floor["jitter_p99_ms"]
            floor_late = floor.get("loop_late_cycles", 0) / max(1, floor.get("loop_cycles", 1))
            allowed = (floor_late + 0.001) * cycles
            met = ratio <= 1.25 and late <= allowed and row["sequence_gaps"] == 0
            lines.append(
                f"{row['scenario']} @1 kHz vs {floor['scenario']}: p99 jitter {ratio:.2f}x "
                f"(goal <= 1.25), late {late:.0f} vs allowed {allowed:.1f}, sequence gaps "
                f"{row['sequence_gaps']}: {'met' if met else 'NOT met'}"
            )
    return lines


# ------------------------------------------------------------------------------- report


def print_table(rows: list[dict]) -> None:
    columns = [
        ("scenario", "{}"),
        ("rate", "{:.0f}"),
        ("rate_hz", "{:.1f}"),
        ("jitter_p50_ms", "{:.3f}"),
        ("jitter_p99_ms", "{:.3f}"),
        ("jitter_max_ms", "{:.2f}"),
        ("loop_late_cycles", "{}"),
        ("loop_missed_cycles", "{}"),
        ("late_intervals", "{}"),
        ("sequence_gaps", "{}"),
        ("received", "{}"),
    ]
    print("  ".join(f"{name:>14}" for name, _ in columns))
    for row in rows:
        cells = []
        for name, fmt in columns:
            value = row.get(name)
            cells.append(f"{'-' if value is None else fmt.format(value):>14}")
        print("  ".join(cells))


SCENARIOS = {
    "bare": measure_bare,
    "bare via service": measure_bare_via_service,
    "bare+learn": lambda rate, seconds, workdir: measure_bare_via_service(
        rate, seconds, workdir, True
    ),
    "execute": lambda rate, seconds, workdir: measure_execute(rate, seconds, workdir, False),
    "execute+learn": lambda rate, seconds, workdir: measure_execute(rate, seconds, workdir, True),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--role", choices=["main", "subscriber", "bare"], default="main")
    parser.add_argument("--listen")
    parser.add_argument("--connect")
    parser.add_argument("--out")
    parser.add_argument("--key", default=KEY)
    parser.add_argument(
        "--scenarios",
        default=",".join(SCENARIOS),
        help=f"comma-separated, of {', '.join(SCENARIOS)} (default: all)",
    )
    parser.add_argument("--no-costs", action="store_true", help="skip the per-cycle costs")
    parser.add_argument("--mode", choices=["peer", "client"], default="peer")
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--timeout", type=float, default=60.0)
    parser.add_argument("--rates", default="500,1000")
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--realtime-priority",
        type=int,
        default=40,
        help="SCHED_FIFO priority of the loops, the service's Zenoh threads, the subscriber "
        "and sim-robot, as [robot] realtime_priority (default 40; 0: normal scheduling)",
    )
    parser.add_argument(
        "--repeat", type=int, default=1, help="runs of every scenario; goals use the medians"
    )
    parser.add_argument(
        "--smoke", action="store_true", help="a tiny run: bare and execute, 1 s at 500 Hz"
    )
    args = parser.parse_args(argv)
    if args.smoke:  # does the script still work (CI), not its figures
        args.seconds, args.rates, args.repeat, args.scenarios = 1.0, "500", 1, "bare,execute"
    if args.role == "subscriber":
        return run_subscriber(
            args.listen,
            args.key,
            Path(args.out),
            timeout_s=args.timeout,
            connect=args.connect,
        )
    if args.role == "bare":
        return run_bare_publisher(args.connect, KEY, args.rate, args.seconds, args.mode)

    import tempfile

    os.environ["SETPOINTS_REALTIME_PRIORITY"] = str(args.realtime_priority)

    rows: list[dict] = []
    costs: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="skillcell-bench-") as tmp:
        workdir = Path(tmp)
        scenarios = [name.strip() for name in args.scenarios.split(",") if name.strip()]
        unknown = sorted(set(scenarios) - set(SCENARIOS))
        if unknown:
            parser.error(f"unknown scenario(s) {', '.join(unknown)}")
        for rate in (float(r) for r in args.rates.split(",")):
            for run in range(args.repeat):  # interleaved: slow drifts of the machine hit all
                for name in SCENARIOS:  # bare floors first, in the order
                    if name in scenarios:
                        row = {"scenario": name, "rate": rate, "run": run}
                        rundir = workdir / f"run{run}"
                        rundir.mkdir(exist_ok=True)
                        row.update(SCENARIOS[name](rate, args.seconds, rundir))
                        rows.append(row)
        if not args.no_costs:
            costs = per_cycle_costs()
    medians = median_rows(rows)
    verdicts = goal_verdicts(medians)
    if args.json:
        report = {"rows": rows, "medians": medians, "costs": costs, "goals": verdicts}
        print(json.dumps({**report, "cpu_count": os.cpu_count()}, indent=2))
    else:
        print_table(rows)
        if args.repeat > 1:
            print(f"medians over {args.repeat} runs:")
            print_table(medians)
        for name, value in costs.items():
            print(f"{name}: {value:.2f}")
        for line in verdicts:
            print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
