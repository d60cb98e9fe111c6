"""A child process's lifetime bound to its service's: children end when the service dies.

A SIGKILLed service cannot end its children, and an orphaned learner would learn on for minutes
(a crash loop would pile them up on the CPUs) while an orphaned control process would hold a
Zenoh session open. Two means, both used by the learner worker and the control process:

* :func:`die_with_parent` asks the kernel (``PR_SET_PDEATHSIG``) to SIGKILL the child when the
  thread that started it ends: it needs no CPU time in the child, which matters for a
  SCHED_IDLE learner on a busy machine (it got no CPU for over 5 s after its service was
  killed). Linux only.
* :func:`exit_with_parent` polls the parent id from a thread: portable, and the only means for
  a process whose starting thread may end before it does.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading

_PR_SET_PDEATHSIG = 1


def exit_with_parent(
    parent_pid: int, interval_s: float = 0.2, until: threading.Event | None = None
) -> threading.Thread:
    """Exit this process as soon as ``parent_pid`` is no longer its parent.

    With ``until``, the watch ends when that event is set: the caller watches its parent itself
    from then on (the control process sees the service's end on its pipe once it serves).
    """
    stop = until if until is not None else threading.Event()

    def watch() -> None:
        while os.getppid() == parent_pid:
            if stop.wait(interval_s):
                return
        os._exit(3)

    thread = threading.Thread(target=watch, name="exit-with-parent", daemon=True)
    thread.start()
    return thread


def die_with_parent(parent_pid: int) -> bool:
    """Have the kernel SIGKILL this process when the thread that started it ends (Linux).

    The starting thread must live as long as this process
    (:func:`skillcell.service.runtime.scheduling.start_lowered` keeps it), so that only the
    service's death sends the signal. Returns whether it is armed.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return False
    if prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) != 0:
        return False
    if os.getppid() != parent_pid:  # the service died before the call
        os._exit(3)
    return True
