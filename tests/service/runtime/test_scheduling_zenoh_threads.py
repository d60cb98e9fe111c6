"""``realtime_zenoh_threads``: the Zenoh runtime's threads real-time, everything Python normal.

Run in a child process: the Zenoh runtime is one per process, and the test process's own must
keep normal scheduling.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from harness.scheduler_probe import fifo_allowed
from skillcell.service.runtime.scheduling import ZENOH_THREAD_NAME

CHILD = r"""
import json, os, threading, time
import zenoh
from harness.scheduler_probe import thread_policies
from skillcell.service.runtime.scheduling import ZENOH_THREAD_NAME, realtime_zenoh_threads

def policy():
    return os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK

from skillcell.service.node.zenoh_config import free_port

def config(listen, connect):
    return zenoh.Config.from_json5(json.dumps({
        "mode": "peer", "scouting": {"multicast": {"enabled": False}},
        "listen": {"endpoints": listen}, "connect": {"endpoints": connect},
    }))

endpoint = f"tcp/127.0.0.1:{free_port()}"
seen = {}
done = threading.Event()

def started_in_callback():
    seen["thread_started_in_callback"] = policy()
    done.set()

def on_sample(sample):
    seen["callback"] = policy()
    with open(f"/proc/self/task/{threading.get_native_id()}/comm") as comm:
        seen["callback_thread"] = comm.read().strip()
    threading.Thread(target=started_in_callback).start()

# A sample from another session arrives over a link, on a Zenoh thread (a session's own put
# would call back on the putting thread).
with zenoh.open(config([endpoint], [])) as session, zenoh.open(config([], [endpoint])) as other:
    setup = realtime_zenoh_threads(7)
    subscriber = session.declare_subscriber("test/rt", on_sample)
    publisher = other.declare_publisher("test/rt")
    deadline = time.monotonic() + 10
    while not publisher.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)
    publisher.put(b"x")
    done.wait(10)
    seen["main"] = policy()
    seen["zenoh_threads"] = sorted(set().union(*(
        policies for name, policies in thread_policies(os.getpid()).items()
        if ZENOH_THREAD_NAME.fullmatch(name)
    )))
    seen["label"] = setup.label
    print(json.dumps(seen))
"""


def test_zenoh_threads_are_real_time_and_threads_they_start_are_not():
    tests = str(Path(__file__).resolve().parents[2])  # the child imports the shared helpers
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([tests, os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run(
        [sys.executable, "-c", CHILD],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert seen["main"] == os.SCHED_OTHER  # the caller's own thread is untouched
    # zenoh-python runs Python callbacks on threads of their own, not on the runtime's: they
    # and any thread they start keep normal scheduling.
    assert not ZENOH_THREAD_NAME.fullmatch(seen["callback_thread"])
    assert seen["callback"] == os.SCHED_OTHER
    assert seen["thread_started_in_callback"] == os.SCHED_OTHER
    if fifo_allowed():
        assert seen["label"].startswith("SCHED_FIFO 7 on ")
        assert seen["zenoh_threads"] == [os.SCHED_FIFO]
    else:
        assert seen["label"].startswith("SCHED_OTHER (SCHED_FIFO not allowed")
        assert seen["zenoh_threads"] == [os.SCHED_OTHER]
