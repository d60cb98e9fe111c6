"""The driver's states reach the service's clients even while the service's interpreter is busy.

The control process is a Zenoh client of the service: the service routes the driver's states to
it, on the same receiving thread that hands them to the service's own subscribers (executor
feedback, execution recording). A subscriber of the service that makes that thread wait (the
blocking FIFO behind zenoh-python's Python callbacks, full after 256 states) holds the control
process's feedback back with it: a busy service, an export flood say, would stop every motion
for stale feedback. Here the real service runs in this process with its executor (and control
process) and execution recording, ``sim-robot`` publishes the robot's states at 500 Hz, and a
third process listens as a Zenoh client of the service, like the control process. This test then
holds the interpreter for 2 s (a switch interval longer than that) and measures the longest
silence the listener heard meanwhile: 1.49 s with callback subscribers, a few ms with
:mod:`skillcell.service.node.streams`.
"""

from __future__ import annotations

import itertools
import json
import sys
import time
from pathlib import Path

import pytest

from harness.inprocess import InProcessService
from harness.processes import (
    ProcessGroup,
    executor_ready,
    poll_until,
    skillcell_argv,
    write_service_config,
)
from skillcell.service.executor import Executor
from skillcell.service.library.component import Library
from skillcell.service.node.config import load
from skillcell.service.node.zenoh_config import free_port

pytestmark = pytest.mark.integration

HOLD_S = 2.0
MAX_SILENCE_S = 0.25  # the states come every 2 ms; the stall this guards against was 1.49 s

LISTENER = """
import json, sys, time, zenoh
endpoint, key, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
conf.insert_json5("scouting/multicast/enabled", "false")
arrivals = []
with zenoh.open(conf) as session:
    # On Zenoh's own thread: this process's interpreter is never the one being measured.
    handler = zenoh.handlers.Callback(lambda _s: arrivals.append(time.monotonic()), indirect=False)
    session.declare_subscriber(key, handler)
    print("listening", flush=True)
    time.sleep(seconds)
print(json.dumps(arrivals), flush=True)
"""


def hold_the_interpreter(seconds: float) -> tuple[float, float]:
    """Keep the GIL in this thread for ``seconds`` (no other thread of this process runs)."""
    interval = sys.getswitchinterval()
    sys.setswitchinterval(seconds + 1.0)
    try:
        began = time.monotonic()
        while time.monotonic() - began < seconds:
            pass
        return began, time.monotonic()
    finally:
        sys.setswitchinterval(interval)


def test_the_driver_states_reach_a_client_while_the_service_interpreter_is_held(tmp_path: Path):
    data = tmp_path / "data"
    data.mkdir()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    path = write_service_config(
        tmp_path / "cell.toml", data, endpoint, "[robot]\nrealtime_priority = 0\n"
    )
    config = load(path)
    assert config.recording.enabled, "execution recording subscribes to the states too"
    group = ProcessGroup()
    try:
        with InProcessService(config, [Library, Executor]) as cell:
            group.start(skillcell_argv("sim-robot", "--config", str(path)), tmp_path / "robot.log")
            assert poll_until(lambda: executor_ready(cell.client), 60.0, 0.3), "no feedback"
            listener_log = tmp_path / "listener.log"
            listener = group.start(
                [sys.executable, "-c", LISTENER, endpoint, cell.keys.robot_state, "5"],
                listener_log,
            )
            assert poll_until(lambda: "listening" in listener_log.read_text(), 20.0)
            time.sleep(1.0)  # states flowing to the listener
            began, ended = hold_the_interpreter(HOLD_S)
            assert listener.wait(timeout=30) == 0, listener_log.read_text()
            # The service itself heard the robot again afterwards.
            assert poll_until(lambda: executor_ready(cell.client), 10.0, 0.2)
    finally:
        group.close()
    arrivals = json.loads(listener_log.read_text().splitlines()[-1])
    during = [t for t in arrivals if began - 0.1 <= t <= ended + 0.1]
    assert during and during[0] < began and during[-1] > ended, "no states around the hold"
    silence = max(b - a for a, b in itertools.pairwise(during))
    assert silence < MAX_SILENCE_S, (
        f"the listener heard no robot state for {silence:.3f} s while the service's "
        f"interpreter was held for {HOLD_S} s"
    )
