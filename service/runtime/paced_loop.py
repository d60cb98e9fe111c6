"""A fixed-rate loop paced on a monotonic clock, with honest accounting of late and missed cycles.

Deadlines are absolute (``start + k * period``), so the loop never drifts. Each cycle the loop
sleeps until shortly before its deadline (``time.sleep`` overshoots by tens of microseconds on
Linux) and spins the rest. A cycle that starts more than ``late_after_s`` past its deadline is
*late*; when the loop falls a whole period or more behind, the slots it could not serve are
*missed*: they are counted and the loop resumes on the next future slot of the same grid instead
of bursting to catch up (a burst of setpoints would reach the robot all at once).

Two things a 1 kHz loop in CPython needs besides the pacing (measured in
``benchmarks/setpoints.py``): the garbage collector must not run inside a cycle (a collection of
the start-up heap took milliseconds), so :meth:`PacedLoop.run` can keep it off and collect the
youngest generation between cycles; and on a loaded machine the process needs a real-time
scheduling class (:func:`skillcell.service.runtime.scheduling.enter_realtime`), or a CPU-bound
neighbour delays it by a time slice.
"""

from __future__ import annotations

import gc
import resource
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from skillcell.service.runtime.scheduling import timer_slack


@dataclass
class LoopStats:
    """What a paced loop did so far.

    Attributes
    ----------
    cycles : int
        Cycles run (calls of the cycle function).
    late_cycles : int
        Cycles that started more than ``late_after_s`` after their deadline.
    missed_cycles : int
        Grid slots skipped because the loop was a whole period or more behind.
    max_lateness_s : float
        Largest start delay after a deadline, in seconds.
    total_lateness_s : float
        Sum of start delays, for the mean.
    max_work_s : float
        Longest time spent inside the cycle function.
    total_work_s : float
        Time spent inside the cycle function, summed.
    """

    cycles: int = 0
    late_cycles: int = 0
    missed_cycles: int = 0
    max_lateness_s: float = 0.0
    total_lateness_s: float = 0.0
    max_work_s: float = 0.0
    total_work_s: float = 0.0
    collections: int = 0

    @property
    def mean_lateness_s(self) -> float:
        return self.total_lateness_s / self.cycles if self.cycles else 0.0

    @property
    def mean_work_s(self) -> float:
        return self.total_work_s / self.cycles if self.cycles else 0.0

    def as_dict(self) -> dict[str, float | int]:
        return {
            "cycles": self.cycles,
            "late_cycles": self.late_cycles,
            "missed_cycles": self.missed_cycles,
            "max_lateness_ms": self.max_lateness_s * 1e3,
            "mean_lateness_ms": self.mean_lateness_s * 1e3,
            "max_work_ms": self.max_work_s * 1e3,
            "mean_work_ms": self.mean_work_s * 1e3,
            "gc_collections": self.collections,
        }


TRACE_FIELDS = ("lateness_s", "work_s", "minor_faults", "major_faults", "preempted", "slept")
"""Columns of a :class:`PacedLoop` trace: the cycle's start delay, its work, and during the cycle
and the wait before it, this thread's page faults, involuntary context switches (preemptions)
and voluntary ones (sleeps)."""


def new_trace(n_cycles: int) -> np.ndarray:
    """An empty trace for ``PacedLoop(trace=...)``: NaN rows, shape (n_cycles, 6)."""
    return np.full((n_cycles, len(TRACE_FIELDS)), np.nan)


CycleFunction = Callable[[int], bool]
"""Called once per cycle with the cycle index; returns False to end the loop."""


