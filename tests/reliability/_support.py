"""Shared helpers of the reliability tests and benchmarks: real services, snapshots, counts.

- :class:`InProcessService`: the real :class:`service.node.Service` in a thread of this process,
  listening on a random 127.0.0.1 port (multicast scouting off), with a real SQLite store, and a
  client session connected to it; an event log of everything published on ``<prefix>/events``.
- :class:`ServiceProcess`: ``skillcell serve`` as a separate OS process (for SIGKILL), stopped by
  PID; its multiprocessing children are found through ``/proc`` so a test can check that they
  do not outlive a crash.
- :func:`store_snapshot`: every row of every table, read through a separate read-only SQLite
  connection, for "the store is unchanged" checks.
- :data:`PROPERTY_SETTINGS`: the hypothesis budget. CI: ``SKILLCELL_HYPOTHESIS=ci`` (default,
  150 examples per property); ``SKILLCELL_HYPOTHESIS=long`` for 2000.
- :func:`report_cases`: prints ``reliability: <family>: <n> cases`` (visible with ``pytest -s``)
  and appends it to ``$SKILLCELL_RELIABILITY_LOG`` when set (docs/reliability.md's figures).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import zenoh
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import Message
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import Keys
from skillcell.service.client import ClientError, ServiceClient
from skillcell.service.config import Config, ZenohSection
from skillcell.service.context import ComponentFactory, ServiceContext
from skillcell.service.node import Service
from skillcell.service.zenoh_config import client_config, free_port
from watchers import EventLog

PROFILE = os.environ.get("SKILLCELL_HYPOTHESIS", "ci")
_EXAMPLES = {"ci": 150, "long": 2000}
if PROFILE not in _EXAMPLES:
    raise RuntimeError(f"SKILLCELL_HYPOTHESIS={PROFILE!r}: use one of {', '.join(_EXAMPLES)}")
N_EXAMPLES = _EXAMPLES[PROFILE]

# Network round trips vary: no per-example deadline; the example count bounds the time.
PROPERTY_SETTINGS = settings(
    max_examples=N_EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    derandomize=PROFILE == "ci",
    database=None,
)


def report_cases(family: str, cases: int, **figures: object) -> None:
    """Print and log how many cases a test family tried (and other figures)."""
    extra = "".join(f", {k}={v}" for k, v in figures.items())
    line = f"reliability: {family}: {cases} cases{extra}"
    print(line)
    log = os.environ.get("SKILLCELL_RELIABILITY_LOG")
    if log:
        with open(log, "a", encoding="utf-8") as handle:
            handle.write(json.dumps({"family": family, "cases": cases, **figures}) + "\n")


# ------------------------------------------------------------------------------------ strategies


_INT_RANGES = {
    FieldDescriptor.TYPE_INT32: (-(2**31), 2**31 - 1),
    FieldDescriptor.TYPE_SINT32: (-(2**31), 2**31 - 1),
    FieldDescriptor.TYPE_UINT32: (0, 2**32 - 1),
    FieldDescriptor.TYPE_INT64: (-(2**63), 2**63 - 1),
    FieldDescriptor.TYPE_UINT64: (0, 2**64 - 1),
}
ODD_TEXT = st.text(
    alphabet=st.characters(codec="utf-8", exclude_categories=["Cs"]), max_size=40
)


def scalar(fd: FieldDescriptor) -> st.SearchStrategy:
    """Any value of a scalar field's type, NaN/inf and odd strings included."""
    if fd.type in (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT):
        if fd.type == FieldDescriptor.TYPE_FLOAT:
            return st.floats(width=32, allow_nan=True, allow_infinity=True)
        return st.floats(allow_nan=True, allow_infinity=True)
    if fd.type in _INT_RANGES:
        low, high = _INT_RANGES[fd.type]
        return st.integers(low, high)
    if fd.type == FieldDescriptor.TYPE_BOOL:
        return st.booleans()
    if fd.type == FieldDescriptor.TYPE_STRING:
        return ODD_TEXT
    if fd.type == FieldDescriptor.TYPE_BYTES:
        return st.binary(max_size=40)
    if fd.type == FieldDescriptor.TYPE_ENUM:
        return st.sampled_from([v.number for v in fd.enum_type.values])
    raise NotImplementedError(fd.type)


