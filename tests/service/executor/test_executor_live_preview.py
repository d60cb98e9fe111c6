"""The executor's preview reports every failure (log and Event with its traceback), never stops."""

from __future__ import annotations

import time

import numpy as np
import pytest

from skillcell.learning.skill import GeneralizedTrajectory
from skillcell.learning.synthetic import generate
from skillcell.robot.model import RobotModel
from skillcell.service.executor.live_preview import PREVIEW_FAILED, open_preview
from skillcell.service.node.config import Config
from skillcell.service.node.zenoh_config import free_port


class RecordingEvents:
    """Stands in for EventPublisher: keeps what was published."""

    def __init__(self) -> None:
        self.published: list[tuple[str, str, str, dict]] = []

    def _add(self, level: str, source, kind, message, details=None, **more) -> None:
        self.published.append((level, kind, message, {**(details or {}), **more}))

    def info(self, *args, **kwargs) -> None:
        self._add("info", *args, **kwargs)

    def warning(self, *args, **kwargs) -> None:
        self._add("warning", *args, **kwargs)

    def error(self, *args, **kwargs) -> None:
        self._add("error", *args, **kwargs)


def _config() -> Config:
    config = Config()
    config.preview.port = free_port()  # 7000 may be taken on a shared machine
    return config


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.load("ur5")


def _scene():
    task = generate("painting", n_demos=2)
    d = task.intended
    trajectory = GeneralizedTrajectory(
        d.times, d.positions, d.orientations, d.times[::150], d.positions[::150]
    )
    return task.demos, trajectory


def test_a_failing_step_is_reported_with_its_traceback_and_the_rest_is_drawn(robot, caplog):
    events = RecordingEvents()
    preview = open_preview(robot, _config(), events, "executor")
    assert preview is not None
    try:
        demos, trajectory = _scene()
        planned = np.linspace(robot.home, robot.home + 0.2, 50)
        preview.show_execution("painting", demos, trajectory, planned)
        assert preview.failures == 0 and not [e for e in events.published if e[0] == "error"]
        # A plan of the wrong shape: that step fails, is told, the others are drawn.
        preview.show_execution("painting", demos, trajectory, planned[:, :3])
        failed = [e for e in events.published if e[1] == PREVIEW_FAILED]
        assert len(failed) == 1 and preview.failures == 1
        level, _kind, message, details = failed[0]
        assert level == "error" and "drawing the planned motion" in message
        assert "Traceback" in details["traceback"] and "ValueError" in details["traceback"]
        assert "drawing the planned motion failed" in caplog.text
    finally:
        preview.close()


def test_a_failing_live_redraw_is_reported_and_following_goes_on(robot):
    events = RecordingEvents()
    preview = open_preview(robot, _config(), events, "executor")
    assert preview is not None
    try:
        calls = []
        real_display = preview.preview._viz.display

        def broken_once(q):
            calls.append(q)
            if len(calls) == 1:
                raise RuntimeError("viewer lost")
            real_display(q)

        preview.preview._viz.display = broken_once
        preview.follow(robot.home)
        deadline = time.monotonic() + 5
        while not [e for e in events.published if e[1] == PREVIEW_FAILED]:
            assert time.monotonic() < deadline, "the failed redraw was not reported"
            time.sleep(0.02)
        assert preview.preview.follow_errors == 1
        preview.follow(robot.home + 0.1)  # the follow thread is still alive and draws
        while preview.preview.follow_drawn == 0:
            assert time.monotonic() < deadline, "following stopped after a failed redraw"
            time.sleep(0.02)
        failed = [e for e in events.published if e[1] == PREVIEW_FAILED]
        assert "RuntimeError: viewer lost" in failed[0][3]["traceback"]
    finally:
        preview.close()
