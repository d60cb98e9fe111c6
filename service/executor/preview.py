"""The executor's preview: the robot/ meshcat preview, opened where the configuration says.

A preview bound to anything but loopback is reachable from the network without authentication:
the Event that announces it is then a warning.
"""

from __future__ import annotations

import ipaddress
import logging
import socket
from typing import TYPE_CHECKING

from skillcell.service.config import Config
from skillcell.service.events import EventPublisher

if TYPE_CHECKING:
    from skillcell.robot.model import RobotModel
    from skillcell.robot.preview import Preview

log = logging.getLogger("skillcell")


def open_preview(
    robot: RobotModel, config: Config, events: EventPublisher, source: str
) -> Preview | None:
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
    try:
        preview = Preview(robot, host=config.preview.host, port=config.preview.port)
    except Exception as error:  # the preview is optional: never fail the service for it
        events.warning(source, "executor.preview_unavailable", f"preview not started: {error}")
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
    return preview
