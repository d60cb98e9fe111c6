"""Events on ``<prefix>/events``: progress, warnings and errors with reasons, also logged."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Mapping

import zenoh

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb

Level = pb.Event.Level

_LOG_LEVELS = {
    pb.Event.DEBUG: logging.DEBUG,
    pb.Event.INFO: logging.INFO,
    pb.Event.WARNING: logging.WARNING,
    pb.Event.ERROR: logging.ERROR,
}

log = logging.getLogger("skillcell")


def make_event(
    level: int, source: str, kind: str, message: str, details: Mapping[str, object] | None = None
) -> pb.Event:
    """An Event with every text cut to a bounded length (:data:`MAX_TEXT`; a traceback to
    :data:`MAX_TRACEBACK`): a client's 10 kB name must not be published or logged whole."""
    event = pb.Event(
        time=time.time(), level=level, source=source, kind=kind, message=cut(message, MAX_TEXT)
    )
    for key, value in (details or {}).items():
        limit = MAX_TRACEBACK if key == "traceback" else MAX_TEXT
        event.details[cut(str(key), 100)] = cut(str(value), limit)
    return event


MAX_TEXT = 1000
MAX_TRACEBACK = 8000


class EventPublisher:
    """Publishes Events on one declared publisher; thread-safe; never raises.

    Every event is also written to the ``skillcell`` logger (stderr in ``serve``).
    """

    def __init__(self, session: zenoh.Session, key: str) -> None:
        self._publisher = session.declare_publisher(
            key,
            encoding=codec.encoding_for(pb.Event),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        self._lock = threading.Lock()
        self._closed = False

    def publish(
        self,
        level: int,
        source: str,
        kind: str,
        message: str,
        details: Mapping[str, object] | None = None,
        **more: object,
    ) -> pb.Event:
        event = make_event(level, source, kind, message, {**(details or {}), **more})
        suffix = " ".join(f"{k}={v}" for k, v in event.details.items())
        log.log(
            _LOG_LEVELS.get(level, logging.INFO),
            "[%s] %s: %s %s",
            source,
            kind,
            event.message,
            suffix,
        )
        with self._lock:
            if self._closed:
                return event
            try:
                self._publisher.put(event.SerializeToString())
            except zenoh.ZError as exc:  # the session is closing: the log line remains
                log.debug("event not published: %s", exc)
        return event

    def info(
        self,
        source: str,
        kind: str,
        message: str,
        details: Mapping[str, object] | None = None,
        **more: object,
    ) -> pb.Event:
        return self.publish(pb.Event.INFO, source, kind, message, details, **more)

    def warning(
        self,
        source: str,
        kind: str,
        message: str,
        details: Mapping[str, object] | None = None,
        **more: object,
    ) -> pb.Event:
        return self.publish(pb.Event.WARNING, source, kind, message, details, **more)

    def error(
        self,
        source: str,
        kind: str,
        message: str,
        details: Mapping[str, object] | None = None,
        **more: object,
    ) -> pb.Event:
        return self.publish(pb.Event.ERROR, source, kind, message, details, **more)

    def close(self) -> None:
        with self._lock:
            if not self._closed:
                self._closed = True
                self._publisher.undeclare()


def cut(text: str, limit: int = 80) -> str:
    """``text`` cut to ``limit`` characters for a log line, an Event or an error reply, with
    its full length said (a 10 kB name must not be logged or published whole)."""
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


class RateLimiter:
    """Lets one event per ``interval_s`` through per key; counts the ones held back."""

    def __init__(self, interval_s: float = 1.0) -> None:
        self._interval = interval_s
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}
        self._lock = threading.Lock()

    def allow(self, key: str) -> tuple[bool, int]:
        """(whether to publish now, how many were held back since the last one)."""
        now = time.monotonic()
        with self._lock:
            last = self._last.get(key)
            if last is not None and now - last < self._interval:
                self._held[key] = self._held.get(key, 0) + 1
                return False, 0
            self._last[key] = now
            return True, self._held.pop(key, 0)
