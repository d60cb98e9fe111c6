"""SIGINT, SIGTERM and SIGHUP to ``skillcell demo`` and to ``skillcell serve`` end their trees.

The demo runs as a user runs it; once it executes, its whole process tree (service, control
process, learner worker if any, meshcat server, sim-robot) is read from /proc, one signal goes
to the demo's pid only, and the demo must exit within a bound with none of those processes left.
The robot was moving: sim-robot's report says the stream ended at rest (no stale hold, no limit
violation, no lost setpoint). The service alone: the same signals end it and its children.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

import pytest
from _demo_support import kill_tree, process_tree, start_demo, survivors, wait_for_line

pytestmark = pytest.mark.integration

EXIT_BOUND_S = 8.0  # the ordered stop: the service (jerk-limited robot stop) then sim-robot
SIGNALS = [signal.SIGTERM, signal.SIGINT, signal.SIGHUP]


def _wait_gone(tree, timeout: float) -> list:
    deadline = time.monotonic() + timeout
    while survivors(tree) and time.monotonic() < deadline:
        time.sleep(0.1)
    return survivors(tree)


@pytest.mark.parametrize("signum", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_signal_to_the_demo_ends_its_whole_tree_robot_at_rest(tmp_path, signum):
    run = start_demo(tmp_path, "--demos", "4", "--speed", "20", "--preview-seconds", "1")
    tree = []
    try:
        wait_for_line(run, r"executing: [\d.]+ s planned", 300)
        time.sleep(2.0)  # well into the motion
        tree = process_tree(run.process.pid)
        names = " ".join(line for _pid, _start, line in tree)
        assert " serve " in names and " sim-robot " in names, names
        assert "skillcell.robot.meshcat_server" in names, names
        assert "multiprocessing" in names, names  # the control process (spawned)
        sent = time.monotonic()
        os.kill(run.process.pid, signum)
        run.process.wait(timeout=EXIT_BOUND_S + 5)
        took = time.monotonic() - sent
        left = _wait_gone(tree, 1.0)
        assert left == [], f"still running after {signal.Signals(signum).name}: {left}"
        assert took < EXIT_BOUND_S, f"the demo took {took:.1f} s to end"
        assert run.process.returncode == 128 + signum, run.text()[-2000:]
        text = run.text()
        found = re.search(
            r"interrupted by (\w+); every process ended \(sim-robot: (\d+) limit violations, "
            r"(\d+) sequence gaps, (\d+) stale holds\)",
            text,
        )
        assert found, text[-2000:]
        assert found.group(1) == signal.Signals(signum).name
        # The robot was brought to rest by the service while sim-robot still followed.
        assert found.groups()[1:] == ("0", "0", "0"), text[-2000:]
        service_log = (run.data / "service.log").read_text()
        assert "execution.stopped" in service_log, service_log[-3000:]
        assert "the service is shutting down" in service_log
    finally:
        if run.process.poll() is None:
            tree += process_tree(run.process.pid)
        kill_tree(tree)
        run.process.wait(timeout=10)


@pytest.mark.parametrize("signum", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_signal_to_serve_ends_its_children(tmp_path, signum):
    from skillcell.service.node.zenoh_config import free_port

    config = tmp_path / "serve.toml"
    config.write_text(
        f'[service]\ndata_dir = "{(tmp_path / "data").as_posix()}"\n\n'
        f'[zenoh]\nlisten = ["tcp/127.0.0.1:{free_port()}"]\n\n'
        f"[preview]\nenabled = true\nport = {free_port()}\n"
    )
    log = (tmp_path / "serve.log").open("w")
    serve = subprocess.Popen(
        [sys.executable, "-m", "skillcell.service.cli", "serve", "--config", str(config)],
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    tree = []
    try:
        deadline = time.monotonic() + 120
        while "executor.ready" not in (tmp_path / "serve.log").read_text():
            assert serve.poll() is None, (tmp_path / "serve.log").read_text()[-2000:]
            assert time.monotonic() < deadline, "the service did not get ready"
            time.sleep(0.2)
        tree = process_tree(serve.pid)
        names = " ".join(line for _pid, _start, line in tree)
        assert "skillcell.robot.meshcat_server" in names and "multiprocessing" in names, names
        os.kill(serve.pid, signum)
        serve.wait(timeout=10)
        assert serve.returncode == 0
        assert _wait_gone(tree, 2.0) == []
    finally:
        if serve.poll() is None:
            tree += process_tree(serve.pid)
        kill_tree(tree)
        serve.wait(timeout=10)
        log.close()
