"""The learning worker yields the CPU to the service: niceness and SCHED_IDLE (Linux, the
service's platform)."""

from __future__ import annotations

import multiprocessing
import os
import threading

import pytest

from skillcell.service.node.config import ConfigError, load
from skillcell.service.runtime.scheduling import lower_priority, start_lowered


def _report(out) -> None:
    out.put((os.getpriority(os.PRIO_PROCESS, 0), os.sched_getscheduler(0)))


def test_a_worker_started_lowered_is_lowered_from_its_start_and_the_caller_is_not():
    context = multiprocessing.get_context("spawn")
    out = context.Queue()
    child = context.Process(target=_report, args=(out,))
    mine = (os.getpriority(os.PRIO_PROCESS, 0), os.sched_getscheduler(0))
    start_lowered(child, min(19, mine[0] + 7), "idle")
    # _report runs no lower_priority of its own: the class came with the process.
    assert out.get(timeout=60) == (min(19, mine[0] + 7), os.SCHED_IDLE)
    child.join(timeout=30)
    assert (os.getpriority(os.PRIO_PROCESS, 0), os.sched_getscheduler(0)) == mine


def test_a_failing_start_raises_in_the_caller():
    context = multiprocessing.get_context("spawn")
    child = context.Process(target=_report, args=(context.Queue(),))
    child.start()
    child.join(timeout=30)
    with pytest.raises(AssertionError, match="cannot start a process twice"):
        start_lowered(child, 10, "idle")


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
    assert applied == f"nice 10, {label}"


def test_normal_keeps_the_default_class():
    applied, niceness_added, classes = _in_child(0, "normal")
    assert classes == {os.SCHED_OTHER}
    assert niceness_added == {0}
    assert applied == "nice 0"


def test_unknown_scheduler_is_a_config_error(tmp_path):
    path = tmp_path / "cell.toml"
    path.write_text('[learner]\nscheduler = "fifo"\n')
    with pytest.raises(ConfigError, match=r"learner\.scheduler must be one of idle, batch, normal"):
        load(path)
