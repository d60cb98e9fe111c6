"""The executor's preview: the robot/ meshcat preview, opened where the configuration says.

A preview bound to anything but loopback is reachable from the network without authentication:
the Event that announces it is then a warning.

:class:`ExecutionPreview` is what the executor draws through: for each execution the workpiece
of the skill's task, its demonstrations, the learned path with its key points and the planned
motion, then the live robot: the measured one (the driver's newest JointState the executor
trusts, handed over with each setpoint it draws) and the planned one (the setpoints) beside it
where they differ.
Before any state arrives the robot follows the setpoints. The preview is optional, so a failure in
it never stops an execution; but it is never silent either: each failure goes to the log with
its traceback and to an ``executor.preview_failed`` error Event carrying the traceback (live
redraws: at most one Event a second, with the count held back).
"""

from __future__ import annotations

import ipaddress
import logging
import socket
import traceback
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from skillcell.service.node.config import Config
from skillcell.service.node.events import EventPublisher, RateLimiter

if TYPE_CHECKING:
    from skillcell.learning.demonstration import Demonstration
    from skillcell.learning.skill import GeneralizedTrajectory
    from skillcell.robot.calibration import CellCalibration
    from skillcell.robot.model import RobotModel
    from skillcell.robot.preview import Preview

PREVIEW_FAILED = "executor.preview_failed"

log = logging.getLogger("skillcell")


def open_preview(
    robot: RobotModel,
    config: Config,
    events: EventPublisher,
    source: str,
    calibration: CellCalibration | None = None,
) -> ExecutionPreview | None:
    """The meshcat preview from robot/ (bound to the configured host), or None without it.

    ``source`` names the component in the Events that say where the preview is (or why not).
    """
    try:
        from skillcell.robot.preview import Preview
    except ImportError:
        events.warning(
            source,
            "executor.preview_unavailable",
            "robot.preview is not available: running without a preview",
        )
        return None
    reporter = _Reporter(events, source)
    try:
        preview = Preview(
            robot,
            calibration,
            host=config.preview.host,
            port=config.preview.port,
            on_error=reporter.follow_failed,
        )
    except Exception as error:  # the preview is optional: never fail the service for it
        log.warning("preview not started", exc_info=error)
        events.warning(
            source,
            "executor.preview_unavailable",
            f"preview not started: {error}",
            traceback=_traceback(error),
        )
        return None
    host = config.preview.host
    try:
        loopback = ipaddress.ip_address(socket.gethostbyname(host)).is_loopback
    except (OSError, ValueError):
        loopback = False
    if loopback:
        message = f"preview at {preview.url} (bound to {host}: this machine only)"
        events.info(source, "executor.preview_started", message, url=preview.url, host=host)
        log.info(message)
    else:
        message = (
            f"preview at {preview.url} is bound to {host}: reachable from the network, "
            "without authentication"
        )
        events.warning(source, "executor.preview_started", message, url=preview.url, host=host)
        log.warning(message)
    return ExecutionPreview(preview, reporter)


class _Reporter:
    """Failures of the preview to the log and to error Events with their traceback."""

    def __init__(self, events: EventPublisher, source: str) -> None:
        self.events = events
        self.source = source
        self.failures = 0
        self._limiter = RateLimiter(1.0)

    def failed(self, what: str, error: BaseException, *, limited: bool = False) -> None:
        self.failures += 1
        log.error("preview: %s failed", what, exc_info=error)
        held = 0
        if limited:
            allowed, held = self._limiter.allow(what)
            if not allowed:
                return
        self.events.error(
            self.source,
            PREVIEW_FAILED,
            f"preview: {what} failed: {type(error).__name__}: {error}",
            step=what,
            traceback=_traceback(error),
            not_reported_since_last=held,
        )

    def follow_failed(self, error: BaseException) -> None:
        """From the preview's follow thread: a live redraw failed."""
        self.failed("drawing the live robot", error, limited=True)


def _traceback(error: BaseException) -> str:
    return "".join(traceback.format_exception(error))


class ExecutionPreview:
    """What the executor shows of an execution, every failure reported (see the module)."""

    def __init__(
        self,
        preview: Preview,
        reporter: _Reporter,
    ) -> None:
        self.preview = preview
        self._reporter = reporter

    @property
    def url(self) -> str:
        return self.preview.url

    def failed(self, what: str, error: BaseException) -> None:
        """Report a failure of a preview step done elsewhere (log and Event, traceback)."""
        self._reporter.failed(what, error)

    @property
    def failures(self) -> int:
        """Failures reported so far (drawing, live redraws, closing)."""
        return self._reporter.failures

    def show_execution(
        self,
        task: str,
        demonstrations: Sequence[Demonstration],
        trajectory: GeneralizedTrajectory,
        planned_q: np.ndarray,
    ) -> None:
        """The scene of one execution: workpiece, demos, learned path and key points, plan.

        Parameters
        ----------
        task : str
            The skill's task; its workpiece is drawn when it is a known one.
        demonstrations : sequence of Demonstration
            The demos the skill was learned from.
        trajectory : GeneralizedTrajectory
            The learned path (red tube) with its key points.
        planned_q : array, shape (n_samples, n_joints)
            The planned joint motion, approach then skill.
        """
        from skillcell.robot.preview import Workpiece

        preview = self.preview
        steps = [
            ("drawing the demonstrations", lambda: preview.show_demonstrations(demonstrations)),
            ("drawing the learned path", lambda: preview.show_trajectory(trajectory)),
            ("drawing the planned motion", lambda: preview.show_planned_motion(planned_q)),
        ]
        try:
            workpiece = Workpiece.for_task(task)
        except ValueError:
            workpiece = None  # a task without a known workpiece: nothing to draw, not an error
        if workpiece is not None:
            steps.insert(0, ("drawing the workpiece", lambda: preview.show_workpiece(workpiece)))
        for what, step in steps:
            try:
                step()
            except Exception as error:  # optional: the execution goes on, the failure is told
                self._reporter.failed(what, error)

    def follow(self, q: np.ndarray, measured: np.ndarray | None = None) -> None:
        """A live setpoint, the planned robot, and the robot's ``measured`` joints where known
        (never blocks; failures of the redraw come from its thread)."""
        try:
            if measured is not None:
                self.preview.follow_measured(measured)
            self.preview.follow(q)
        except Exception as error:  # optional: reported, the setpoints go on
            self._reporter.failed("following the setpoints", error, limited=True)

    def close(self) -> None:
        try:
            self.preview.close()
        except Exception as error:  # at shutdown: told, the rest still closes
            self._reporter.failed("closing the preview", error)
