"""Learning workers leave the reserved CPUs while a motion runs, and get them back after."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from skillcell.service.runtime.scheduling import CpuReservation, threads_of

# A worker stand-in with a second thread started before and a third one after registering.
WORKER = """
import sys, threading, time
threading.Thread(target=time.sleep, args=(30,), daemon=True).start()
print("ready", flush=True)
sys.stdin.readline()
threading.Thread(target=time.sleep, args=(30,), daemon=True).start()
print("started", flush=True)
time.sleep(30)
"""


@pytest.fixture
def worker():
    process = subprocess.Popen(
        [sys.executable, "-c", WORKER], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    assert process.stdout.readline().strip() == "ready"
    yield process
    process.kill()
    process.wait(timeout=10)


def affinities(pid: int) -> set[frozenset[int]]:
    return {frozenset(os.sched_getaffinity(tid)) for tid in threads_of(pid)}


def start_thread_in(process: subprocess.Popen) -> None:
    process.stdin.write("go\n")
    process.stdin.flush()
    assert process.stdout.readline().strip() == "started"


def test_reserved_cpus_are_the_lowest_and_never_all():
    assert CpuReservation(1, cpus=[3, 1, 2]).reserved_cpus == {1}
    assert CpuReservation(5, cpus=[0, 1]).reserved_cpus == {0}  # learning keeps one CPU
    assert CpuReservation(1, cpus=[0]).reserved_cpus == frozenset()
    assert CpuReservation(0, cpus=[0, 1]).reserved_cpus == frozenset()
    with pytest.raises(ValueError, match="reserved must be >= 0"):
        CpuReservation(-1)


def test_worker_threads_leave_the_reserved_cpus_during_motion_and_return_after(worker):
    everything = frozenset(os.sched_getaffinity(0))
    assert len(everything) >= 2, "the service's machines have at least 2 CPUs"
    reservation = CpuReservation(1)
    background = everything - reservation.reserved_cpus
    reservation.add_worker(worker.pid)
    assert affinities(worker.pid) == {everything}  # no motion: all CPUs

    reservation.hold("execution 1")
    reservation.hold("execution 2")
    assert reservation.active
    assert affinities(worker.pid) == {background}
    start_thread_in(worker)  # inherits from its (moved) creator
    reservation.refresh()
    assert len(threads_of(worker.pid)) == 3
    assert affinities(worker.pid) == {background}

    reservation.release("execution 1")
    assert affinities(worker.pid) == {background}  # another motion still runs
    reservation.release("execution 2")
    reservation.release("execution 2")  # twice is harmless
    assert not reservation.active
    assert affinities(worker.pid) == {everything}


def test_a_worker_registered_during_motion_starts_off_the_reserved_cpus(worker):
    reservation = CpuReservation(1)
    reservation.hold(7)
    reservation.add_worker(worker.pid)
    assert affinities(worker.pid) == {reservation.background_cpus()}
    reservation.release_all()
    assert affinities(worker.pid) == {frozenset(os.sched_getaffinity(0))}


def test_a_removed_worker_is_left_alone(worker):
    reservation = CpuReservation(1)
    reservation.add_worker(worker.pid)
    reservation.remove_worker(worker.pid)
    reservation.hold(1)
    assert affinities(worker.pid) == {frozenset(os.sched_getaffinity(0))}


def test_a_worker_that_ended_is_skipped():
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait(timeout=30)
    time.sleep(0.05)
    reservation = CpuReservation(1)
    reservation.add_worker(process.pid)  # gone: nothing to move, no error
    reservation.hold(1)
    assert threads_of(process.pid) == []
