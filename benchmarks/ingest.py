"""Tracker ingest and learn-request latency of one service, over real Zenoh on loopback.

Starts ``skillcell serve`` as a separate process, records N tools at once from this process and
prints:

1. paced: N tools × 100 Hz for D seconds (the goal: 200 tools = 20 000 samples/s), samples lost;
2. unpaced: the same tools published as fast as this process can, the service's sustained
   recording rate (first sample → last STOP reply, i.e. everything committed to SQLite), and
   a bare Zenoh subscriber process (decode nothing, store nothing) measured on the same stream as
   the peer, with the ratio;
   (``--repeat`` rounds; the machine is shared, so the spread is printed);
3. the service's CPU use while idle (no recording, no samples) and while recording nothing but
   200 tools x 100 Hz of samples nobody records (both should be small: the writer blocks);
4. learn-request latency: record a few painting demos, ask for learning, compare the client's
   wall time with the pipeline's own total (the difference is worker start, loading, storing).

Run: .venv/bin/python benchmarks/ingest.py [--tools 200] [--seconds 5] [--repeat 3]
     [--learn-demos 5] [--smoke]   (--learn-demos 0 skips part 4)
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zenoh

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import Keys
from skillcell.service.client.session import ClientError, ServiceClient
from skillcell.service.node.config import Config
from skillcell.service.node.zenoh_config import client_config
from skillcell.service.sim.tracker import tracker_samples

BARE_SUBSCRIBER = r"""
import sys, time, json, zenoh
conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("scouting/multicast/enabled", "false")
conf.insert_json5("listen/endpoints", json.dumps([sys.argv[1]]))
count = [0, 0.0, 0.0]
def on_sample(sample):
    if count[0] == 0:
        count[1] = time.monotonic()
    count[0] += 1
    count[2] = time.monotonic()
with zenoh.open(conf) as session:
    sub = session.declare_subscriber(sys.argv[2], on_sample)
    print("ready", flush=True)
    for line in sys.stdin:  # "reset" or "report"
        if line.strip() == "report":
            print(json.dumps({"n": count[0], "seconds": count[2] - count[1]}), flush=True)
        count[:] = [0, 0.0, 0.0]
