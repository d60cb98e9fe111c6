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
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import zenoh
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import Message
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from proto import codec
from proto import skillcell_pb2 as pb
from service.client import ClientError, ServiceClient
from service.config import Config, ZenohSection
from service.node import ComponentFactory, Service, ServiceContext
from service.zenoh_config import client_config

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


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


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


@dataclass
class EventLog:
    """Every Event seen on ``<prefix>/events`` by one session."""

    events: list[pb.Event] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_sample(self, sample: zenoh.Sample) -> None:
        event = pb.Event()
        event.ParseFromString(sample.payload.to_bytes())
        with self.lock:
            self.events.append(event)

    def kinds(self, since: int = 0) -> list[str]:
        with self.lock:
            return [e.kind for e in self.events[since:]]

    def mark(self) -> int:
        with self.lock:
            return len(self.events)

    def of_kind(self, kind: str, since: int = 0) -> list[pb.Event]:
        with self.lock:
            return [e for e in self.events[since:] if e.kind == kind]

    def wait_for(self, kinds: tuple[str, ...], since: int, timeout: float) -> pb.Event:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                for event in self.events[since:]:
                    if event.kind in kinds:
                        return event
            time.sleep(0.02)
        raise AssertionError(f"no {kinds} event within {timeout} s; saw {self.kinds(since)}")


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
    return [sys.executable, "-m", "service.cli", *args]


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

    from learning.skill import FeatureSetScore, GeneralizedTrajectory, LearnReport, Skill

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
    from service.store import SampleBatch, Store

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