class PacedLoop:
    """Run a function at a fixed rate on absolute monotonic deadlines.

    Parameters
    ----------
    rate_hz : float
        Cycles per second.
    spin_s : float
        How long before a deadline to stop sleeping and spin on the clock. The default suits
        the 1 us timer slack the loop runs with (see :func:`.scheduling.timer_slack`).
    late_after_s : float, optional
        A cycle starting later than this after its deadline counts as late (default: half a
        period).
    collect_every : int, optional
        When given, the garbage collector is off while :meth:`run` runs (restored after) and
        its youngest generation is collected after every ``collect_every``-th cycle's work, in
        the cycle's slack rather than at an arbitrary allocation inside it. Call
        ``gc.freeze()`` after start-up so the long-lived heap is never scanned again.
    clock, sleep : callable
        The monotonic clock and the sleep function; replaceable so the accounting can be tested
        without real time.
    trace : array, shape (n_cycles, 6), optional
        For diagnosis (see :func:`new_trace`): row ``k`` receives cycle ``k``'s
        :data:`TRACE_FIELDS` (two ``getrusage`` calls per cycle, a few microseconds; cycles
        beyond its length are not traced).
    """

    def __init__(
        self,
        rate_hz: float,
        *,
        spin_s: float = 0.0001,
        late_after_s: float | None = None,
        collect_every: int | None = None,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
        trace: np.ndarray | None = None,
    ) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        if spin_s < 0:
            raise ValueError(f"spin_s must be >= 0, got {spin_s}")
        self.period_s = 1.0 / float(rate_hz)
        self.spin_s = float(spin_s)
        self.late_after_s = 0.5 * self.period_s if late_after_s is None else float(late_after_s)
        if collect_every is not None and collect_every < 1:
            raise ValueError(f"collect_every must be >= 1, got {collect_every}")
        self.collect_every = collect_every
        self._clock = clock
        self._sleep = sleep
        self.trace = trace
        self.stats = LoopStats()

    def run(self, cycle: CycleFunction, *, max_cycles: int | None = None) -> LoopStats:
        """Call ``cycle(k)`` once per period until it returns False (or ``max_cycles`` ran).

        The first cycle runs immediately; its deadline is the loop's time origin. Returns the
        statistics (also kept in ``self.stats``, updated live so another thread may read them).
        """
        with timer_slack(1000):
            if self.collect_every is None:
                return self._run(cycle, max_cycles)
            was_enabled = gc.isenabled()
            gc.disable()
            try:
                return self._run(cycle, max_cycles)
            finally:
                if was_enabled:
                    gc.enable()

    def _run(self, cycle: CycleFunction, max_cycles: int | None) -> LoopStats:
        clock, sleep, period, spin = self._clock, self._sleep, self.period_s, self.spin_s
        collect_every = self.collect_every or 0
        stats = self.stats
        trace = self.trace
        traced = 0 if trace is None else trace.shape[0]
        usage = _thread_usage
        before = usage() if traced else (0, 0, 0, 0)
        deadline = clock()
        index = 0
        while max_cycles is None or index < max_cycles:
            now = clock()
            remaining = deadline - now
            if remaining > spin:
                sleep(remaining - spin)
                now = clock()
            while now < deadline:
                now = clock()
            lateness = now - deadline
            if lateness > stats.max_lateness_s:
                stats.max_lateness_s = lateness
            stats.total_lateness_s += lateness
            if lateness >= period:
                # Whole slots passed while we were held up: count them, stay on the grid.
                skipped = int(lateness // period)
                stats.missed_cycles += skipped
                deadline += skipped * period
                stats.late_cycles += 1
            elif lateness > self.late_after_s:
                stats.late_cycles += 1
            keep_going = cycle(index)
            work = clock() - now
            if index < traced:
                after = usage()
                trace[index] = (
                    lateness,
                    work,
                    *(a - b for a, b in zip(after, before, strict=True)),
                )
                before = after
            stats.cycles += 1
            stats.total_work_s += work
            if work > stats.max_work_s:
                stats.max_work_s = work
            index += 1
            deadline += period
            if not keep_going:
                break
            if collect_every and index % collect_every == 0:
                gc.collect(0)
                stats.collections += 1
        return stats


def _thread_usage() -> tuple[int, int, int, int]:
    """This thread's (minor faults, major faults, involuntary, voluntary context switches)."""
    usage = resource.getrusage(resource.RUSAGE_THREAD)
    return usage.ru_minflt, usage.ru_majflt, usage.ru_nivcsw, usage.ru_nvcsw
