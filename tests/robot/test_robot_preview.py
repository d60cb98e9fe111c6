"""The meshcat preview in a real headless chromium: the robot (in its own colours, shaded), the
red path and, where the process signal is on, its magenta sleeve are drawn; the planned robot
appears beside the measured one where they differ."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from playwright.sync_api import sync_playwright

from chromium import CHROMIUM, FLAGS, path_red, process_magenta, screenshot_pixels
from skillcell.learning.skill import GeneralizedTrajectory, ProcessProfile
from skillcell.learning.synthetic import generate
from skillcell.robot.model import RobotModel
from skillcell.robot.preview import Preview

pytestmark = pytest.mark.browser


def _trajectory() -> GeneralizedTrajectory:
    d = generate("painting", n_demos=1).intended
    return GeneralizedTrajectory(
        d.times, d.positions, d.orientations, d.times[::150], d.positions[::150]
    )


def _with_process(trajectory: GeneralizedTrajectory) -> GeneralizedTrajectory:
    """The trajectory with its process on over the middle half of its time."""
    t = trajectory.times
    on, off = t[0] + 0.25 * (t[-1] - t[0]), t[0] + 0.75 * (t[-1] - t[0])
    level = ((t >= on) & (t < off)).astype(float)
    process = ProcessProfile(
        np.array([on, off]), np.array([True, False]), level, np.zeros(2), np.zeros(2),
        np.array([1, 1]), 1,
    )  # fmt: skip
    return GeneralizedTrajectory(
        t, trajectory.positions, trajectory.orientations, trajectory.keypoint_times,
        trajectory.keypoint_positions, process=process,
    )  # fmt: skip


def _counts(png: bytes) -> tuple[int, int, int]:
    """(red-ish, magenta-ish, non-background pixels) of a screenshot on the white background."""
    pixels = screenshot_pixels(png)  # meshcat's "Open Controls" bar painted white
    drawn = np.abs(pixels - 255).sum(axis=-1) > 30
    return int(path_red(pixels).sum()), int(process_magenta(pixels).sum()), int(drawn.sum())


def _ghost_green(png: bytes) -> int:
    """Pixels of the planned robot's translucent green."""
    pixels = screenshot_pixels(png)
    r, g, b = pixels[..., 0], pixels[..., 1], pixels[..., 2]
    return int(((g > r + 40) & (g > b + 20)).sum())


def _robot_pixels(empty: bytes, robot: bytes) -> np.ndarray:
    """RGB of the pixels the robot changed, shape (n, 3)."""
    before, after = screenshot_pixels(empty), screenshot_pixels(robot)
    changed = np.abs(after.astype(int) - before.astype(int)).sum(axis=-1) > 30
    return after[changed][:, :3].astype(int)


def _screenshot(browser, html_path) -> bytes:
    page = browser.new_page(viewport={"width": 900, "height": 700})
    page.goto(html_path.as_uri())
    page.wait_for_selector("canvas", timeout=30_000)
    # The scene is decoded and drawn over a few frames: wait until the picture settles.
    previous, shot = b"", b""
    for _ in range(20):
        page.wait_for_timeout(500)
        shot = page.screenshot()
        if shot == previous:
            break
        previous = shot
    page.close()
    return shot


def test_preview_draws_robot_and_red_path_in_a_real_browser(tmp_path):
    robot = RobotModel.load("ur5")
    trajectory = _trajectory()
    with Preview(robot) as preview:
        assert preview.url.startswith("http://127.0.0.1:")
        # The web server answers on loopback.
        port = int(preview.url.split(":")[2].split("/")[0])
        with socket.create_connection(("127.0.0.1", port), timeout=5):
            pass
        preview.show_workpiece("painting")
        preview.display(robot.home)
        scenes = {}
        preview.viewer["robot"].set_property("visible", False)
        scenes["empty"] = preview.static_html()
        preview.viewer["robot"].set_property("visible", True)
        scenes["robot"] = preview.static_html()
        preview.show_trajectory(trajectory)
        scenes["robot_and_path"] = preview.static_html()
        preview.show_trajectory(_with_process(trajectory))
        scenes["path_with_process"] = preview.static_html()
        preview.show_trajectory(trajectory)
        # follow() returns at once even when called far faster than the redraw rate.
        t0 = time.perf_counter()
        for k in range(500):
            preview.follow(robot.home + 0.001 * k)
        assert time.perf_counter() - t0 < 0.1
        deadline = time.monotonic() + 5.0
        while preview.follow_drawn == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert 1 <= preview.follow_drawn < 500  # drawn, and intermediate values dropped
        # A measured robot at home, its setpoint elsewhere: the planned one drawn beside it.
        drawn = preview.follow_drawn
        preview.follow_measured(robot.home)
        preview.follow(robot.home + np.array([0.0, 0.4, -0.4, 0.0, 0.0, 0.0]))
        deadline = time.monotonic() + 5.0
        while preview.follow_drawn == drawn and time.monotonic() < deadline:
            time.sleep(0.05)
        scenes["planned_apart"] = preview.static_html()
        pid = preview.server_pid
    assert preview._process.poll() is not None, f"meshcat server {pid} still running"

    paths = {}
    for name, html in scenes.items():
        paths[name] = tmp_path / f"{name}.html"
        paths[name].write_text(html)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
        try:
            shots = {name: _screenshot(browser, path) for name, path in paths.items()}
        finally:
            browser.close()
    for name in ("robot_and_path", "path_with_process"):  # to look at after a failure
        (tmp_path / f"{name}.png").write_bytes(shots[name])
    counts = {name: _counts(png) for name, png in shots.items()}
    red_empty, magenta_empty, drawn_empty = counts["empty"]
    red_robot, magenta_robot, drawn_robot = counts["robot"]
    red_path, magenta_path, drawn_path = counts["robot_and_path"]
    red_process, magenta_process, _ = counts["path_with_process"]
    # The robot adds many drawn pixels over the workpiece-only scene, none of them red.
    assert drawn_robot > drawn_empty + 3000, counts
    assert red_robot < 50 and red_empty < 50, counts
    # The robot in the model's own colours, shaded: UR's blue on most of it, and lit (a range
    # of brightness), never the black silhouette it was (its STLs carry zero normals).
    robot_pixels = _robot_pixels(shots["empty"], shots["robot"])
    assert len(robot_pixels) > 3000
    brightness = robot_pixels.max(axis=1)
    blue = (robot_pixels[:, 2] > robot_pixels[:, 0] + 15) & (brightness > 50)
    assert np.mean(brightness < 30) < 0.2, np.percentile(brightness, [10, 50, 90])
    assert np.mean(blue) > 0.5, np.mean(blue)
    assert np.percentile(brightness, 90) - np.percentile(brightness, 10) > 20  # shading
    # The planned robot, translucent green, only where it is apart from the measured one.
    assert _ghost_green(shots["robot"]) < 50
    assert _ghost_green(shots["planned_apart"]) > 1000
    # The learned path adds a red tube.
    assert red_path > red_robot + 500, counts
    assert drawn_path > drawn_robot, counts
    # Without a process signal nothing is magenta; with one on over half the time a magenta
    # sleeve covers that part of the tube, and the red shows where it is off.
    assert max(magenta_empty, magenta_robot, magenta_path) < 50, counts
    assert magenta_process > 500, counts
    assert red_robot + 300 < red_process < red_path - 300, counts
