"""Component: the tracker bridges' status in the service's own (``skillcell status``).

Each bridge (:mod:`skillcell.service.trackers.bridge`) publishes a ``ComponentStatus`` on
``<prefix>/tracker/<bridge>/status`` every ``status_interval_s``; the monitor keeps the last one
per bridge and adds it to ``ServiceStatus.components`` with its age, marked ``stale`` when no
status came for :data:`STALE_AFTER_S` (the bridge stopped, or its link to the service did).
At most :data:`MAX_BRIDGES` are kept: the key is any publisher's to choose, and a status per
new name must not grow the service's memory for ever (issue 25); beyond it the one heard from
longest ago is forgotten, and counted.
"""

from __future__ import annotations

import threading
import time
from typing import TYPE_CHECKING

import zenoh
from google.protobuf.message import DecodeError

from skillcell.proto import skillcell_pb2 as pb

if TYPE_CHECKING:
    from skillcell.service.node.context import ServiceContext

STALE_AFTER_S = 5.0
MAX_BRIDGES = 32  # tracker bridges shown; a cell has a handful


class TrackerMonitor:
    name = "trackers"

    def __init__(self) -> None:
        self._last: dict[str, tuple[float, pb.ComponentStatus]] = {}
        self._lock = threading.Lock()
        self.n_unreadable = 0
        self.n_forgotten = 0

    def start(self, ctx: ServiceContext) -> None:
        ctx.declare_subscriber(ctx.keys.tracker_status_all, self._on_status, source=self.name)

    def close(self) -> None:
        pass

    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            status = pb.ComponentStatus.FromString(sample.payload.to_bytes())
        except DecodeError:
            self.n_unreadable += 1
            return
        with self._lock:
            last = self._last
            last.pop(str(sample.key_expr), None)  # re-inserted: the dict is by last heard
            last[str(sample.key_expr)] = (time.monotonic(), status)
            while len(last) > MAX_BRIDGES:
                del last[next(iter(last))]
                self.n_forgotten += 1

    def contribute_status(self, status: pb.ServiceStatus) -> None:
        now = time.monotonic()
        with self._lock:
            last = sorted(self._last.items())
        for _, (received, reported) in last:
            component = status.components.add()
            component.CopyFrom(reported)
            age = now - received
            component.details["status_age_s"] = f"{age:.1f}"
            if age > STALE_AFTER_S:
                component.details["state"] = "stale"
        if self.n_unreadable or self.n_forgotten:
            own = status.components.add(name=self.name)
            if self.n_unreadable:
                own.details["unreadable_status"] = str(self.n_unreadable)
            if self.n_forgotten:
                own.details["forgotten_bridges"] = str(self.n_forgotten)
