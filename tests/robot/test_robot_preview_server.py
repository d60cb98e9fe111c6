"""The preview's meshcat server process ends with its owner: on close, and after a SIGKILL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

OWNER = """
import sys, time
from skillcell.robot.model import RobotModel
from skillcell.robot.preview import Preview
preview = Preview(RobotModel.load("ur5"))
print(preview.server_pid, flush=True)
time.sleep(120)
"""


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[-1].split()[0] != "Z"


def _wait_gone(pid: int, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    return not _alive(pid)


def test_a_sigkilled_owner_does_not_leave_its_meshcat_server(tmp_path: Path) -> None:
    owner = subprocess.Popen(
        [sys.executable, "-c", OWNER], stdout=subprocess.PIPE, text=True, cwd=tmp_path
    )
    server = 0
    try:
        assert owner.stdout is not None
        server = int(owner.stdout.readline())
        assert _alive(server)
        os.kill(owner.pid, signal.SIGKILL)  # no Preview.close: the server must notice itself
        owner.wait(timeout=10)
        assert _wait_gone(server, 5.0), "the meshcat server outlived its SIGKILLed owner"
    finally:
        for pid in (owner.pid, server):
            if pid and _alive(pid):
                os.kill(pid, signal.SIGKILL)
        owner.wait(timeout=10)


def test_close_ends_the_server_process() -> None:
    from skillcell.robot.model import RobotModel
    from skillcell.robot.preview import Preview

    preview = Preview(RobotModel.load("ur5"))
    pid = preview.server_pid
    assert _alive(pid)
    preview.close()
    assert _wait_gone(pid, 1.0)
