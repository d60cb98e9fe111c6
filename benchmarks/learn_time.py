"""Learning time in the running service: the first learn on a fresh install, then warm learns.

Starts ``skillcell serve`` (every component, as ``skillcell demo`` does: recorder, library,
learner, executor with its control process) and, unless ``--no-robot``, ``skillcell sim-robot``
beside it, on free loopback ports, with ``NUMBA_CACHE_DIR`` pointed at an empty temporary folder
(a fresh install: nothing compiled yet). The demonstrations (synthetic painting, seed 0, 14 as in
the demo) are written into the service's store before it starts, so what is timed is learning
only. Then it asks the service to learn the skill ``--warm + 1`` times, as the demo does
(``LearnRequest(task="painting")``), and prints per request:

- ``client_s``: the client's wall time of the learn query;
- ``elapsed_s``: the service's own wall time of the request (``LearnReport.elapsed``);
- the breakdown from ``LearnReport.seconds``: ``worker_start`` (request → worker ready to
  learn: process start, imports, compile or cache load when the worker is started per request;
  waiting for the warm-up when it is still running), ``load`` (demos from SQLite), the
  pipeline's steps (``preparation``, ``crf`` and ``hmm``: the leave-one-out folds, ``dtw``,
  ``generalization``) and ``total``;
- the 1-minute load average before and after (the machine may be shared).

``--wait-warmup`` waits for the service's warm-up (``learn.warmup`` event) before the first
request, as a first learn after the demo's recording would; by default the first request is sent
as soon as the service answers, the worst case of a fresh install; ``--after S`` sends it S
seconds after the service started, as the demo does after its recording (~24 s at ×10, plus
its start-up).

``--per-request`` runs the learner as before this benchmark existed (a new worker process per
request, no warm-up) for comparison; ``--scheduler batch`` the worker in SCHED_BATCH instead of
SCHED_IDLE.

Run: .venv/bin/python benchmarks/learn_time.py [--smoke] [--demos 14] [--warm 3] [--no-robot]
     [--keep-cache DIR] [--wait-warmup] [--after S] [--per-request] [--scheduler idle|batch]
     [--json]
(``--smoke``: 4 demos, 1 warm learn, HMM and half the CRF iterations off, the install's own
numba cache instead of an empty one — a quick check that the benchmark runs.)
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from skillcell.learning.synthetic import generate
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ClientError, ServiceClient
from skillcell.service.node.config import Config, ZenohSection
from skillcell.service.node.zenoh_config import client_config, free_port
from skillcell.service.storage.samples import N_COLUMNS
from skillcell.service.storage.store import SampleBatch, SampleBlock, Store

SKILL = "painting"


def fill_store(db: Path, n_demos: int) -> list[int]:
    """Write ``n_demos`` synthetic painting demos as complete demos of SKILL."""
    store = Store(db)
    ids = []
    try:
        for demo in generate("painting", n_demos=n_demos).demos:
            demo_id = store.create_demo(SKILL, "brush")
            data = np.full((len(demo.times), N_COLUMNS), np.nan)
            data[:, 0] = demo.times
            data[:, 1:4] = demo.positions
            if demo.orientations is not None:
                data[:, 4:8] = demo.orientations
            store.write_batch(SampleBatch(blocks=[SampleBlock(demo_id, 0, data)]))
            duration = float(demo.times[-1] - demo.times[0])
            store.finish_demo(demo_id, "complete", len(demo.times), duration, {})
            ids.append(demo_id)
    finally:
        store.close()
    return ids


def start(argv: list[str], log: Path, env: dict[str, str]) -> subprocess.Popen:
    with log.open("w") as handle:
        return subprocess.Popen(
            [sys.executable, "-m", "skillcell.service.cli", *argv],
            stdout=handle,
            stderr=subprocess.STDOUT,
            env=env,
        )


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        os.kill(process.pid, signal.SIGINT)
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.kill(process.pid, signal.SIGKILL)
            process.wait(timeout=10)


def wait_ready(client: ServiceClient, service: subprocess.Popen, log: Path) -> None:
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if service.poll() is not None:
            raise SystemExit(f"the service exited:\n{log.read_text()[-3000:]}")
        try:
            client.status()
            return
        except ClientError:
            time.sleep(0.2)
    raise SystemExit(f"the service did not answer within 120 s:\n{log.read_text()[-3000:]}")


def run(args: argparse.Namespace) -> dict[str, object]:
    work = Path(tempfile.mkdtemp(prefix="skillcell-learn-time-"))
    # --smoke (CI: does the script run) keeps the install's own numba cache, which the suite's
    # other processes share: a fresh compile is what the full run measures, not the smoke.
    own_cache = args.smoke and not args.keep_cache
    cache = Path(args.keep_cache) if args.keep_cache else work / "numba-cache"
    cache.mkdir(parents=True, exist_ok=True)
    fresh = not own_cache and not any(cache.iterdir())
    data = work / "data"
    data.mkdir()
    demo_ids = fill_store(data / "skillcell.sqlite", args.demos)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = work / "bench.toml"
    config.write_text(
        f'[service]\ndata_dir = "{data.as_posix()}"\n\n[zenoh]\nlisten = ["{endpoint}"]\n\n'
        f'[preview]\nenabled = false\n\n[learner]\nscheduler = "{args.scheduler}"\n'
        + ("keep_worker = false\nwarm_up = false\n" if args.per_request else "")
    )
    env = dict(os.environ) if own_cache else {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    processes = []
    rows: list[dict[str, object]] = []
    warmup: dict[str, str] = {}
    warmed = threading.Event()
    try:
        t_start = time.perf_counter()
        service = start(["serve", "--config", str(config)], work / "service.log", env)
        processes.append(service)
        conf = client_config(ZenohSection(listen=[endpoint]), timeout_s=30.0)
        with zenoh.open(conf) as session:
            client = ServiceClient(session, Config().keys, timeout_s=10.0)

            def on_event(sample: zenoh.Sample) -> None:
                event = pb.Event()
                event.ParseFromString(sample.payload.to_bytes())
                if event.kind == "learn.warmup":
                    warmup.update(event.details)
                    warmup["since_start_s"] = f"{time.perf_counter() - t_start:.2f}"
                    warmed.set()

            events = session.declare_subscriber(client.keys.events, on_event)
            wait_ready(client, service, work / "service.log")
            ready_s = time.perf_counter() - t_start
            if not args.no_robot:
                processes.append(
                    start(["sim-robot", "--config", str(config)], work / "robot.log", env)
                )
                time.sleep(2.0)
            time.sleep(max(0.0, args.after - (time.perf_counter() - t_start)))
            if args.wait_warmup and not warmed.wait(timeout=300):
                print("note: no learn.warmup event within 300 s", file=sys.stderr)
            first_after_s = time.perf_counter() - t_start
            options = {"run_hmm": "false", "crf_max_iter": "100"} if args.smoke else {}
            for run_index in range(args.warm + 1):
                request = pb.LearnRequest(task="painting", options=options)
                load_before = os.getloadavg()[0]
                t0 = time.perf_counter()
                report = client.learn(SKILL, request, timeout_s=900.0)
                client_s = time.perf_counter() - t0
                row: dict[str, object] = {
                    "run": "first" if run_index == 0 else f"warm {run_index}",
                    "fresh_cache": fresh and run_index == 0,
                    "client_s": round(client_s, 2),
                    "elapsed_s": round(report.elapsed, 2),
                    "seconds": {k: round(v, 2) for k, v in report.seconds.items()},
                    "load_before": round(load_before, 2),
                    "load_after": round(os.getloadavg()[0], 2),
                    "n_demos": report.n_demos,
                    "crf_mean": round(100 * report.crf.mean, 2),
                }
                rows.append(row)
                print(format_row(row), file=sys.stderr, flush=True)
            events.undeclare()
    finally:
        for process in processes[::-1]:
            stop(process)
    return {
        "demos": len(demo_ids),
        "per_request": args.per_request,
        "scheduler": args.scheduler,
        "robot": not args.no_robot,
        "ready_s": round(ready_s, 2),
        "first_request_after_s": round(first_after_s, 2),
        "warmup": warmup,
        "numba_cache": "the install's own" if own_cache else str(cache),
        "cpus": len(os.sched_getaffinity(0)),
        "rows": rows,
    }


def format_row(row: dict[str, object]) -> str:
    seconds = row["seconds"]
    assert isinstance(seconds, dict)
    steps = ", ".join(f"{k} {v:.2f}" for k, v in seconds.items())
    return (
        f"{row['run']:<7} client {row['client_s']:6.2f} s  service {row['elapsed_s']:6.2f} s  "
        f"load {row['load_before']:.1f}->{row['load_after']:.1f}  [{steps}]"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--smoke", action="store_true", help="4 demos, 1 warm learn, quick")
    parser.add_argument("--demos", type=int, default=None, help="painting demos (default 14)")
    parser.add_argument("--warm", type=int, default=None, help="warm learns after the first")
    parser.add_argument("--no-robot", action="store_true", help="do not start sim-robot")
    parser.add_argument("--keep-cache", metavar="DIR", help="numba cache folder to (re)use")
    parser.add_argument("--wait-warmup", action="store_true", help="wait for learn.warmup")
    parser.add_argument(
        "--after",
        type=float,
        default=0.0,
        metavar="S",
        help="send the first request S s after the service started (the demo records 14 "
        "painting demos for ~24 s at tracker speed x10 before it learns)",
    )
    parser.add_argument(
        "--per-request",
        action="store_true",
        help="a new worker per request, no warm-up (learner.keep_worker = warm_up = false)",
    )
    parser.add_argument("--scheduler", default="idle", help="learner.scheduler (idle, batch)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    args.demos = args.demos or (4 if args.smoke else 14)
    args.warm = (1 if args.smoke else 3) if args.warm is None else args.warm
    result = run(args)
    if args.json:
        print(json.dumps(result))
        return
    print(
        f"{result['demos']} painting demos, sim-robot {'on' if result['robot'] else 'off'}, "
        f"{'a worker per request' if result['per_request'] else 'kept worker'}, "
        f"scheduler {result['scheduler']}, "
        f"{result['cpus']} CPUs; service ready after {result['ready_s']:.1f} s, first request "
        f"at {result['first_request_after_s']:.1f} s"
        + (f"; warm-up {result['warmup']}" if result["warmup"] else "")
    )
    for row in result["rows"]:
        print(format_row(row))


if __name__ == "__main__":
    main()
