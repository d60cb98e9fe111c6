"""Executing skills on the robot, in two processes: a real-time side and a non-real-time side.

The split follows ros2_control, which runs the controllers' real-time update on a thread of its
own, apart from the executor that spins the non-real-time side:

- :mod:`.control` — the **control process** (real-time: SCHED_FIFO where allowed). Spawned once
  when the service starts, it owns the setpoint publisher and a polled robot-state subscriber
  and runs the ruckig setpoint stream on a paced loop, one setpoint per cycle; nothing in a
  cycle blocks, and each piece says whether it runs in the cycle.
- :mod:`.component` — the **service side** (not real-time): the :class:`Executor` component,
  its ``execute`` / ``stop`` / ``pause`` / ``resume`` queryables, planning in a worker thread
  (:mod:`.planning`), Events, status and the preview (:mod:`.live_preview`).
- :mod:`.pipe` — what crosses the pipe between the two, and the states they share
  (:class:`ExecutionState`, :class:`Outcome`, as enums).

Robot logic (limits, calibration, the jerk-limited stop, IK and ruckig) lives in
:mod:`skillcell.robot`; docs/execution.md has the keys, Events and measured timing.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "component": ["Executor"],
        "pipe": ["ExecutionState", "MotionAction", "Outcome", "UpdateKind"],
    },
)
