"""How the service's processes share the CPUs: real-time control, idle learning, reserved CPUs.

A small cell PC (2 cores on the test machine) runs the 1 kHz setpoint loop, the robot driver,
the service and CPU-heavy learning side by side. Everything that sets a scheduling class, a
niceness, a timer slack or a CPU set is here:

- **Real-time side.** :func:`enter_realtime` puts a control process (the executor's, sim-robot's)
  in SCHED_FIFO before it opens its Zenoh session, so the session's I/O threads inherit the class;
  :func:`realtime_zenoh_threads` does it for the Zenoh runtime threads only of a process that also
  runs ordinary Python (the service routes the setpoints); :func:`timer_slack` lets a normal
  thread's sleeps end on time (``PacedLoop`` runs with 1 us). On a loaded machine a loop without
  a real-time class is delayed by a CPU-bound neighbour's time slice.
- **Background side.** :func:`lower_priority` / :func:`start_lowered` give a learning worker
  niceness and SCHED_IDLE from its first instruction: a nice value alone still let it delay the
  1 kHz loop's wake-ups by milliseconds on 2 cores (benchmarks/setpoints.py).
- **CPU reservation.** Even SCHED_IDLE, a learner whose threads ran on *both* CPUs delayed the
  1 kHz loop by milliseconds (a bare publishing loop: p99 |jitter| 0.16 -> 1.9 ms, 94 late cycles
  in 8 s); confined to one CPU the same loop was undisturbed (0.22 ms, 3 late;
  docs/execution.md). So while a motion runs, :class:`CpuReservation` moves the learners'
  threads off the reserved CPUs, and back when the last motion ends: learning runs at full speed
  between motions.

Linux only where the platform lacks a call (``sched_setscheduler``, ``sched_setaffinity``,
``prctl``): the helpers then do nothing and say so.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import multiprocessing.connection
import os
import re
import sys
import threading
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

# ------------------------------------------------------------------------------ threads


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


# ------------------------------------------------------------------------------ real-time side


@dataclass(frozen=True)
class RealtimeSetup:
    """What :func:`enter_realtime` could apply to this process.

    Attributes
    ----------
    scheduler : str
        ``"SCHED_FIFO <priority>"``, or ``"SCHED_OTHER"`` when not allowed or not asked for.
    reason : str
        Why the real-time class asked for was not applied (empty when it was, or when normal
        scheduling was asked for).
    """

    scheduler: str
    reason: str = ""

    @property
    def realtime(self) -> bool:
        return self.scheduler.startswith("SCHED_FIFO")

    @property
    def label(self) -> str:
        """The scheduler, and why not real-time where it is not (for status and events)."""
        return f"{self.scheduler} ({self.reason})" if self.reason else self.scheduler


def enter_realtime(priority: int = 40) -> RealtimeSetup:
    """Put the calling thread (and the threads it starts afterwards) in SCHED_FIFO.

    Call it before opening the Zenoh session, so the session's I/O threads that send the
    setpoints inherit the class too. Falls back quietly (needs root or CAP_SYS_NICE, Linux);
    the kernel's RT throttling (``sched_rt_runtime_us``) still leaves other processes CPU time.
    ``priority`` 0 asks for normal scheduling: nothing changes.
    """
    if priority <= 0:
        return RealtimeSetup("SCHED_OTHER")
    setter = getattr(os, "sched_setscheduler", None)
    if setter is None:
        return RealtimeSetup("SCHED_OTHER", "no sched_setscheduler on this platform")
    try:
        setter(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, ValueError) as error:
        return RealtimeSetup("SCHED_OTHER", f"SCHED_FIFO not allowed: {error}")
    return RealtimeSetup(f"SCHED_FIFO {priority}")


ZENOH_THREAD_NAME = re.compile(r"(rx|tx|acc|net|app)-\d+")  # the Zenoh runtime's thread pools


def realtime_zenoh_threads(priority: int) -> RealtimeSetup:
    """Put this process's Zenoh runtime threads (and only those) in SCHED_FIFO.

    For a process that routes the setpoints but runs ordinary Python too (the service): its
    Python threads keep normal scheduling, while the threads that carry samples between links
    wake up on time beside real-time control loops (else they are the setpoints' last
    non-real-time hop). zenoh-python calls Python callbacks on threads of their own, not on these;
    ``SCHED_RESET_ON_FORK`` makes sure any thread these start is normal. Call it after opening
    the session, and again now and then: the runtime starts threads as links come up.
    ``priority`` 0 asks for normal scheduling: nothing changes.
    """
    if priority <= 0:
        return RealtimeSetup("SCHED_OTHER")

    tids = []
    for tid in threads_of(os.getpid()):
        try:
            with open(f"/proc/self/task/{tid}/comm") as comm:
                name = comm.read().strip()
        except OSError:
            continue
        if ZENOH_THREAD_NAME.fullmatch(name):
            tids.append(tid)
    if not tids:
        return RealtimeSetup("SCHED_OTHER", "no Zenoh runtime threads found")
    policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
    try:
        for tid in tids:
            os.sched_setscheduler(tid, policy, os.sched_param(priority))
    except (OSError, ValueError, AttributeError) as error:
        return RealtimeSetup("SCHED_OTHER", f"SCHED_FIFO not allowed: {error}")
    return RealtimeSetup(f"SCHED_FIFO {priority} on {len(tids)} Zenoh threads")


_PR_SET_TIMERSLACK = 29
_PR_GET_TIMERSLACK = 30


@contextlib.contextmanager
def timer_slack(nanoseconds: int) -> Iterator[bool]:
    """Set the calling thread's timer slack for the block (Linux); yields whether it applied.

    A normal thread's sleeps may end up to 50 us late by default (the kernel coalesces timer
    wake-ups); with 1 us slack ``time.sleep`` overshoots by ~13 us median instead of ~63 us on
    the 2-core test machine, so the loop can sleep closer to its deadline and spin less (a spin
    is CPU time the robot driver and the service lack on a small machine). Real-time threads
    have no slack anyway.
    """
    if not sys.platform.startswith("linux"):
        yield False
        return
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        yield False
        return
    previous = prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0)
    applied = previous >= 0 and prctl(_PR_SET_TIMERSLACK, int(nanoseconds), 0, 0, 0) == 0
    try:
        yield applied
    finally:
        if applied:
            prctl(_PR_SET_TIMERSLACK, previous, 0, 0, 0)


# ------------------------------------------------------------------------------ background side


def lower_priority(
    niceness: int, scheduler: str = "idle", threads: Sequence[int] | None = None
) -> str:
    """Make threads of this process yield the CPU to the service's.

    Parameters
    ----------
    niceness : int
        Niceness each thread gets at least (absolute, so applying it twice is harmless).
    scheduler : {"idle", "batch", "normal"}
        "idle" or "batch": the SCHED_IDLE / SCHED_BATCH class. Under SCHED_IDLE the learner
        runs only on CPU time no normal task wants: a nice value alone still let it delay the
        1 kHz control loop's wake-ups by milliseconds on 2 cores (benchmarks/setpoints.py).
    threads : sequence of int, optional
        Thread ids; default every thread the process has now. On Linux niceness and class
        are per-thread and inherited by threads (and processes) started afterwards; a spawned
        worker already has threads before its target runs (OpenBLAS starts its spinning pool
        when numpy is imported to unpickle the arguments). ``[0]``: the calling thread only.

    No privilege is needed to lower one's own priority; where the platform lacks a class,
    niceness alone applies. Returns what was applied, for the logs.
    """
    tids = (threads_of(os.getpid()) or [0]) if threads is None else list(threads)
    for tid in tids:
        with contextlib.suppress(ProcessLookupError):  # a thread that just ended
            if os.getpriority(os.PRIO_PROCESS, tid) < niceness:
                os.setpriority(os.PRIO_PROCESS, tid, niceness)
    policy = {"idle": "SCHED_IDLE", "batch": "SCHED_BATCH"}.get(scheduler)
    if policy is None or not hasattr(os, policy):
        return f"nice {niceness}"
    try:
        for tid in tids:
            with contextlib.suppress(ProcessLookupError):
                os.sched_setscheduler(tid, getattr(os, policy), os.sched_param(0))
    except OSError as error:
        return f"nice {niceness} ({policy} refused: {error})"
    return f"nice {niceness}, {policy}"


def start_lowered(
    process: multiprocessing.process.BaseProcess,
    niceness: int,
    scheduler: str,
    cpus: frozenset[int] | None = None,
) -> None:
    """``process.start()`` from a short-lived thread that first lowered its own priority.

    A spawned child inherits the starting thread's niceness, class and CPU set (``cpus``, when
    given), so the interpreter's start-up (imports, numba's cache: about a second of CPU)
    already runs lowered; the service's own threads keep theirs (raising a priority again
    needs privileges).
    """
    failure: list[BaseException] = []
    started = threading.Event()

    def start() -> None:
        try:
            lower_priority(niceness, scheduler, threads=[0])
            if cpus:
                set_affinity([0], cpus)
            process.start()
        except BaseException as error:  # re-raised in the caller's thread
            failure.append(error)
            return
        finally:
            started.set()
        # This thread forked the worker, whose PR_SET_PDEATHSIG (lifetime.die_with_parent)
        # fires when this thread ends: it stays until the worker has ended.
        multiprocessing.connection.wait([process.sentinel])

    starter = threading.Thread(target=start, name="skillcell-learn-start", daemon=True)
    starter.start()
    started.wait()
    if failure:
        raise failure[0]
