"""``skillcell serve`` and other commands as OS processes, found and ended by PID.

:class:`ServiceProcess` runs ``skillcell serve`` (for SIGKILL); its multiprocessing children are
found through ``/proc`` (:func:`children_of`) so a test can check that they do not outlive a
crash; :class:`ProcessGroup` kills the survivors at the end.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import zenoh

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ClientError, ServiceClient
from skillcell.service.node.config import ZenohSection
from skillcell.service.node.zenoh_config import client_config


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

    def __init__(self, group: ProcessGroup, config_path: Path, log: Path, endpoint: str) -> None:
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


def executor_ready(client: ServiceClient) -> bool:
    """The executor's control process runs and has had robot feedback (a motion may start)."""
    status = client.status()
    details = next(dict(c.details) for c in status.components if c.name == "executor")
    return details.get("control_process", "").startswith("pid") and (
        details.get("robot_feedback", "never") != "never"
    )


def poll_until(predicate: Callable[[], bool], timeout: float, interval: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()


def execute_when_ready(
    client: ServiceClient,
    skill: str,
    *,
    while_refused: tuple[str, ...] = ("robot state unknown",),
    timeout_s: float = 3.0,
) -> pb.ExecuteReply:
    """Execute ``skill`` at speed 1, asked again every 0.1 s for up to ``timeout_s`` while the
    refusal names one of ``while_refused`` (a loaded machine kept the driver's states away for
    over 100 ms; the previous test's motion still stopping); the last reply otherwise."""
    deadline = time.monotonic() + timeout_s
    while True:
        reply = client.query(
            client.keys.execute(skill),
            pb.ExecuteReply,
            pb.ExecuteRequest(skill=skill, speed_scale=1.0),
        )
        waiting = any(reason in reply.reason for reason in while_refused)
        if reply.accepted or not waiting or time.monotonic() > deadline:
            return reply
        time.sleep(0.1)
