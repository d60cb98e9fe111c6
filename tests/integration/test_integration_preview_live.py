"""The live preview of an execution, through the product: ``skillcell demo`` and a real browser.

The demo runs as a user runs it (service, control process, sim-robot, sim-tracker, meshcat
server: real processes on loopback). During the execution headless Debian chromium opens the
preview URL the demo printed (late: the scene was drawn before it connected) and takes two
screenshots 3 s apart: the learned path (red, in a magenta sleeve where the spray is on), the
workpiece and the robot are drawn, and the robot moves between them. The service's log must
hold no preview failure.
"""

from __future__ import annotations

import io
import time

import numpy as np
import pytest
from _demo_support import kill_tree, process_tree, start_demo, wait_for_line
from PIL import Image
from playwright.sync_api import sync_playwright

from chromium import CHROMIUM, FLAGS

pytestmark = [pytest.mark.integration, pytest.mark.browser]


def _pixels(png: bytes) -> np.ndarray:
    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    pixels[:40, :] = 255  # meshcat's "Open Controls" bar
    return pixels


def _counts(pixels: np.ndarray) -> dict[str, int]:
    r, g, b = pixels[..., 0], pixels[..., 1], pixels[..., 2]
    grey = (np.abs(r - g) < 25) & (np.abs(g - b) < 25)
    return {
        "red": int(((r > 150) & (g < 90) & (b < 90)).sum()),  # the learned path
        "magenta": int(((r > 110) & (b > 110) & (g < 80)).sum()),  # ... where the spray is on
        "green": int(((g > 120) & (r < 100) & (b < 110)).sum()),  # the planned motion
        "yellow": int(((r > 200) & (g > 140) & (b < 60)).sum()),  # key points
        "workpiece": int((grey & (r > 160) & (r < 215)).sum()),  # light grey panel
        "robot": int((grey & (r < 110)).sum()),  # the UR5's dark links
    }


def _wait_for_scene(page, timeout_s: float = 30.0) -> None:
    """Until the replayed scene is drawn: the white background and the red path are on screen
    (a loaded machine takes seconds to receive and decode the meshes)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pixels = _pixels(page.screenshot())
        if _counts(pixels)["red"] > 0 and (pixels[60:120, :100] == 255).all():
            page.wait_for_timeout(500)
            return
        page.wait_for_timeout(500)
    raise AssertionError(f"the preview's scene was not drawn within {timeout_s} s")


def test_live_preview_shows_the_scene_and_the_robot_moving(tmp_path):
    run = start_demo(tmp_path, "--demos", "5", "--speed", "20", "--preview-seconds", "2")
    tree = []
    try:
        url = wait_for_line(run, r"preview \(live\): (\S+)", 120).group(1)
        assert url.startswith("http://127.0.0.1:"), url
        wait_for_line(run, r"executing: ([\d.]+) s planned", 300)
        tree = process_tree(run.process.pid)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
            try:
                page = browser.new_page(viewport={"width": 900, "height": 700})
                page.goto(url)
                page.wait_for_selector("canvas", timeout=30_000)
                _wait_for_scene(page)
                first = page.screenshot()
                page.wait_for_timeout(3000)
                second = page.screenshot()
            finally:
                browser.close()
        assert "finished" not in run.text().split("executing:")[-1], (
            "the execution ended before the second screenshot: the test saw no live motion"
        )
        (tmp_path / "live_1.png").write_bytes(first)
        (tmp_path / "live_2.png").write_bytes(second)
        a, b = _pixels(first), _pixels(second)
        counts = _counts(a), _counts(b)
        for shot in counts:
            # The learned path: red where the spray is off, its magenta sleeve where it is on.
            assert shot["red"] > 100 and shot["magenta"] > 300, counts
            assert shot["red"] + shot["magenta"] > 1500, counts
            assert shot["yellow"] > 100, counts  # its key points
            assert shot["green"] > 100, counts  # the planned motion
            assert shot["workpiece"] > 15_000, counts
            assert shot["robot"] > 3000, counts
        moved = int((np.abs(a - b).sum(axis=-1) > 60).sum())
        assert moved > 1000, f"the robot did not move between the screenshots ({moved} px)"
        run.process.wait(timeout=120)
        assert run.process.returncode == 0, run.text()[-3000:]
    finally:
        if run.process.poll() is None:
            tree += process_tree(run.process.pid)
        kill_tree(tree)
        run.process.wait(timeout=10)
    service_log = (run.data / "service.log").read_text()
    assert "executor.preview_started" in service_log
    assert "preview_failed" not in service_log, service_log[-3000:]
    assert "Traceback" not in service_log, service_log[-3000:]