def messages(message_type: type[Message], depth: int = 0) -> st.SearchStrategy[Message]:
    """Valid messages of ``message_type`` with arbitrary field values (nested up to 2 deep)."""

    @st.composite
    def build(draw: st.DrawFn) -> Message:
        message = message_type()
        for fd in message_type.DESCRIPTOR.fields:
            if not draw(st.booleans()):
                continue
            is_map = fd.message_type is not None and fd.message_type.GetOptions().map_entry
            if is_map:
                key_field = fd.message_type.fields_by_name["key"]
                value_field = fd.message_type.fields_by_name["value"]
                entries = draw(st.dictionaries(scalar(key_field), scalar(value_field), max_size=3))
                getattr(message, fd.name).update(entries)
            elif fd.type == FieldDescriptor.TYPE_MESSAGE:
                if depth >= 2:
                    continue
                nested = messages(_child_class(message_type, fd), depth + 1)
                if fd.is_repeated:
                    for child in draw(st.lists(nested, max_size=3)):
                        getattr(message, fd.name).add().CopyFrom(child)
                else:
                    getattr(message, fd.name).CopyFrom(draw(nested))
            elif fd.is_repeated:
                getattr(message, fd.name).extend(draw(st.lists(scalar(fd), max_size=5)))
            else:
                setattr(message, fd.name, draw(scalar(fd)))
        return message

    return build()


def _child_class(message_type: type[Message], fd: FieldDescriptor) -> type[Message]:
    holder = getattr(message_type(), fd.name)
    return type(holder.add()) if fd.is_repeated else type(holder)


def json_values() -> st.SearchStrategy[object]:
    """JSON documents of any shape: wrong types, huge numbers, NaN spellings."""
    leaves = st.one_of(
        st.none(), st.booleans(), st.integers(-(2**70), 2**70),
        st.floats(allow_nan=True, allow_infinity=True), ODD_TEXT,
        st.sampled_from(["NaN", "Infinity", "-Infinity", "1e999", "-1", "START", "0x10"]),
    )
    return st.recursive(
        leaves,
        lambda inner: st.lists(inner, max_size=3) | st.dictionaries(ODD_TEXT, inner, max_size=3),
        max_leaves=8,
    )


@st.composite
def hostile_json(draw: st.DrawFn, message_type: type[Message]) -> bytes:
    """A JSON object using the message's own field names with values of any type."""
    names = [f.name for f in message_type.DESCRIPTOR.fields] + ["unknown_field"]
    keys = draw(st.lists(st.sampled_from(names), max_size=5, unique=True))
    document = {key: draw(json_values()) for key in keys}
    text = json.dumps(document, allow_nan=True)
    cut = draw(st.integers(0, len(text)))
    return (text if draw(st.booleans()) else text[:cut]).encode("utf-8")



# ------------------------------------------------------------------------------------ store


def store_snapshot(path: Path) -> str:
    """A digest of every row of every table (read-only connection, WAL included)."""
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=10.0)
    try:
        digest = hashlib.sha256()
        tables = [
            r[0]
            for r in con.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name"
            )
        ]
        for table in tables:
            digest.update(table.encode())
            for row in con.execute(f"SELECT * FROM {table} ORDER BY 1, 2"):
                digest.update(repr(row).encode())
        return digest.hexdigest()
    finally:
        con.close()


def integrity_check(path: Path) -> str:
    con = sqlite3.connect(path, timeout=10.0)
    try:
        return str(con.execute("PRAGMA integrity_check").fetchone()[0])
    finally:
        con.close()


# ------------------------------------------------------------------------------------ events


# ------------------------------------------------------------------------------------ replies


@dataclass(frozen=True)
class Answer:
    """One reply to a raw query: ok payload, or the decoded ErrorReply (None if not one)."""

    ok: bool
    payload: bytes
    encoding: str
    error: pb.ErrorReply | None = None
    error_text: str = ""


def collect(replies: Iterator[zenoh.Reply]) -> list[Answer]:
    answers = []
    for reply in replies:
        if reply.ok is not None:
            sample = reply.ok
            answers.append(Answer(True, sample.payload.to_bytes(), str(sample.encoding)))
            continue
        err = reply.err
        payload, encoding = err.payload.to_bytes(), str(err.encoding)
        try:
            error = codec.decode(payload, encoding, pb.ErrorReply)
        except codec.CodecError:
            error = None
        answers.append(
            Answer(False, payload, encoding, error, payload.decode("utf-8", errors="replace"))
        )
    return answers


