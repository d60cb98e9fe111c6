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

from chromium import CHROMIUM, FLAGS, path_red, screenshot_pixels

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
DEMO_OPTIONS = ("--no-browser", "--json", "--demos", str(DEMOS), "--speed", "20")
LIVE_PREVIEW_S = 2.0  # the shared run keeps its preview open this long after the execution


@dataclass(frozen=True)
class FinishedDemo:
    """A finished ``skillcell demo`` run and what a browser saw of its live preview.

    Attributes
    ----------
    data : Path
        Its data folder.
    summary : dict
        Its JSON summary.
    screenshots : tuple of bytes
        Two PNG screenshots of the preview URL it printed, 3 s apart during the execution.
    executing_after_screenshots : bool
        The execution had not ended when the second screenshot was taken.
    foxglove_live : dict
        What an outside ``@foxglove/ws-protocol`` client connected to the run's Foxglove live
        view (``--foxglove``) from the service's start to the execution's end saw
        (tests/foxglove/js/check_live.mjs), or ``{"error": ...}`` when it could not run: only
        the Foxglove test reads it, so a failure there does not fail the other demo tests.
    """

    data: Path
    summary: dict[str, Any]
    screenshots: tuple[bytes, bytes]
    executing_after_screenshots: bool
    foxglove_live: dict[str, Any]


def run_showcase(data: Path, timeout_s: float = 400.0, *extra: str) -> dict[str, Any]:
    """``skillcell demo`` with :data:`DEMO_OPTIONS` and ``extra`` (no preview) into ``data``;
    its summary."""
    command = [sys.executable, "-m", "skillcell.service.cli", "demo", *DEMO_OPTIONS, *extra]
    command += ["--preview-seconds", "0", "--data", str(data)]
    done = subprocess.run(command, capture_output=True, text=True, timeout=timeout_s)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def run_watched_demo(data: Path, timeout_s: float = 400.0) -> FinishedDemo:
    """``skillcell demo`` with :data:`DEMO_OPTIONS` and its live preview into ``data``, as a
    user runs it: headless Debian chromium opens the preview URL the demo prints (late: the
    scene was drawn before it connected) once the execution started, and takes two
    screenshots 3 s apart. The whole process tree is killed by pid if anything fails on the
    way (after a good run nothing is killed: the demo test looks for survivors)."""
    from playwright.sync_api import sync_playwright

    from skillcell.service.node.zenoh_config import free_port

    data.parent.mkdir(parents=True, exist_ok=True)
    progress, out = data.parent / "demo.progress", data.parent / "demo.json"
    command = [sys.executable, "-m", "skillcell.service.cli", "demo", *DEMO_OPTIONS]
    command += ["--preview-seconds", str(LIVE_PREVIEW_S), "--data", str(data)]
    command += ["--foxglove", str(free_port())]
    with progress.open("w") as err, out.open("w") as sink:
        process = subprocess.Popen(command, stdout=sink, stderr=err, text=True)
    run = DemoRun(process, progress, data)
    tree: list[Node] = []
    viewer: subprocess.Popen | None = None
    try:
        live = wait_for_line(run, r"Foxglove live view: (ws://\S+)", 120).group(1)
        viewer, viewer_error = start_foxglove_viewer(live, data.parent)
        url = wait_for_line(run, r"preview \(live\): (\S+)", 120).group(1)
        assert url.startswith("http://127.0.0.1:"), url
        with sync_playwright() as p:
            # The browser starts while the demo records and learns (on a loaded machine its
            # start took longer than the execution); it opens the preview once that executes.
            browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
            try:
                page = browser.new_page(viewport={"width": 900, "height": 700})
                wait_for_line(run, r"executing: ([\d.]+) s planned", 300)
                tree = process_tree(process.pid)
                page.goto(url)
                page.wait_for_selector("canvas", timeout=30_000)
                _wait_for_scene(page)
                first = page.screenshot()
                page.wait_for_timeout(3000)
                second = page.screenshot()
            finally:
                browser.close()
        executing = "finished" not in run.text().split("executing:")[-1]
        process.wait(timeout=timeout_s)
    except BaseException:
        # Clean-up of a failed run only: after a good one, what outlives the demo is for the
        # demo test to find.
        if process.poll() is None:
            tree += process_tree(process.pid)
        kill_tree(tree)
        process.wait(timeout=10)
        if viewer is not None:
            viewer.kill()
            viewer.wait(timeout=10)
        raise
    assert process.returncode == 0, run.text()[-3000:]
    summary = json.loads(out.read_text().strip().splitlines()[-1])
    seen = finish_foxglove_viewer(viewer, viewer_error)
    return FinishedDemo(data, summary, (first, second), executing, seen)


def start_foxglove_viewer(url: str, folder: Path) -> tuple[subprocess.Popen | None, str]:
    """The outside Foxglove client on the live view until the execution's end Event (or
    5 min); (its process, '') or (None, why it could not start)."""
    import shutil

    from harness.node_checks import JS, ensure_node_modules

    if shutil.which("node") is None or shutil.which("npm") is None:
        return None, "Node.js and npm are not on PATH (tools/test installs them)"
    ensure_node_modules()
    ready = folder / "foxglove.ready"
    command = ["node", str(JS / "check_live.mjs"), url, "300"]
    command += [r"^\[execution\.(finished|stopped|failed)\]", str(ready)]
    # Started as soon as the service says where the view is: it may take a moment to listen.
    for _ in range(50):
        viewer = subprocess.Popen(command, cwd=JS, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        time.sleep(0.2)
        if viewer.poll() is None or viewer.returncode == 0:
            return viewer, ""
    return None, viewer.stderr.read().decode()[-2000:] if viewer.stderr else "no viewer"


def finish_foxglove_viewer(viewer: subprocess.Popen | None, error: str) -> dict[str, Any]:
    """The viewer's JSON report once it ended (it ends on the execution's end Event)."""
    if viewer is None:
        return {"error": error}
    try:
        out, err = viewer.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        viewer.kill()
        out, err = viewer.communicate()
    if viewer.returncode != 0 or not out.strip():
        return {"error": f"exit {viewer.returncode}: {err.decode()[-2000:]}"}
    return json.loads(out.decode().strip().splitlines()[-1])


def _wait_for_scene(page, timeout_s: float = 30.0) -> None:
    """Until the replayed scene is drawn: the white background and the red path are on screen
    (a loaded machine takes seconds to receive and decode the meshes)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pixels = screenshot_pixels(page.screenshot())
        if path_red(pixels).any() and (pixels[60:120, :100] == 255).all():
            page.wait_for_timeout(500)
            return
        page.wait_for_timeout(500)
    raise AssertionError(f"the preview's scene was not drawn within {timeout_s} s")
