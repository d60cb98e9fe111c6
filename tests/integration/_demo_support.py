"""``skillcell demo`` as a user starts it, for the integration tests: its output and process tree.

A demo runs as a real process writing its output to a file; :func:`wait_for_line` follows that
file. :func:`process_tree` reads a process's descendants from /proc (parent pids), each with its
start time so that a pid the kernel reuses later is not taken for a survivor; :func:`kill_tree`
ends what is left of such a tree by pid (the tests' clean-up, never by name).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# A tree node: (pid, start time in clock ticks since boot, the command line).
Node = tuple[int, int, str]


@dataclass
class DemoRun:
    process: subprocess.Popen
    output: Path
    data: Path

    def text(self) -> str:
        return self.output.read_text(errors="replace") if self.output.exists() else ""


def start_demo(tmp_path: Path, *args: str) -> DemoRun:
    """``skillcell demo --no-browser <args>`` with its data in ``tmp_path/data``."""
    data = tmp_path / "data"
    output = tmp_path / "demo.out"
    command = [sys.executable, "-m", "skillcell.service.cli", "demo", "--no-browser"]
    command += ["--data", str(data), *args]
    with output.open("w") as sink:
        process = subprocess.Popen(command, stdout=sink, stderr=subprocess.STDOUT, text=True)
    return DemoRun(process, output, data)


def wait_for_line(run: DemoRun, pattern: str, timeout: float) -> re.Match[str]:
    """The first match of ``pattern`` in the demo's output; AssertionError on exit or timeout."""
    deadline = time.monotonic() + timeout
    regex = re.compile(pattern)
    while time.monotonic() < deadline:
        found = regex.search(run.text())
        if found:
            return found
        if run.process.poll() is not None:
            found = regex.search(run.text())
            if found:
                return found
            raise AssertionError(
                f"the demo exited ({run.process.returncode}) before {pattern!r}:\n"
                + run.text()[-3000:]
            )
        time.sleep(0.1)
    raise AssertionError(f"no {pattern!r} in the demo's output within {timeout} s:\n{run.text()}")


def _stat(pid: int) -> tuple[int, int] | None:
    """(parent pid, start time) of a live process, None when it is gone (or a zombie)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()
    if fields[0] == "Z":
        return None
    return int(fields[1]), int(fields[19])


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode().strip()
    except OSError:
        return ""


def process_tree(root: int) -> list[Node]:
    """``root`` and every live descendant of it, now."""
    parents: dict[int, list[int]] = {}
    starts: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            stat = _stat(int(entry))
            if stat is not None:
                parents.setdefault(stat[0], []).append(int(entry))
                starts[int(entry)] = stat[1]
    tree, todo = [], [root]
    while todo:
        pid = todo.pop()
        if pid in starts:
            tree.append((pid, starts[pid], _cmdline(pid)))
        todo.extend(parents.get(pid, []))
    return tree


def survivors(tree: list[Node]) -> list[Node]:
    """The processes of ``tree`` still running (same pid and start time)."""
    left = []
    for pid, start, line in tree:
        stat = _stat(pid)
        if stat is not None and stat[1] == start:
            left.append((pid, start, line))
    return left


def kill_tree(tree: list[Node]) -> None:
    """SIGKILL whatever of ``tree`` still runs (clean-up after a failed test)."""
    for pid, _start, _line in survivors(tree):
        with contextlib.suppress(ProcessLookupError):  # ended meanwhile
            os.kill(pid, signal.SIGKILL)


# A first run shared by the tests that check a finished demo (tests/integration/conftest.py).
DEMOS = 5
DEMO_OPTIONS = ("--no-browser", "--json", "--preview-seconds", "0", "--demos", str(DEMOS))
DEMO_OPTIONS += ("--speed", "20")


@dataclass(frozen=True)
class FinishedDemo:
    data: Path
    summary: dict[str, Any]


def run_demo(data: Path, timeout_s: float = 400.0) -> dict[str, Any]:
    """``skillcell demo`` with :data:`DEMO_OPTIONS` into ``data``; its JSON summary."""
    command = [sys.executable, "-m", "skillcell.service.cli", "demo", *DEMO_OPTIONS]
    done = subprocess.run(
        [*command, "--data", str(data)], capture_output=True, text=True, timeout=timeout_s
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])