# ------------------------------------------------------------------------------------ services


def loopback_config(data_dir: Path, **sections: dict[str, object]) -> Config:
    """Defaults with the data folder, a random loopback port and the given section overrides."""
    config = Config()
    config.service.data_dir = str(data_dir)
    config.zenoh.listen = [f"tcp/127.0.0.1:{free_port()}"]
    config.preview.enabled = False
    for section, values in sections.items():
        target = getattr(config, section)
        for key, value in values.items():
            if not hasattr(target, key):
                raise AttributeError(f"[{section}] has no {key}")
            setattr(target, key, value)
    return config


class InProcessService:
    """The real Service in a thread, a client session on loopback, and an event log."""

    def __init__(self, config: Config, factories: list[ComponentFactory]) -> None:
        self.config = config
        self.service = Service(config, factories=factories)
        self._ready: list[ServiceContext] = []
        self._thread = threading.Thread(
            target=self._run, name="service-under-test", daemon=True
        )
        self.failure: BaseException | None = None
        self.events = EventLog()
        self._stack = contextlib.ExitStack()

    def _run(self) -> None:
        try:
            self.service.run(ready=self._ready.append)
        except BaseException as exc:  # reported by alive()
            self.failure = exc

    def __enter__(self) -> InProcessService:
        self._thread.start()
        deadline = time.monotonic() + 60
        while not self._ready and time.monotonic() < deadline:
            if self.failure is not None:
                raise RuntimeError(f"service failed to start: {self.failure!r}")
            time.sleep(0.02)
        if not self._ready:
            self.service.request_stop()
            raise RuntimeError("service did not start within 60 s")
        self.ctx = self._ready[0]
        self.session = self._stack.enter_context(
            zenoh.open(client_config(self.config.zenoh, timeout_s=5.0))
        )
        self.keys = self.ctx.keys
        self._stack.callback(
            self.session.declare_subscriber(self.keys.events, self.events.on_sample).undeclare
        )
        self.client = ServiceClient(self.session, self.keys, timeout_s=10.0)
        return self

    def __exit__(self, *exc_info: object) -> None:
        try:
            self._stack.close()
        finally:
            self.service.request_stop()
            self._thread.join(timeout=10)
        if self._thread.is_alive():
            raise RuntimeError("service did not stop within 10 s")

    @property
    def store_path(self) -> Path:
        return self.ctx.store.path

    def alive(self) -> bool:
        """Thread running and the status queryable answering."""
        if not self._thread.is_alive() or self.failure is not None:
            return False
        try:
            self.client.query(self.keys.status, pb.ServiceStatus, timeout_s=5.0)
        except ClientError:
            return False
        return True

    def get(
        self,
        selector: str,
        payload: bytes | None = None,
        encoding: str | None = None,
        timeout: float = 5.0,
    ) -> list[Answer]:
        kwargs: dict[str, object] = {}
        if payload is not None:
            kwargs["payload"] = payload
        if encoding is not None:
            kwargs["encoding"] = encoding
        return collect(self.session.get(selector, timeout=timeout, **kwargs))


# ------------------------------------------------------------------------------------ processes


def skillcell_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "skillcell.service.cli", *args]


def children_of(pid: int) -> list[int]:
    """Direct children of ``pid`` (from /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        # "pid (comm) state ppid ...": comm may hold spaces or parentheses.
        fields = stat[stat.rfind(")") + 2 :].split()
        if int(fields[1]) == pid:
            found.append(int(entry.name))
    return found


def pid_alive(pid: int) -> bool:
    """Whether ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rfind(")") + 2] != "Z"


def describe(pids: list[int]) -> list[str]:
    """``pid: command line`` of each process (for messages)."""
    lines = []
    for pid in pids:
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            cmdline = "(gone)"
        lines.append(f"{pid}: {cmdline[:160]}")
    return lines


def wait_gone(pids: list[int], timeout: float) -> list[int]:
    """Wait until the processes exit; return the ones still alive."""
    deadline = time.monotonic() + timeout
    alive = [p for p in pids if pid_alive(p)]
    while alive and time.monotonic() < deadline:
        time.sleep(0.05)
        alive = [p for p in alive if pid_alive(p)]
    return alive


