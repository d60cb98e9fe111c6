"""SIGTERM of ``skillcell serve`` with the executor loaded: exit status 0, quickly, no traceback.

The service runs as a real process (all components, the executor's control process included) on
a random 127.0.0.1 port with multicast scouting off; the tests end it, and kill it by PID if it
does not exit.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from skillcell.service.client.session import ClientError, ServiceClient
from skillcell.service.node.config import Config, ZenohSection
from skillcell.service.node.zenoh_config import client_config, free_port

EXIT_BOUND_S = 5.0  # the goal is < 2 s; the bound is loose for a loaded machine


class Served:
    def __init__(self, process: subprocess.Popen, endpoint: str, stderr: Path) -> None:
        self.process = process
        self.endpoint = endpoint
        self.stderr = stderr

    def wait_for_line(self, text: str, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.stderr.read_text(errors="replace"):
                return
            assert self.process.poll() is None, f"serve exited early:\n{self.log()}"
            time.sleep(0.05)
        raise AssertionError(f"no {text!r} on stderr within {timeout} s:\n{self.log()}")

    def wait_for_executor(self, timeout: float = 60.0) -> None:
        """Until the status says the executor's control process runs."""
        conf = client_config(ZenohSection(listen=[self.endpoint]), timeout_s=10.0)
        deadline = time.monotonic() + timeout
        with zenoh.open(conf) as session:
            client = ServiceClient(session, Config().keys, timeout_s=2.0)
            while time.monotonic() < deadline:
                try:
                    status = client.status()
                except ClientError:
                    time.sleep(0.1)
                    continue
                executor = [c for c in status.components if c.name == "executor"]
                if executor and executor[0].details["control_process"].startswith("pid "):
                    return
                time.sleep(0.1)
        raise AssertionError(f"executor not ready within {timeout} s:\n{self.log()}")

    def terminate(self) -> tuple[int, float]:
        """SIGTERM; (exit status, seconds until the process was gone)."""
        began = time.monotonic()
        os.kill(self.process.pid, signal.SIGTERM)
        try:
            status = self.process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.kill(self.process.pid, signal.SIGKILL)
            raise AssertionError(f"serve ignored SIGTERM for 30 s:\n{self.log()}") from None
        return status, time.monotonic() - began

    def log(self) -> str:
        return self.stderr.read_text(errors="replace")


def start_serve(tmp_path: Path, *, listen_on_command_line: bool = False) -> Served:
    """``skillcell serve`` on a free loopback port, from the config file or from ``--listen``."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = tmp_path / "cell.toml"
    listen = "" if listen_on_command_line else f'[zenoh]\nlisten = ["{endpoint}"]\n'
    config.write_text(
        f'[service]\ndata_dir = "{(tmp_path / "data").as_posix()}"\n'
        f"{listen}[preview]\nenabled = false\n"
    )
    command = [sys.executable, "-m", "skillcell.service.cli", "serve", "--config", str(config)]
    if listen_on_command_line:
        command += ["--listen", endpoint]
    stderr = tmp_path / "serve.stderr"
    with stderr.open("wb") as handle:
        process = subprocess.Popen(
            command, stdout=subprocess.DEVNULL, stderr=handle, cwd=tmp_path,
            start_new_session=True,  # its own process group, for the group-signal test
        )  # fmt: skip
    return Served(process, endpoint, stderr)


def kill(served: Served) -> None:
    if served.process.poll() is None:
        os.kill(served.process.pid, signal.SIGKILL)
        served.process.wait(timeout=10)


@pytest.fixture
def served(tmp_path: Path) -> Iterator[Served]:
    service = start_serve(tmp_path)
    try:
        yield service
    finally:
        kill(service)


def assert_clean_exit(served: Served, status: int, seconds: float) -> None:
    log = served.log()
    assert status == 0, f"exit status {status}:\n{log}"
    assert seconds < EXIT_BOUND_S, f"SIGTERM to exit took {seconds:.2f} s (bound {EXIT_BOUND_S} s)"
    assert "Traceback" not in log, f"traceback on stderr:\n{log}"
    assert "executor.control_failed" not in log, f"the control process was reported lost:\n{log}"


def test_sigterm_with_the_executor_ready_exits_cleanly_and_quickly(tmp_path: Path):
    """Started with ``serve --listen EP`` (not in the config): the executor's control process
    must connect to EP, not to the default endpoint; then SIGTERM ends it all cleanly. (One
    start-up for both checks: each took a serve of its own, ~8 s.)"""
    served = start_serve(tmp_path, listen_on_command_line=True)
    try:
        served.wait_for_executor()
        assert "control process cannot open Zenoh" not in served.log()
        status, seconds = served.terminate()
        assert_clean_exit(served, status, seconds)
        assert "service.stopping" in served.log()
    finally:
        kill(served)


def test_sigterm_while_the_control_process_may_still_be_starting(served: Served):
    served.wait_for_line("skillcell serve: ready")
    status, seconds = served.terminate()
    assert_clean_exit(served, status, seconds)


def test_sigterm_to_the_whole_process_group_is_not_a_lost_control_process(served: Served):
    """As systemd or a terminal does: the control process gets the signal too; it waits for
    the service's own shutdown instead of vanishing under it."""
    served.wait_for_executor()
    began = time.monotonic()
    os.killpg(os.getpgid(served.process.pid), signal.SIGTERM)
    status = served.process.wait(timeout=30)
    assert_clean_exit(served, status, time.monotonic() - began)