"""


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def spread(values: list[float]) -> str:
    return (
        f"median {statistics.median(values):,.0f} (min {min(values):,.0f}, "
        f"max {max(values):,.0f}, n={len(values)})"
    )


def sample_payloads(tool: str, n: int, t0: float) -> list[bytes]:
    out = []
    for i in range(n):
        sample = pb.TrackerSample(
            time=t0 + i * 0.01,
            tool=tool,
            position=pb.Vector3(x=0.1 + 1e-4 * i, y=0.2, z=0.3),
            orientation=pb.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0),
            sequence=i,
        )
        out.append(sample.SerializeToString())
    return out


def record_round(
    client: ServiceClient,
    publishers: dict[str, zenoh.Publisher],
    n_per_tool: int,
    rate_hz: float | None,
    round_no: int,
) -> tuple[int, int, float]:
    """Record every tool at once; (published, recorded, seconds until the last STOP reply)."""
    t0 = 1000.0 * round_no
    payloads = {tool: sample_payloads(tool, n_per_tool, t0) for tool in publishers}
    for tool in publishers:
        client.record(pb.RecordRequest.START, tool=tool, skill="bench")
    start = time.monotonic()
    for i in range(n_per_tool):
        for tool, publisher in publishers.items():
            publisher.put(payloads[tool][i])
        if rate_hz is not None:
            delay = start + (i + 1) / rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    recorded = 0
    end_time = t0 + (n_per_tool - 1) * 0.01
    for tool in publishers:
        reply = client.record(pb.RecordRequest.STOP, tool=tool, end_time=end_time)
        recorded += reply.demo.n_samples
    return n_per_tool * len(publishers), recorded, time.monotonic() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tools", type=int, default=200)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--repeat", type=int, default=3, help="unpaced rounds")
    parser.add_argument("--learn-demos", type=int, default=5)
    parser.add_argument(
        "--smoke", action="store_true", help="a tiny run: 5 tools, 1 s, 1 round, 3 demos"
    )
    args = parser.parse_args()
    if args.smoke:  # does the script still work (CI), not its figures
        args.tools, args.seconds, args.repeat, args.learn_demos = 5, 1.0, 1, 3

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys()
    tmp = Path(tempfile.mkdtemp(prefix="skillcell-bench-"))
    log = (tmp / "service.log").open("wb")
    service = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "skillcell.service.cli",
            "serve",
            "--data",
            str(tmp / "data"),
            "--listen",
            endpoint,
            "--quiet",
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    # The peer: a bare subscriber process this one connects to directly (peers do not relay).
    bare_endpoint = f"tcp/127.0.0.1:{free_port()}"
    bare = subprocess.Popen(
        [sys.executable, "-c", BARE_SUBSCRIBER, bare_endpoint, keys.tracker_pose_all],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert bare.stdout is not None and bare.stdin is not None
        assert bare.stdout.readline().strip() == "ready"
        conf = client_config(Config().zenoh, connect=[endpoint, bare_endpoint], timeout_s=20.0)
        with zenoh.open(conf) as session:
            client = ServiceClient(session, keys, timeout_s=30.0)
            deadline = time.monotonic() + 30
            while True:
                try:
                    client.status()
                    break
                except ClientError:
                    if time.monotonic() > deadline:
                        raise
                    time.sleep(0.2)
            tools = [f"t{i:03d}" for i in range(args.tools)]
            publishers = {
                tool: session.declare_publisher(
                    keys.tracker_pose(tool),
                    encoding=codec.encoding_for(pb.TrackerSample),
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    reliability=zenoh.Reliability.RELIABLE,
                )
                for tool in tools
            }
            n_per_tool = int(args.seconds * 100)
            print(f"service pid {service.pid}, {args.tools} tools, {n_per_tool} samples each")

            published, recorded, seconds = record_round(client, publishers, n_per_tool, 100.0, 1)
            print(
                f"paced   {args.tools} tools x 100 Hz: offered {published / args.seconds:,.0f} "
                f"samples/s for {args.seconds:g} s; recorded {recorded}/{published} "
                f"(lost {published - recorded}); last STOP reply after {seconds:.2f} s"
            )

            rates, peer_rates, ratios = [], [], []
            for round_no in range(2, 2 + args.repeat):
                bare.stdin.write("reset\n")
                bare.stdin.flush()
                published, recorded, seconds = record_round(
                    client, publishers, n_per_tool, None, round_no
                )
                time.sleep(0.5)
                bare.stdin.write("report\n")
                bare.stdin.flush()
                peer = json.loads(bare.stdout.readline())
                rate = recorded / seconds
                peer_rate = peer["n"] / peer["seconds"] if peer["seconds"] > 0 else float("nan")
                rates.append(rate)
                peer_rates.append(peer_rate)
                ratios.append(rate / peer_rate)
                print(
                    f"unpaced round {round_no - 1}: recorded {recorded}/{published} (lost "
                    f"{published - recorded}) in {seconds:.2f} s -> {rate:,.0f} samples/s "
                    f"committed to SQLite; peer received {peer['n']} at {peer_rate:,.0f}/s; "
                    f"service/peer = {rate / peer_rate:.2f}"
                )
            print(f"unpaced service samples/s: {spread(rates)}")
            print(
                f"peer    bare Zenoh subscriber process on the same stream, samples/s: "
                f"{spread(peer_rates)}"
            )
            print(
                f"ratio   service/peer: median {statistics.median(ratios):.2f} "
                f"(min {min(ratios):.2f}, max {max(ratios):.2f})"
            )

            # CPU while idle, and while samples stream that nobody records.
            before, t0 = cpu_seconds(service.pid), time.monotonic()
            time.sleep(3.0)
            idle = (cpu_seconds(service.pid) - before) / (time.monotonic() - t0)
            payloads = {tool: sample_payloads(tool, 300, 9e5) for tool in publishers}
            before, t0 = cpu_seconds(service.pid), time.monotonic()
            for i in range(300):
                for tool, publisher in publishers.items():
                    publisher.put(payloads[tool][i])
                delay = t0 + (i + 1) / 100.0 - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            ignored = (cpu_seconds(service.pid) - before) / (time.monotonic() - t0)
            print(
                f"cpu     service idle: {100 * idle:.1f} % of a core; with {args.tools} tools "
                f"x 100 Hz not recorded: {100 * ignored:.1f} %"
            )
            for publisher in publishers.values():
                publisher.undeclare()

            if args.learn_demos < 1:
                return 0
            # Learn-request latency.
            from skillcell.learning.synthetic import generate

            demos = generate("painting", n_demos=args.learn_demos, seed=1).demos
            learn_pub = session.declare_publisher(
                keys.tracker_pose("pen"),
                congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE,
            )
            clock = 0.0
            for demo in demos:
                client.record(pb.RecordRequest.START, tool="pen", skill="latency")
                samples = tracker_samples(demo, "pen", clock)
                for sample in samples:
                    learn_pub.put(sample.SerializeToString())
                client.record(pb.RecordRequest.STOP, tool="pen", end_time=samples[-1].time)
                clock += demo.duration + 1.0
            request = pb.LearnRequest(options={"run_hmm": "false"})
            t0 = time.monotonic()
            report = client.learn("latency", request, timeout_s=600)
            latency = time.monotonic() - t0
            total = report.seconds.get("total", float("nan"))
            print(
                f"learn   {args.learn_demos} painting demos: request latency {latency:.2f} s, "
                f"pipeline total {total:.2f} s, service overhead (worker start, load, store) "
                f"{latency - total:.2f} s; CR {100 * report.crf.mean:.1f} %"
            )
    finally:
        if bare is not None and bare.poll() is None:
            os.kill(bare.pid, signal.SIGKILL)
        if service.poll() is None:
            os.kill(service.pid, signal.SIGTERM)
            try:
                service.wait(timeout=5)
            except subprocess.TimeoutExpired:
                os.kill(service.pid, signal.SIGKILL)
        log.close()
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