class ProcessGroup:
    """Processes a test started; ``close`` kills the survivors by PID."""

    def __init__(self) -> None:
        self.popens: list[subprocess.Popen] = []
        self.extra_pids: set[int] = set()

    def start(self, argv: list[str], log: Path, **kwargs: object) -> subprocess.Popen:
        handle = log.open("ab")
        try:
            process = subprocess.Popen(
                argv, stdout=handle, stderr=subprocess.STDOUT, cwd=log.parent, **kwargs
            )
        finally:
            handle.close()
        self.popens.append(process)
        return process

    def adopt(self, pids: list[int]) -> None:
        """Descendants (workers) to kill at the end if they are still there."""
        self.extra_pids.update(pids)

    def close(self) -> None:
        for process in self.popens:
            if process.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(process.pid, signal.SIGKILL)
                process.wait(timeout=10)
        for pid in self.extra_pids:
            if pid_alive(pid):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)


class ServiceProcess:
    """``skillcell serve`` as an OS process on a fixed endpoint and data folder."""

    def __init__(
        self, group: ProcessGroup, config_path: Path, log: Path, endpoint: str
    ) -> None:
        self.group = group
        self.config_path = config_path
        self.log = log
        self.endpoint = endpoint
        self.process: subprocess.Popen | None = None

    def start(self) -> subprocess.Popen:
        self.process = self.group.start(
            skillcell_argv("serve", "--config", str(self.config_path), "--quiet"), self.log
        )
        return self.process

    @property
    def pid(self) -> int:
        assert self.process is not None
        return self.process.pid

    def wait_ready(self, client: ServiceClient, timeout: float = 60.0) -> pb.ServiceStatus:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert self.process is not None
            if self.process.poll() is not None:
                raise AssertionError(f"service exited: {self.log.read_text()[-3000:]}")
            try:
                return client.query(client.keys.status, pb.ServiceStatus, timeout_s=1.0)
            except ClientError:
                time.sleep(0.1)
        raise AssertionError(f"service not ready in {timeout} s: {self.log.read_text()[-3000:]}")

    def kill(self) -> list[int]:
        """SIGKILL the service; return the PIDs of its children at that moment."""
        children = children_of(self.pid)
        self.group.adopt(children)
        os.kill(self.pid, signal.SIGKILL)
        assert self.process is not None
        self.process.wait(timeout=10)
        return children


def write_service_config(path: Path, data: Path, endpoint: str, extra: str = "") -> Path:
    """A TOML config for ``skillcell serve`` on loopback (multicast scouting off by default)."""
    path.write_text(
        f'[service]\ndata_dir = "{data.as_posix()}"\n'
        f'[zenoh]\nlisten = ["{endpoint}"]\nmulticast_scouting = false\n'
        f"[preview]\nenabled = false\n{extra}"
    )
    return path


def open_client_session(endpoint: str, timeout_s: float = 30.0) -> zenoh.Session:
    """A client session that retries its connection while the service starts."""
    return zenoh.open(client_config(ZenohSection(listen=[endpoint]), timeout_s=timeout_s))


