"""Setpoint stream quality: rate, period jitter, late/missed cycles, sequence gaps.

Measured from a separate subscriber process over real Zenoh on loopback, at 500 Hz and 1 kHz:

- ``bare``: a pacing loop (service.control_loop.PacedLoop) that publishes a JointSetpoint of the
  same size with no other work, in its own process: the machine's own floor;
- ``execute``: a skill executing through the real service (service + sim-robot processes), the
  setpoints coming from the executor's control-loop process;
- ``execute+learn``: the same while a learn request runs on the same machine.

Also the per-cycle cost of the ruckig update and of IK. Goals (from issue 6): zero sequence gaps;
at 1 kHz, p99 |jitter| within 1.25x the bare loop's, late cycles at most the bare loop's + 0.1 %
of cycles. Only ratios against the bare loop measured in the same run are fair on a noisy machine.

Run: ``/work/venv/bin/python benchmarks/setpoints.py [--seconds 8] [--json]``
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

KEY = "skillcell/bench/robot/setpoint"
JOINTS = ("j1", "j2", "j3", "j4", "j5", "j6")


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def loopback_config(*, listen: str | None = None, connect: str | None = None):
    import zenoh

    conf = {
        "mode": "peer",
        "scouting": {"multicast": {"enabled": False}},
        "listen": {"endpoints": [listen] if listen else []},
        "connect": {"endpoints": [connect] if connect else []},
    }
    return zenoh.Config.from_json5(json.dumps(conf))


# ------------------------------------------------------------------------------- subscriber


def run_subscriber(listen: str, key: str, out: Path, idle_s: float, timeout_s: float) -> int:
    """Record (arrival time, sequence) of every setpoint until the stream stays idle."""
    import zenoh

    from proto import skillcell_pb2 as pb

    arrivals: list[float] = []
    sequences: list[int] = []
    clock = time.perf_counter
    message = pb.JointSetpoint()

    def on_sample(sample: zenoh.Sample) -> None:
        now = clock()
        message.ParseFromString(sample.payload.to_bytes())
        arrivals.append(now)
        sequences.append(message.sequence)

    with zenoh.open(loopback_config(listen=listen)) as session:
        subscriber = session.declare_subscriber(key, on_sample)
        print("ready", flush=True)
        started = clock()
        while clock() - started < timeout_s:
            time.sleep(0.05)
            if arrivals and clock() - arrivals[-1] > idle_s:
                break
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


def run_bare_publisher(connect: str, key: str, rate_hz: float, seconds: float) -> int:
    """Publish a JointSetpoint every period from a PacedLoop, with no other work."""
    import zenoh

    from proto import skillcell_pb2 as pb
    from service.control_loop import PacedLoop

    with zenoh.open(loopback_config(connect=connect)) as session:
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
        loop = PacedLoop(rate_hz)
        period = loop.period_s

        def cycle(index: int) -> bool:
            message.sequence = index
            message.time = index * period
            publisher.put(message.SerializeToString())
            return True

        stats = loop.run(cycle, max_cycles=n_cycles)
        publisher.undeclare()
    print(json.dumps(stats.as_dict()), flush=True)
    return 0


def start_subscriber(listen: str, out: Path, timeout_s: float) -> subprocess.Popen:
    process = subprocess.Popen(
        [
            sys.executable,
            __file__,
            "--role",
            "subscriber",
            "--listen",
            listen,
            "--out",
            str(out),
            "--timeout",
            str(timeout_s),
        ],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    line = process.stdout.readline().strip() if process.stdout else ""
    if line != "ready":
        process.kill()
        raise RuntimeError(f"subscriber did not start (said {line!r})")
    return process


def measure_bare(rate_hz: float, seconds: float, workdir: Path) -> dict:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = workdir / f"bare-{int(rate_hz)}.npz"
    subscriber = start_subscriber(endpoint, out, timeout_s=seconds + 30)
    try:
        publisher = subprocess.run(
            [
                sys.executable,
                __file__,
                "--role",
                "bare",
                "--connect",
                endpoint,
                "--rate",
                str(rate_hz),
                "--seconds",
                str(seconds),
            ],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=seconds + 30,
            check=True,
        )
        subscriber.wait(timeout=30)
    finally:
        if subscriber.poll() is None:
            subscriber.kill()
    loop_stats = json.loads(publisher.stdout.strip().splitlines()[-1])
    data = np.load(out)
    figures = stream_figures(data["arrivals"], data["sequences"], rate_hz)
    figures.update({f"loop_{k}": v for k, v in loop_stats.items()})
    return figures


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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--role", choices=["main", "subscriber", "bare"], default="main")
    parser.add_argument("--listen")
    parser.add_argument("--connect")
    parser.add_argument("--out")
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--timeout", type=float, default=60.0)
    parser.add_argument("--rates", default="500,1000")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    if args.role == "subscriber":
        return run_subscriber(args.listen, KEY, Path(args.out), idle_s=1.0, timeout_s=args.timeout)
    if args.role == "bare":
        return run_bare_publisher(args.connect, KEY, args.rate, args.seconds)

    import tempfile

    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="skillcell-bench-") as tmp:
        workdir = Path(tmp)
        for rate in (float(r) for r in args.rates.split(",")):
            row = {"scenario": "bare", "rate": rate}
            row.update(measure_bare(rate, args.seconds, workdir))
            rows.append(row)
    if args.json:
        print(json.dumps({"rows": rows, "cpu_count": os.cpu_count()}, indent=2))
    else:
        print_table(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
