"""Overload of one ``skillcell serve``: streams, queries and learn requests at once.

Used by tests/reliability/test_reliability_load.py and benchmarks/load.py.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from pathlib import Path

import zenoh

from harness.crash import CRASH_LEARN_OPTIONS
from harness.processes import (
    ProcessGroup,
    ServiceProcess,
    open_client_session,
    write_service_config,
)
from harness.seeding import seed_crash_store
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import Keys
from skillcell.service.client.session import ClientError, ServiceClient
from skillcell.service.node.zenoh_config import free_port


def run_load(
    workdir: Path, *, tools: int, seconds: float, query_threads: int, learn_requests: int
) -> dict[str, object]:
    """Tools streaming at 100 Hz, concurrent queries and queued learn requests, at once.

    ``skillcell serve`` runs as its own process on loopback with the crash-loop seed data. Each
    tool records one demo; the figures say what was published and stored (zero loss means
    equal), how many queries were answered and their latency percentiles, and how the learn
    requests were answered (one learns, the others are refused BUSY while it runs).
    """
    import numpy as np

    data = workdir / "data"
    data.mkdir(parents=True, exist_ok=True)
    seed_crash_store(data / "skillcell.sqlite")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config_path = write_service_config(
        workdir / "cell.toml", data, endpoint, "[learner]\nnice = 5\n"
    )
    group = ProcessGroup()
    service = ServiceProcess(group, config_path, workdir / "service.log", endpoint)
    figures: dict[str, object] = {"tools": tools, "seconds": seconds}
    try:
        service.start()
        with open_client_session(endpoint) as session:
            client = ServiceClient(session, Keys(), timeout_s=30.0)
            service.wait_ready(client)
            names = [f"load{i}" for i in range(tools)]
            for name in names:
                client.record(pb.RecordRequest.START, tool=name, skill="load")
            stop_queries = threading.Event()
            latencies: list[float] = []
            failures: list[str] = []
            lock = threading.Lock()

            def ask() -> None:
                own = ServiceClient(session, client.keys, timeout_s=30.0)
                k = 0
                while not stop_queries.is_set():
                    began = time.perf_counter()
                    try:
                        if k % 3 == 0:
                            own.status()
                        elif k % 3 == 1:
                            own.skills()
                        else:
                            own.skill("move", trajectory=True)
                    except ClientError as exc:
                        with lock:
                            failures.append(str(exc))
                    with lock:
                        latencies.append(time.perf_counter() - began)
                    k += 1

            learn_outcomes: list[str] = []

            def learn() -> None:
                try:
                    client.learn("paint", pb.LearnRequest(options=CRASH_LEARN_OPTIONS), 300.0)
                    outcome = "learned"
                except ClientError as exc:
                    outcome = exc.code_name
                with lock:
                    learn_outcomes.append(outcome)

            askers = [threading.Thread(target=ask, daemon=True) for _ in range(query_threads)]
            learners = [threading.Thread(target=learn, daemon=True) for _ in range(learn_requests)]
            publishers = [
                session.declare_publisher(
                    client.keys.tracker_pose(n), congestion_control=zenoh.CongestionControl.BLOCK
                )
                for n in names
            ]
            for thread in askers + learners:
                thread.start()
            n_steps = int(seconds * 100)
            began = time.perf_counter()
            late = 0
            for k in range(n_steps):
                deadline = began + k * 0.01
                delay = deadline - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -0.01:
                    late += 1
                for i, publisher in enumerate(publishers):
                    sample = pb.TrackerSample(
                        time=0.01 * k, position=pb.Vector3(x=0.001 * k, y=0.01 * i, z=0.3)
                    )
                    publisher.put(sample.SerializeToString())
            publish_s = time.perf_counter() - began
            for publisher in publishers:
                publisher.undeclare()
            stored = []
            for name in names:
                last = 0.01 * (n_steps - 1)
                stop = client.record(pb.RecordRequest.STOP, tool=name, end_time=last)
                stored.append(stop.demo.n_samples)
            recorded_s = time.perf_counter() - began
            stop_queries.set()
            for thread in askers + learners:
                thread.join(timeout=300)
            alive = service.process is not None and service.process.poll() is None
            client.status()
            lat = np.array(latencies) * 1e3
            figures.update(
                published=n_steps * tools,
                stored=int(sum(stored)),
                lost=int(n_steps * tools - sum(stored)),
                samples_per_s=round(n_steps * tools / recorded_s, 1),
                publisher_late_steps=late,
                publish_s=round(publish_s, 2),
                queries=len(latencies),
                query_failures=len(failures),
                first_failures=failures[:3],
                query_p50_ms=round(float(np.percentile(lat, 50)), 2) if lat.size else None,
                query_p99_ms=round(float(np.percentile(lat, 99)), 2) if lat.size else None,
                query_max_ms=round(float(lat.max()), 2) if lat.size else None,
                learn_outcomes=dict(Counter(learn_outcomes)),
                service_alive=alive,
            )
    finally:
        group.close()
    return figures
