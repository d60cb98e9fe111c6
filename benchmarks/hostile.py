"""A seeded, bounded hostile-client run over the real processes (issue 25).

Starts ``skillcell serve`` and ``skillcell sim-robot`` on a free loopback port with a few stored
skills, then, from other Zenoh sessions at once: malformed, oversized, deeply nested and
wrongly encoded queries to every queryable (from ``--clients`` threads), garbage on the
tracker keys with no recording open, and a spoofing publisher of bogus robot states (3 rad off,
joint names ``bogus``, no driver id, 2 kHz) while an execution is asked for. It reports:

- replies per query: ok, error by code, INTERNAL (goal 0) and missing (no reply; goal 0);
- executions accepted while the spoofer spoke (goal 0) and the sim-robot's limit violations
  (its own report when it ends, ``sim-robot --json``; goal 0: its Events reach only the
  service, never another peer such as this suite's sessions);
- the stored demos and skills before and after, byte for byte (goal identical; the one
  recording the suite opens itself is the only new demo);
- the executor's robot-state counts (every forged state counted as foreign), and how often the
  spoofer's own Zenoh link closed (goal 0: a closed link loses what it held, so the spoofer's
  count of its puts is what reached the service only while none closed);
- every error reply the clients received counted by the service, by code (status counters
  ``error_replies_<CODE>``);
- every tracker input counted by the service: the garbage for a tool that records nothing as
  ``samples_ignored`` (recorder status), and a recording fed with valid samples and one of
  each kind the recorder must reject (NaN or absurd time stamps, missing, NaN or far
  positions, bad quaternions, duplicates, clock going back, undecodable payloads, bad process
  levels and qualities): the demo's rejection counts per reason equal what the suite sent.

Run: ``.venv/bin/python benchmarks/hostile.py [--queries 2000] [--clients 8] [--seed 1]
[--json]``; ``--smoke``: 200 queries, 4 clients (what tests/reliability/test_reliability_hostile.py
runs in CI).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import random
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable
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


def stored_digest(path: Path, demo_ids: set[int] | None = None) -> dict[str, str]:
    """SHA-256 over every row of the demos, their samples and the skills (read-only), per
    table; ``demo_ids``: only those demos and their samples (the ones that existed before)."""
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        if demo_ids is None:
            demo_ids = {row[0] for row in con.execute("SELECT id FROM demos")}
        digests = {}
        for table, column in (
            ("demos", "id"),
            ("samples", "demo_id"),
            ("sample_blocks", "demo_id"),
            ("skills", None),
            ("trajectories", None),
        ):
            digest = hashlib.sha256()
            rows = [
                row
                for row in con.execute(f"SELECT * FROM {table}")
                if column is None or row[_column_index(con, table, column)] in demo_ids
            ]
            for row in sorted(map(repr, rows)):
                digest.update(row.encode())
            digests[table] = digest.hexdigest()[:16]
        return digests
    finally:
        con.close()


def _column_index(con: sqlite3.Connection, table: str, column: str) -> int:
    names = [info[1] for info in con.execute(f"PRAGMA table_info({table})")]
    return names.index(column)


def demo_ids_of(path: Path) -> set[int]:
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        return {row[0] for row in con.execute("SELECT id FROM demos")}
    finally:
        con.close()


# ------------------------------------------------------------------ tracker input

RECORDED_TOOL = "hostile"  # the suite's own recording (skill "hostile"), discarded at the end
IGNORED_TOOL = "wand"  # garbage for a tool that records nothing

Spoil = Callable[[pb.TrackerSample, float], None]


def _set_time(value: Callable[[float], float]) -> Spoil:
    return lambda sample, previous: setattr(sample, "time", value(previous))


def _zero_quaternion(sample: pb.TrackerSample, previous: float) -> None:
    sample.orientation.Clear()
    sample.orientation.SetInParent()  # present, all four zero


def _process(level: float) -> Spoil:
    def spoil(sample: pb.TrackerSample, previous: float) -> None:
        sample.process_on, sample.process_level = True, level

    return spoil


# What the recorder must reject, by the reason it reports in the demo's quality (the texts of
# docs/recording.md with the default [recorder] limits): how to spoil a valid sample whose
# time would come after ``previous``, the last valid sample's time.
REJECTED: dict[str, Spoil] = {
    "non-finite time stamp": _set_time(lambda t: math.nan),
    "missing position": lambda sample, previous: sample.ClearField("position"),
    "non-finite position": lambda sample, previous: setattr(sample.position, "x", math.inf),
    "position beyond 100 m (wrong units?)": lambda s, previous: setattr(s.position, "y", 500.0),
    "non-finite orientation": lambda s, previous: setattr(s.orientation, "x", math.nan),
    "zero quaternion": _zero_quaternion,
    "duplicate time stamp": _set_time(lambda t: t),
    "time stamp before the previous sample": _set_time(lambda t: t - 0.005),
    "non-finite process level": _process(math.nan),
    "process level outside 0..1": _process(1.5),
    "time stamp more than 60 s after the previous sample": _set_time(lambda t: t + 120.0),
    "time stamp out of range (beyond 1e10 s)": _set_time(lambda t: 1e308),
    "non-finite quality": lambda sample, previous: setattr(sample, "quality", math.nan),
}
UNDECODABLE = "undecodable payload"


def valid_sample(k: int) -> pb.TrackerSample:
    sample = pb.TrackerSample(time=100.0 + 0.01 * k, tool=RECORDED_TOOL, sequence=k)
    sample.position.x, sample.position.y, sample.position.z = 0.5 + 1e-4 * k, 0.1, 0.3
    sample.orientation.w = 1.0
    return sample


def recorded_stream(rng: random.Random, rounds: int) -> tuple[list[tuple[bytes, str]], Counter]:
    """Payloads (with their encodings) for the suite's recording, and what the recorder must
    report: ``valid`` samples and each rejection by reason. Each round sends every kind once,
    in a seeded order, each after a valid sample (a rejected sample moves no clock)."""
    protobuf = codec.encoding_for(pb.TrackerSample)
    stream: list[tuple[bytes, str]] = []
    expected: Counter = Counter()
    k = 0

    def valid() -> float:
        nonlocal k
        sample = valid_sample(k)
        # Every fourth valid sample in protobuf's JSON mapping: read through the codec.
        if k % 4 == 3:
            stream.append((codec.encode(sample, codec.WireFormat.JSON)[0], codec.JSON))
        else:
            stream.append((sample.SerializeToString(), protobuf))
        expected["valid"] += 1
        k += 1
        return sample.time

    previous = valid()
    for _ in range(rounds):
        kinds = [*REJECTED, UNDECODABLE, UNDECODABLE]
        rng.shuffle(kinds)
        cut = True
        for kind in kinds:
            sample = valid_sample(k)
            sample.time = previous + 0.005
            if kind in REJECTED:
                REJECTED[kind](sample, previous)
                stream.append((sample.SerializeToString(), protobuf))
            elif cut:  # a sample cut inside its last field, the orientation's w (a double;
                # with its sequence, the cut could drop a whole varint field and leave a sample)
                sample.ClearField("sequence")
                stream.append((sample.SerializeToString()[:-3], protobuf))
                cut = False
            else:  # text where a TrackerSample is said to be
                stream.append((b"not a sample " + rng.randbytes(8).hex().encode(), "text/plain"))
            expected[kind] += 1
            previous = valid()
    return stream, expected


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
    parser.add_argument(
        "--rounds",
        type=int,
        default=50,
        help="rounds of every rejected tracker-sample kind in the suite's recording",
    )
    parser.add_argument("--smoke", action="store_true", help="200 queries, 4 clients, 5 rounds")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    queries = 200 if args.smoke else args.queries
    clients = 4 if args.smoke else args.clients
    rounds = 5 if args.smoke else args.rounds
    began = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="hostile-") as tmp:
        data = Path(tmp) / "data"
        data.mkdir()
        db = data / "skillcell.sqlite"
        store_skills(db)
        before_ids = demo_ids_of(db)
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
                [*cli, "sim-robot", "--config", str(config), "--json"],
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
                text=True,
            )
            try:
                figures = attack(endpoint, keys, queries, clients, args.seed, rounds)
            finally:
                robot_out = stop_process(robot)
                stop_process(service)
            report = json.loads(robot_out.strip().splitlines()[-1])
            figures["limit_violations"] = report["violations"]
            figures["robot_setpoints"] = report["setpoints"]
        after = stored_digest(db, before_ids)
        new_demos = sorted(demo_ids_of(db) - before_ids)
    results = figures["replies"]
    summary = {
        **figures,
        "queries": queries,
        "clients": clients,
        "seed": args.seed,
        "stored_identical": before == after,
        "stored_before": before,
        "stored_after": after,
        "new_demos": new_demos,
        "wall_s": time.monotonic() - began,
    }
    summary["goals"] = {
        "no_internal": results.get("INTERNAL", 0) == 0,
        "no_missing": results.get("TIMEOUT", 0) == 0 and figures["missing"] == 0,
        "no_spoofed_execution": figures["accepted_while_spoofed"] == 0,
        "no_limit_violation": figures["limit_violations"] == 0,
        "stored_identical": summary["stored_identical"]
        and new_demos == [figures["tracker"]["recorded"]["demo_id"]],
        "every_forged_state_counted": figures["foreign_counted"] == figures["forged_states"],
        "spoofer_link_never_closed": figures["spoofer_link_closures"] == 0,
        "every_tracker_sample_counted": tracker_counted(figures["tracker"]),
        "every_rejected_sample_counted_by_reason": figures["tracker"]["recorded"]["sent"]
        == figures["tracker"]["recorded"]["counted"],
        "every_refusal_counted": figures["refusals"]["received"] == figures["refusals"]["counted"],
    }
    print(json.dumps(summary, indent=None if args.json else 2))
    return 0 if all(summary["goals"].values()) else 1


def tracker_counted(tracker: dict) -> bool:
    """The recorder received every tracker sample sent and ignored exactly the ones for the
    tool that records nothing."""
    sent, counted = tracker["sent"], tracker["counted"]
    return counted["received"] == sent["total"] and counted["ignored"] == sent["ignored"]


def recorder_counts(client: ServiceClient) -> dict[str, int]:
    status = client.status()
    details = next(dict(c.details) for c in status.components if c.name == "recorder")
    return {
        "received": int(details["samples_received"]),
        "ignored": int(details["samples_ignored"]),
    }


def foreign_heard(details: dict[str, str]) -> int:
    """Foreign robot states the service counted. It checks every state's sender as it arrives
    (the control process only what it drains): its per-sender counts, "'<none>': 27869"."""
    foreign = details.get("robot_state_foreign", "")
    return sum(int(item.rsplit(": ", 1)[1]) for item in foreign.split(", ") if ": " in item)


def error_replies(client: ServiceClient) -> dict[str, int]:
    """The service's count of the error replies it sent, by code (status counters)."""
    prefix = "error_replies_"
    counters = client.status().counters
    return {k[len(prefix) :]: v for k, v in counters.items() if k.startswith(prefix)}


