"""The live preview of an execution, through the product: ``skillcell demo`` and a real browser.

The shared demo run (tests/integration/conftest.py) runs as a user runs it (service, control
process, sim-robot, sim-tracker, meshcat server: real processes on loopback). During the
execution headless Debian chromium opened the preview URL the demo printed (late: the scene was
drawn before it connected) and took two screenshots 3 s apart: the learned path (red, in a
magenta sleeve where the spray is on), the workpiece and the robot are drawn, and the robot
moves between them. The service's log must hold no preview failure.
"""

from __future__ import annotations

import numpy as np
import pytest

from chromium import path_red, process_magenta, screenshot_pixels

pytestmark = [pytest.mark.integration, pytest.mark.browser]


def _counts(pixels: np.ndarray) -> dict[str, int]:
    r, g, b = pixels[..., 0], pixels[..., 1], pixels[..., 2]
    grey = (np.abs(r - g) < 25) & (np.abs(g - b) < 25)
    return {
        "red": int(path_red(pixels).sum()),  # the learned path
        "magenta": int(process_magenta(pixels).sum()),  # ... where the spray is on
        "green": int(((g > 120) & (r < 100) & (b < 110)).sum()),  # the planned motion
        "yellow": int(((r > 200) & (g > 140) & (b < 60)).sum()),  # key points
        "workpiece": int((grey & (r > 160) & (r < 215)).sum()),  # light grey panel
        # The UR5 in its own colours: blue links, dark grey joints.
        "robot": int(((grey & (r < 110)) | ((b > r + 15) & (r < 120) & (g < 150))).sum()),
    }


def test_live_preview_shows_the_scene_and_the_robot_moving(finished_demo, tmp_path):
    assert finished_demo.executing_after_screenshots, (
        "the execution ended before the second screenshot: the test saw no live motion"
    )
    first, second = finished_demo.screenshots
    (tmp_path / "live_1.png").write_bytes(first)
    (tmp_path / "live_2.png").write_bytes(second)
    a, b = screenshot_pixels(first), screenshot_pixels(second)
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
    service_log = (finished_demo.data / "service.log").read_text()
    assert "executor.preview_started" in service_log
    assert "preview_failed" not in service_log, service_log[-3000:]
    assert "Traceback" not in service_log, service_log[-3000:]
