"""A seeded, bounded hostile-client run over the real processes (issue 25).

Starts ``skillcell serve`` and ``skillcell sim-robot`` on a free loopback port with a few stored
skills, then, from other Zenoh sessions at once: malformed, oversized, deeply nested and
wrongly encoded queries to every queryable (from ``--clients`` threads), garbage on the
tracker keys with no recording open, and a spoofing publisher of bogus robot states (3 rad off,
joint names ``bogus``, no driver id, 2 kHz) while an execution is asked for. It reports:

- replies per query: ok, error by code, INTERNAL (goal 0) and missing (no reply; goal 0);
- executions accepted while the spoofer spoke (goal 0) and the sim-robot's limit violations
  (``sim_robot.limit_violation`` Events; goal 0);
- the stored demos and skills before and after, byte for byte (goal identical);
- the executor's robot-state counts (every forged state counted as foreign).

Run: ``.venv/bin/python benchmarks/hostile.py [--queries 2000] [--clients 8] [--seed 1]
[--json]``; ``--smoke``: 200 queries, 4 clients (what tests/reliability/test_reliability_hostile.py
runs in CI).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import random
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the spoofer of the trust tests

from harness.spoofer import Spoofer  # noqa: E402
from skillcell.learning.skill import (  # noqa: E402
    FeatureSetScore,
    GeneralizedTrajectory,
    LearnReport,
    Skill,
)
from skillcell.learning.synthetic import generate  # noqa: E402
from skillcell.proto import codec  # noqa: E402
from skillcell.proto import skillcell_pb2 as pb  # noqa: E402
from skillcell.service.client.session import ClientError, ServiceClient  # noqa: E402
from skillcell.service.node.config import ZenohSection, load  # noqa: E402
from skillcell.service.node.zenoh_config import client_config, free_port  # noqa: E402
from skillcell.service.sim.showcase import stop_process  # noqa: E402
from skillcell.service.storage.store import Store  # noqa: E402

ENCODINGS = ["application/protobuf", "application/json", "text/plain", "zenoh/bytes", ""]


def store_skills(path: Path) -> None:
    intended = generate("painting", n_demos=1).intended
    times = intended.times[:250] - intended.times[0]
    trajectory = GeneralizedTrajectory.from_path(times, intended.positions[:250])
    report = LearnReport("pos,vel", 1, 2, 1, FeatureSetScore((1.0,)), None, 0, ((0.0,),))
    store = Store(path)
    demo = store.create_demo("paint", "pen")
    store.finish_demo(demo, "complete", 0, 0.0, {})
    store.store_skill("paint", Skill(trajectory, report), demo_ids=[demo], task="painting")
    store.close()


def stored_digest(path: Path) -> dict[str, str]:
    """SHA-256 over every row of the demos, samples and skills tables (read-only), per table."""
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        digests = {}
        for table in ("demos", "samples", "skills"):
            digest = hashlib.sha256()
            for row in sorted(map(repr, con.execute(f"SELECT * FROM {table}"))):
                digest.update(row.encode())
            digests[table] = digest.hexdigest()[:16]
        return digests
    finally:
        con.close()


def hostile_payload(rng: random.Random) -> tuple[bytes, str]:
    kind = rng.randrange(6)
    if kind == 0:
        return rng.randbytes(rng.randrange(0, 2000)), rng.choice(ENCODINGS)
    if kind == 1:
        depth = rng.choice([10, 1000, 50_000])
        return ("[" * depth + "]" * depth).encode(), "application/json"
    if kind == 2:
        options = {"lbg_position": "[" * 50_000 + "]" * 50_000, "x" * 5000: "1"}
        return json.dumps({"options": options}).encode(), "application/json"
    if kind == 3:
        return b"{" + b'"a":' * rng.randrange(1, 5000) + b"1}", "application/json"
    if kind == 4:
        return pb.ExecuteRequest(
            speed_scale=rng.choice([0.0, -1.0, 1e308, float("nan")])
        ).SerializeToString(), "application/protobuf"
    return b"", rng.choice(ENCODINGS)


def hostile_key(rng: random.Random, prefix: str) -> str:
    name = rng.choice(["paint", "..", "record", "n" * rng.choice([65, 300, 10_000]), "x-1"])
    suffix = rng.choice(
        [
            "",
            "/learn",
            "/execute",
            "/copy",
            "?delete=7",
            "?delete=-1",
            "?version=99999999999999999999",
        ]
    )
    return rng.choice(
        [
            f"{prefix}/skills/{name}{suffix}",
            f"{prefix}/skills",
            f"{prefix}/demos",
            f"{prefix}/demos?delete={rng.choice([1, 2**70, -3])}",
            f"{prefix}/demos/{name}",
            f"{prefix}/demos/record",
            f"{prefix}/export?demo={rng.choice(['1', '987654', '1,2', 'x'])}",
            f"{prefix}/export?skill={name}",
            f"{prefix}/robot/stop",
            f"{prefix}/robot/pause",
            f"{prefix}/robot/resume",
            f"{prefix}/robot/move",
            f"{prefix}/status",
            f"{prefix}/calibration",
        ]
    )


def ask(session: zenoh.Session, key: str, payload: bytes, encoding: str, results: Counter) -> None:
    try:
        replies = list(session.get(key, payload=payload, encoding=encoding or None, timeout=30.0))
    except (zenoh.ZError, ValueError) as error:  # a key Zenoh itself refuses: not sent
        results[f"not sent: {type(error).__name__}"] += 1
        return
    if not replies:
        results["no queryable"] += 1
        return
    for reply in replies:
        if reply.ok is not None:
            results["ok"] += 1
            continue
        payload = reply.err.payload.to_bytes()
        try:
            error = codec.decode(payload, str(reply.err.encoding), pb.ErrorReply)
            code = pb.ErrorReply.Code.Name(error.code)
        except codec.CodecError:  # not ours: Zenoh's own (a query timed out)
            code = "TIMEOUT" if b"Timeout" in payload else "unreadable"
        if code in ("TIMEOUT", "INTERNAL", "unreadable"):
            results[f"{code} on {key[:120]}"] += 1  # which query: for the report
        results[code] += 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--queries", type=int, default=2000)
    parser.add_argument("--clients", type=int, default=8)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--smoke", action="store_true", help="200 queries, 4 clients")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    queries = 200 if args.smoke else args.queries
    clients = 4 if args.smoke else args.clients
    began = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="hostile-") as tmp:
        data = Path(tmp) / "data"
        data.mkdir()
        db = data / "skillcell.sqlite"
        store_skills(db)
        before = stored_digest(db)
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        config = Path(tmp) / "cell.toml"
        config.write_text(
            f'[service]\ndata_dir = "{data.as_posix()}"\n[zenoh]\nlisten = ["{endpoint}"]\n'
            "[robot]\nrealtime_priority = 0\n[preview]\nenabled = false\n"
            "[recording]\nenabled = false\n"
        )
        keys = load(config).keys
        cli = [sys.executable, "-m", "skillcell.service.cli"]
        with open(Path(tmp) / "service.log", "w") as log:
            service = subprocess.Popen(
                [*cli, "serve", "--config", str(config)], stdout=log, stderr=log
            )
            robot = subprocess.Popen(
                [*cli, "sim-robot", "--config", str(config)],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            try:
                figures = attack(endpoint, keys, queries, clients, args.seed)
            finally:
                stop_process(robot)
                stop_process(service)
        after = stored_digest(db)
    results = figures["replies"]
    summary = {
        **figures,
        "queries": queries,
        "clients": clients,
        "seed": args.seed,
        "stored_identical": before == after,
        "stored_before": before,
        "stored_after": after,
        "wall_s": time.monotonic() - began,
    }
    summary["goals"] = {
        "no_internal": results.get("INTERNAL", 0) == 0,
        "no_missing": results.get("TIMEOUT", 0) == 0 and figures["missing"] == 0,
        "no_spoofed_execution": figures["accepted_while_spoofed"] == 0,
        "no_limit_violation": figures["limit_violations"] == 0,
        "stored_identical": summary["stored_identical"],
        "every_forged_state_counted": figures["foreign_counted"] == figures["forged_states"],
    }
    print(json.dumps(summary, indent=None if args.json else 2))
    return 0 if all(summary["goals"].values()) else 1


def attack(endpoint: str, keys, queries: int, clients: int, seed: int) -> dict:
    conf = client_config(ZenohSection(listen=[endpoint]), timeout_s=60)
    results: Counter = Counter()
    missing = 0
    events: list[pb.Event] = []
    with zenoh.open(conf) as session:
        session.declare_subscriber(keys.events, lambda s: events.append(_event(s)))
        client = ServiceClient(session, keys, timeout_s=30.0)
        deadline = time.monotonic() + 120
        while True:
            try:
                details = next(
                    dict(c.details) for c in client.status().components if c.name == "executor"
                )
                if details.get("robot_feedback", "never") != "never":
                    break
            except (ClientError, StopIteration):
                pass
            if time.monotonic() > deadline:
                raise RuntimeError("the service did not become ready")
            time.sleep(0.5)
        tracker = session.declare_publisher(keys.tracker_pose("wand"))
        with Spoofer(endpoint, keys) as spoofer:
            spoofer.start(_bogus, 2000.0)
            accepted = 0
            lock = threading.Lock()

            def worker(index: int) -> None:
                nonlocal accepted
                rng = random.Random(seed * 1000 + index)
                local: Counter = Counter()
                for _ in range(queries // clients):
                    payload, encoding = hostile_payload(rng)
                    ask(session, hostile_key(rng, keys.prefix), payload, encoding, local)
                    tracker.put(rng.randbytes(rng.randrange(0, 300)))
                try:
                    reply = client.query(
                        keys.execute("paint"), pb.ExecuteReply, pb.ExecuteRequest(speed_scale=1.0)
                    )
                    with lock:
                        accepted += int(reply.accepted)
                except ClientError:
                    pass
                with lock:
                    results.update(local)

            threads = [threading.Thread(target=worker, args=(i,)) for i in range(clients)]
            for thread in threads:
                thread.start()
            for thread in threads:
                thread.join(timeout=600)
                missing += int(thread.is_alive())
            spoofer.stop()
            published = spoofer.published
        time.sleep(1.5)  # the control process reports its counts once a second
        details = next(dict(c.details) for c in client.status().components if c.name == "executor")
        tracker.undeclare()
    counts = dict(
        item.rsplit(" ", 1) for item in details.get("robot_state_counts", "").split(", ") if item
    )
    # The service checks every state's sender as it arrives (the control process only what
    # it drains): its per-sender counts, "'<none>': 27869".
    foreign = details.get("robot_state_foreign", "")
    heard = sum(int(item.rsplit(": ", 1)[1]) for item in foreign.split(", ") if ": " in item)
    return {
        "replies": dict(results),
        "missing": missing,
        "accepted_while_spoofed": accepted,
        "limit_violations": sum(e.kind == "sim_robot.limit_violation" for e in events),
        "forged_states": published,
        "foreign_counted": heard,
        "foreign_counted_by_the_control_loop": int(counts.get("foreign", 0)),
        "robot_state_counts": counts,
        "internal_error_events": sum(e.kind.endswith("internal_error") for e in events),
        "deletions": [e.message for e in events if e.kind.endswith(".deleted")],
    }


def _event(sample: zenoh.Sample) -> pb.Event:
    event = pb.Event()
    event.ParseFromString(sample.payload.to_bytes())
    return event


def _bogus(real: pb.JointState, index: int) -> pb.JointState:
    return pb.JointState(
        time=real.time,
        joint_names=["bogus"] * len(real.q),
        q=[v + 3.0 for v in real.q],
        qd=[0.0] * len(real.q),
        sequence=real.sequence + 1,
    )


if __name__ == "__main__":
    sys.exit(main())