def poll_until(predicate: Callable[[], bool], timeout: float, interval: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()


# ------------------------------------------------------------------------------------ seeding


def small_skill(n: int = 40, scale: float = 1.0):
    """A short stored-skill stand-in (a real GeneralizedTrajectory and LearnReport)."""
    import numpy as np

    from skillcell.learning.skill import FeatureSetScore, GeneralizedTrajectory, LearnReport, Skill

    times = np.linspace(0.0, 2.0, n)
    positions = scale * np.column_stack([times, np.sin(times), np.zeros(n)])
    trajectory = GeneralizedTrajectory(
        times=times, positions=positions, orientations=None,
        keypoint_times=times[[0, n // 2, n - 1]], keypoint_positions=positions[[0, n // 2, n - 1]],
    )
    report = LearnReport(
        features="pos,vel", n_demos=3, n_keypoints=3, n_states=2,
        crf=FeatureSetScore((0.8, 0.9, 1.0)), hmm=None, reference_demo=2,
        keypoint_times=((0.0, 1.0, 2.0),) * 3, seconds={"total": 1.5},
    )
    return Skill(trajectory=trajectory, report=report)


def seed_store(path: Path, skill: str = "paint", n_complete: int = 2) -> dict[str, list[int]]:
    """Skills (two versions) and demos (complete and incomplete) written through the Store."""
    from skillcell.service.store import SampleBatch, Store

    store = Store(path)
    try:
        store.store_skill(skill, small_skill(40), demo_ids=[1, 2], task="painting")
        store.store_skill(skill, small_skill(60, 2.0), demo_ids=[1, 2], task="painting")
        ids: dict[str, list[int]] = {"complete": [], "incomplete": []}
        for i in range(n_complete + 1):
            demo_id = store.create_demo(skill, f"tool{i}")
            rows = [
                (demo_id, k, 0.01 * k, 0.1 * k, 0.2, 0.3, None, None, None, None, None)
                for k in range(30)
            ]
            store.write_batch(SampleBatch(rows=rows))
            state = "complete" if i < n_complete else "incomplete"
            store.finish_demo(demo_id, state, 30, 0.29, {"n_received": 30})
            ids[state].append(demo_id)
        return ids
    finally:
        store.close()


# ------------------------------------------------------------------------------------ crash loop

CRASH_MOMENTS = ("recording", "learning", "writing_skill", "executing")
CRASH_LEARN_OPTIONS = {
    "run_hmm": "false", "crf_max_iter": "10", "n_symbols": "8", "n_keypoint_clusters": "8",
    "n_jobs": "1",
}


def demo_digest(db: Path, demo_id: int) -> tuple[str, int, str]:
    """(state, n_samples, digest of the sample rows) of one demo, read-only."""
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=10.0)
    try:
        state, n = con.execute(
            "SELECT state, n_samples FROM demos WHERE id = ?", (demo_id,)
        ).fetchone()
        rows = con.execute(
            "SELECT seq, t, x, y, z FROM samples WHERE demo_id = ? ORDER BY seq", (demo_id,)
        ).fetchall()
        return str(state), int(n), hashlib.sha256(repr(rows).encode()).hexdigest()
    finally:
        con.close()


def seed_crash_store(db: Path) -> None:
    """Four short painting demos of skill "paint" (learnable) and a short skill "move"."""

    from skillcell.learning.skill import FeatureSetScore, GeneralizedTrajectory, LearnReport, Skill
    from skillcell.learning.synthetic import generate
    from skillcell.service.store import SampleBatch, Store

    store = Store(db)
    try:
        synthetic = generate("painting", n_demos=4, seed=1)
        for demo in synthetic.demos:
            demo_id = store.create_demo("paint", "seed")
            rows = [
                (demo_id, k, float(t), *map(float, p), None, None, None, None, None)
                for k, (t, p) in enumerate(zip(demo.times[:200], demo.positions[:200], strict=True))
            ]
            store.write_batch(SampleBatch(rows=rows))
            store.finish_demo(demo_id, "complete", len(rows), rows[-1][2] - rows[0][2], {})
        intended = synthetic.intended
        times = intended.times[:600] - intended.times[0]
        positions = intended.positions[:600]
        trajectory = GeneralizedTrajectory.from_path(times, positions)
        report = LearnReport("pos,vel", 1, 2, 1, FeatureSetScore((1.0,)), None, 0, ((0.0,),))
        store.store_skill("move", Skill(trajectory, report), demo_ids=[], task="painting")
    finally:
        store.close()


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
            "runs": self.runs, "by_moment": dict(self.by_moment),
            "demos_completed": self.demos_completed,
            "demos_interrupted": self.demos_interrupted,
            "skills_reported_learned": self.skills_reported,
            "learns_interrupted": self.learns_interrupted,
            "sim_robot_stale_holds": self.stale_holds,
            "control_rest_stops": self.rest_stops, "orphan_processes": self.orphans,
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
            workdir / "cell.toml", self.data, self.endpoint,
            "[learner]\nnice = 0\n[robot]\nspeed_scale = 1.0\nstale_feedback_ms = 100.0\n",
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
            stdout=subprocess.PIPE, stderr=robot_log.open("ab"), text=True,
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
                    client.keys.execute("move"), pb.ExecuteReply,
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


# ------------------------------------------------------------------------------------ load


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
