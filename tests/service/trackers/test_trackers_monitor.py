"""The tracker monitor over the real service: the bridges' statuses it keeps are bounded.

Any session may publish on ``<prefix>/tracker/<name>/status``: a status per new name was kept for
ever (issue 25: nothing a client sends may grow the service's memory without bound).
"""

from __future__ import annotations

import time
from pathlib import Path

import zenoh

from harness.running import running_service
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.trackers.monitor import MAX_BRIDGES, TrackerMonitor


def test_at_most_max_bridges_are_kept_the_newest_shown_the_rest_counted(tmp_path: Path):
    n = 3 * MAX_BRIDGES
    with running_service(tmp_path, [TrackerMonitor]) as cell:
        keys = cell.ctx.keys
        for k in range(n):
            status = pb.ComponentStatus(name=f"tracker b{k}", details={"state": "ok"})
            cell.session.put(
                keys.tracker_status(f"b{k}"),
                status.SerializeToString(),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
        deadline = time.monotonic() + 10
        while True:  # the last one published is the last one to arrive
            names = [c.name for c in cell.client.status().components]
            if f"tracker b{n - 1}" in names or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        own = [dict(c.details) for c in cell.client.status().components if c.name == "trackers"]
    shown = [name for name in names if name.startswith("tracker b")]
    assert len(shown) == MAX_BRIDGES
    assert shown == [f"tracker b{k}" for k in range(n - MAX_BRIDGES, n)]  # the newest
    assert own == [{"forgotten_bridges": str(n - MAX_BRIDGES)}]