def attack(endpoint: str, keys, queries: int, clients: int, seed: int, rounds: int) -> dict:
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
        # BLOCK: every sample reaches the service (so that each can be counted there).
        block = zenoh.CongestionControl.BLOCK
        tracker = session.declare_publisher(
            keys.tracker_pose(IGNORED_TOOL), congestion_control=block
        )
        recorded = session.declare_publisher(
            keys.tracker_pose(RECORDED_TOOL), congestion_control=block
        )
        opened = client.record(pb.RecordRequest.START, tool=RECORDED_TOOL, skill="hostile")
        if not opened.accepted:
            raise RuntimeError(f"the suite's recording did not start: {opened.message}")
        stream, expected = recorded_stream(random.Random(seed), rounds)
        time.sleep(0.5)  # the recorder's subscriber reaches this session
        counts_before = recorder_counts(client)
        refusals_before = error_replies(client)
        ignored_sent = Counter()

        fed: dict[str, float] = {}

        def feed() -> None:  # the recording, beside the flood of queries (BLOCK paces it)
            began = time.monotonic()
            for payload, encoding in stream:
                recorded.put(payload, encoding=encoding)
            fed["feed_s"] = time.monotonic() - began

        with Spoofer(endpoint, keys) as spoofer:
            spoofer.start(_bogus, 2000.0)
            accepted = 0
            lock = threading.Lock()
            feeder = threading.Thread(target=feed, name="recorded-stream")
            feeder.start()

            def worker(index: int) -> None:
                nonlocal accepted
                rng = random.Random(seed * 1000 + index)
                local: Counter = Counter()
                for _ in range(queries // clients):
                    payload, encoding = hostile_payload(rng)
                    ask(session, hostile_key(rng, keys.prefix), payload, encoding, local)
                    tracker.put(rng.randbytes(rng.randrange(0, 300)))
                    local["tracker garbage"] += 1
                try:
                    reply = client.query(
                        keys.execute("paint"), pb.ExecuteReply, pb.ExecuteRequest(speed_scale=1.0)
                    )
                    with lock:
                        accepted += int(reply.accepted)
                except ClientError as error:  # a refusal is counted like the others
                    local[f"execute {error.silence}" if error.silence else error.code_name] += 1
                with lock:
                    ignored_sent["ignored"] += local.pop("tracker garbage", 0)
                    results.update(local)

            flood_began = time.monotonic()
            threads = [threading.Thread(target=worker, args=(i,)) for i in range(clients)]
            for thread in threads:
                thread.start()
            for thread in threads:
                thread.join(timeout=600)
                missing += int(thread.is_alive())
            flood_s = time.monotonic() - flood_began
            feeder.join(timeout=600)
            spoofer.stop()
            published = spoofer.published
            link_closures = spoofer.link_closures
        # A command is handled after every sample queued before it: the reply counts them all.
        discarded = client.record(pb.RecordRequest.DISCARD, tool=RECORDED_TOOL)
        sent_total = ignored_sent["ignored"] + len(stream)
        deadline = time.monotonic() + 10  # the ignored ones are drained every 0.5 s
        while True:
            counts_after = recorder_counts(client)
            delta = {k: counts_after[k] - counts_before[k] for k in counts_before}
            if delta["received"] >= sent_total or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        refusals_after = error_replies(client)
        refusals = {
            code: n - refusals_before.get(code, 0)
            for code, n in refusals_after.items()
            if n > refusals_before.get(code, 0)
        }
        time.sleep(1.5)  # the control process reports its counts once a second
        # The service may still be working through forged states queued in the links: wait
        # until it has counted them all, or its count stopped growing for 3 s.
        heard, last_growth = -1, time.monotonic()
        while True:
            details = next(
                dict(c.details) for c in client.status().components if c.name == "executor"
            )
            now_heard = foreign_heard(details)
            if now_heard != heard:
                heard, last_growth = now_heard, time.monotonic()
            if heard >= published or time.monotonic() - last_growth > 3.0:
                break
            time.sleep(0.3)
        tracker.undeclare()
        recorded.undeclare()
    counts = dict(
        item.rsplit(" ", 1) for item in details.get("robot_state_counts", "").split(", ") if item
    )
    counted = Counter(dict(discarded.demo.quality.reasons))
    counted["valid"] = discarded.demo.n_samples
    tracker = {
        "sent": {"total": sent_total, "ignored": ignored_sent["ignored"], "recorded": len(stream)},
        "counted": delta,
        "recorded": {
            "demo_id": discarded.demo_id,
            "sent": dict(sorted(expected.items())),
            "counted": dict(sorted(counted.items())),
        },
    }
    codes = set(pb.ErrorReply.Code.keys())
    return {
        "flood_s": flood_s,
        "feed_s": fed.get("feed_s"),
        "tracker": tracker,
        "refusals": {
            "received": dict(sorted((k, v) for k, v in results.items() if k in codes)),
            "counted": dict(sorted(refusals.items())),
        },
        "replies": dict(results),
        "missing": missing,
        "accepted_while_spoofed": accepted,
        "forged_states": published,
        "spoofer_link_closures": link_closures,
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
