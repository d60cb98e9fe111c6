"""The learning worker yields the CPU to the service: niceness and SCHED_IDLE (Linux, the
service's platform)."""

from __future__ import annotations

import multiprocessing
import os
import threading

import pytest

from service.config import ConfigError, load
from service.learner import lower_priority


def _apply(nice: int, scheduler: str, out) -> None:
    # A thread that exists before, as OpenBLAS's pool does in a spawned worker.
    release = threading.Event()
    earlier = threading.Thread(target=release.wait)
    earlier.start()
    tid = earlier.native_id
    before = os.getpriority(os.PRIO_PROCESS, tid)
    applied = lower_priority(nice, scheduler)
    later = threading.Thread(target=release.wait)  # inherits from the thread that starts it
    later.start()
    classes = {os.sched_getscheduler(t) for t in (0, tid, later.native_id)}
    added = {os.getpriority(os.PRIO_PROCESS, t) - before for t in (tid, later.native_id)}
    release.set()
    out.put((applied, added, classes))


def _in_child(nice: int, scheduler: str) -> tuple[str, set[int], set[int]]:
    context = multiprocessing.get_context("spawn")
    out = context.Queue()
    child = context.Process(target=_apply, args=(nice, scheduler, out))
    child.start()
    result = out.get(timeout=60)
    child.join(timeout=30)
    return result


@pytest.mark.parametrize(
    ("scheduler", "policy", "label"),
    [("idle", "SCHED_IDLE", "SCHED_IDLE"), ("batch", "SCHED_BATCH", "SCHED_BATCH")],
)
def test_every_worker_thread_takes_the_configured_class_and_niceness(scheduler, policy, label):
    applied, niceness_added, classes = _in_child(10, scheduler)
    assert classes == {getattr(os, policy)}  # main thread, an earlier one and a later one
    assert niceness_added == {10}
    assert applied == f"nice +10, {label}"


def test_normal_keeps_the_default_class():
    applied, niceness_added, classes = _in_child(0, "normal")
    assert classes == {os.SCHED_OTHER}
    assert niceness_added == {0}
    assert applied == "nice +0"


def test_unknown_scheduler_is_a_config_error(tmp_path):
    path = tmp_path / "cell.toml"
    path.write_text('[learner]\nscheduler = "fifo"\n')
    with pytest.raises(ConfigError, match=r"learner\.scheduler must be one of idle, batch, normal"):
        load(path)
