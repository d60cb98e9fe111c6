"""CPUs kept free of background work (the learning workers) while a robot motion runs.

A SCHED_IDLE learner takes no CPU time a normal task wants, yet on the 2-core test machine a
learner whose threads ran on *both* CPUs still delayed the 1 kHz setpoint loop by milliseconds
(a bare publishing loop: p99 |jitter| 0.16 -> 1.9 ms, 94 late cycles in 8 s); with the learner
confined to one CPU the same loop was undisturbed (0.22 ms, 3 late; benchmarks/setpoints.py,
docs/execution.md). So while a motion runs, the learners' threads are moved off the reserved
CPUs, and back when the last motion ends: learning runs at full speed between motions.

Linux only (``os.sched_setaffinity`` per thread); elsewhere it does nothing.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterable, Sequence


def threads_of(pid: int) -> list[int]:
    """Thread ids of a process (empty when it is gone or the platform has no /proc)."""
    try:
        return [int(name) for name in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return []


class CpuReservation:
    """Which CPUs the registered background workers may use, now.

    Parameters
    ----------
    reserved : int
        CPUs kept free of background work during motion (the lowest-numbered ones of this
        process's affinity set); never all of them: learning keeps at least one CPU.
    cpus : iterable of int, optional
        The CPUs to share (default: this process's affinity set).
    """

    def __init__(self, reserved: int = 1, cpus: Iterable[int] | None = None) -> None:
        if reserved < 0:
            raise ValueError(f"reserved must be >= 0, got {reserved}")
        available = getattr(os, "sched_getaffinity", None)
        if cpus is None:
            cpus = available(0) if available else ()
        self.all_cpus = frozenset(cpus)
        ordered = sorted(self.all_cpus)
        n = min(reserved, max(0, len(ordered) - 1))
        self.reserved_cpus = frozenset(ordered[:n])
        self._motions: set[object] = set()
        self._workers: set[int] = set()
        self._lock = threading.Lock()

    @property
    def active(self) -> bool:
        """True while some motion holds the reservation."""
        with self._lock:
            return bool(self._motions)

    def background_cpus(self) -> frozenset[int]:
        """The CPUs background work may use now."""
        with self._lock:
            return self._background_cpus()

    def _background_cpus(self) -> frozenset[int]:
        return self.all_cpus - self.reserved_cpus if self._motions else self.all_cpus

    def add_worker(self, pid: int) -> None:
        """Register a background process; its threads get the current CPU set at once."""
        with self._lock:
            self._workers.add(pid)
            self._apply([pid], self._background_cpus())

    def refresh(self) -> None:
        """Apply the current set again (catches threads a worker started since)."""
        with self._lock:
            if self._motions:
                self._apply(self._workers, self._background_cpus())

    def remove_worker(self, pid: int) -> None:
        with self._lock:
            self._workers.discard(pid)

    def hold(self, motion: object) -> None:
        """A motion starts (``motion``: any hashable id); idempotent."""
        with self._lock:
            was = bool(self._motions)
            self._motions.add(motion)
            if not was:
                self._apply(self._workers, self._background_cpus())

    def release(self, motion: object) -> None:
        """That motion ended; the CPUs return to background work after the last one."""
        with self._lock:
            if motion not in self._motions:
                return
            self._motions.discard(motion)
            if not self._motions:
                self._apply(self._workers, self._background_cpus())

    def release_all(self) -> None:
        """Every motion is over (the control process died, the service closes)."""
        with self._lock:
            if self._motions:
                self._motions.clear()
                self._apply(self._workers, self._background_cpus())

    def _apply(self, pids: Iterable[int], cpus: frozenset[int]) -> None:
        if not cpus or not self.reserved_cpus or not hasattr(os, "sched_setaffinity"):
            return
        for pid in list(pids):
            set_affinity(threads_of(pid), cpus)


def set_affinity(tids: Sequence[int], cpus: frozenset[int]) -> None:
    """Every given thread to ``cpus``; threads that just ended are skipped.

    Threads a worker starts later inherit the set of the thread that starts them.
    """
    for tid in tids:
        with contextlib.suppress(OSError):  # ended in between (ESRCH)
            os.sched_setaffinity(tid, cpus)
