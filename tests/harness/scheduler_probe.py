"""What the scheduler gives processes and threads, for the real-time tests (shared helpers)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def fifo_allowed() -> bool:
    """Whether this machine lets a process enter SCHED_FIFO (root or CAP_SYS_NICE)."""
    probe = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    return subprocess.run([sys.executable, "-c", probe], capture_output=True).returncode == 0


def thread_policies(pid: int) -> dict[str, set[int]]:
    """Scheduling policy of a process's threads, by thread name (flags masked off)."""
    policies: dict[str, set[int]] = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            name = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
            policy = os.sched_getscheduler(int(tid)) & ~os.SCHED_RESET_ON_FORK
        except (FileNotFoundError, ProcessLookupError):
            continue  # the thread ended between the listing and the reads
        policies.setdefault(name, set()).add(policy)
    return policies
