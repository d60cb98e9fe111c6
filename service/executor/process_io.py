"""The process signal in the control loop: what goes out on ``<prefix>/robot/io``, per cycle.

The control loop (:mod:`.control`) calls :meth:`ProcessOutput.update` once per cycle, before it
publishes that cycle's setpoint, with the stream's reference time τ and time scale σ. Along the
skill the process follows the plan's :class:`~.pipe.ProcessSchedule`, looked ``lead_s``
ahead: a switch at reference time τₖ goes out in the first cycle with τ + σ·lead ≥ τₖ, so at
the planned speed it leaves ``lead_s`` before the setpoint of its point, and when the stream
slows down (σ < 1: a slowdown, a pause being entered) the look-ahead shrinks with it. Each
message names the setpoint sequence number the switch belongs to (the current one plus the
cycles until τₖ at the current σ). Outside the skill phase, on a stop (requested, lost
feedback, shutdown) and on a pause the process is switched off in that very cycle, before its
setpoint; after a resume the schedule applies again.

Real-time: :meth:`ProcessOutput.update` compares a few floats and publishes only when the state
changes (on / off, or the level by more than ``LEVEL_STEP``); the arrays are the plan's, nothing is
allocated but the serialized message of a change: 1.4 µs per cycle measured (a loaded 2-core
machine, 29 switches over 30 s at 500 Hz), against the 2 ms period.
"""

from __future__ import annotations

import math
from typing import Any

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.executor.pipe import ProcessSchedule

#: A level change smaller than this is not published (a flow valve's resolution, not noise).
LEVEL_STEP = 0.01


class ProcessOutput:
    """The process command of one motion.

    Parameters
    ----------
    schedule : ProcessSchedule or None
        The skill's process signal; None: the skill has none and nothing is ever published.
    publisher : zenoh.Publisher-like
        ``put(bytes)``; the declared ``<prefix>/robot/io`` publisher.
    rate_hz : float
        The control rate (the schedule's level is sampled at it).
    """

    def __init__(self, schedule: ProcessSchedule | None, publisher: Any, rate_hz: float) -> None:
        self.schedule = schedule
        self.publisher = publisher
        self.rate_hz = rate_hz
        self.dt = 1.0 / rate_hz
        self.on = False
        self.level = 0.0
        self._next = 0  # index of the first switch not yet passed
        self._n = 0 if schedule is None else len(schedule.switch_times)
        self._times = [] if schedule is None else [float(t) for t in schedule.switch_times]
        self._switch_on = [] if schedule is None else [bool(v) for v in schedule.switch_on]
        self._level = None if schedule is None else schedule.level
        self._lead = 0.0 if schedule is None else float(schedule.lead_s)
        self.skill_start_sequence = -1
        self.message = pb.ProcessCommand(lead_time=self._lead)
        self.published = 0

    @property
    def active(self) -> bool:
        return self.schedule is not None

    def update(
        self,
        *,
        in_skill: bool,
        off_reason: str,
        tau: float,
        sigma: float,
        sequence: int,
        time_s: float,
    ) -> None:
        """One cycle (real-time). ``off_reason`` non-empty forces the process off (a stop, a
        pause); ``in_skill`` False keeps it off without a reason (the approach, the end)."""
        if self.schedule is None:
            return
        if in_skill and self.skill_start_sequence < 0:
            self.skill_start_sequence = sequence
        if off_reason or not in_skill:
            if self.on:
                self._publish(False, 0.0, sequence, time_s, off_reason or "skill ended")
            return
        ahead = tau + sigma * self._lead
        times = self._times
        belongs = -1
        while self._next < self._n and times[self._next] <= ahead:
            belongs = self._next
            self._next += 1
        k = self._next - 1
        want = self._switch_on[k] if k >= 0 else False
        level = 0.0
        if want:
            level_table = self._level
            index = min(int(ahead * self.rate_hz + 0.5), level_table.shape[0] - 1)
            level = float(level_table[index])
        if want == self.on and (not want or abs(level - self.level) <= LEVEL_STEP):
            return
        # The setpoint the change belongs to: that of the switch's point (or, for a level
        # change or a re-enable after a resume, of the point lead seconds ahead).
        target = times[belongs] if belongs >= 0 else ahead
        cycles = (target - tau) / (sigma * self.dt) if sigma > 1e-9 else 0.0
        self._publish(want, level, sequence + max(0, math.ceil(cycles - 1e-9)), time_s, "")

    def _publish(self, on: bool, level: float, sequence: int, time_s: float, reason: str) -> None:
        message = self.message
        message.sequence = sequence
        message.time = time_s
        message.on = on
        message.level = level
        message.skill_start_sequence = max(0, self.skill_start_sequence)
        message.reason = reason
        self.publisher.put(message.SerializeToString())
        self.on = on
        self.level = level
        self.published += 1
