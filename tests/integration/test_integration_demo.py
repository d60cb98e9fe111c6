"""The main job, ``skillcell demo``, end to end as a user runs it (shorter: 5 demos, tracker x20;
one run shared with the process-signal test, tests/integration/conftest.py).

Real processes (service, sim-tracker, sim-robot, the control process) over Zenoh on loopback,
SQLite in a temporary data folder, no browser and no preview hold.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from _demo_support import DEMOS

from skillcell.service.storage.store import Store

pytestmark = pytest.mark.integration

RATE_HZ = 500.0  # the default control rate


def test_demo_records_learns_executes_and_leaves_nothing_running(finished_demo):
    data, summary = finished_demo.data, finished_demo.summary
    assert summary["ok"] is True
    assert summary["outcome"] == "finished", summary["outcome_reason"]
    assert summary["limit_violations"] == 0 and summary["sequence_gaps"] == 0
    assert summary["n_demos"] == DEMOS and len(summary["crf_per_demo"]) == DEMOS
    assert summary["crf_mean"] > summary["hmm_mean"]  # the method beats its baseline
    assert summary["n_keypoints"] > 0
    # Every setpoint of the planned motion reached the demo's subscriber, none lost.
    assert summary["setpoints_received"] == pytest.approx(
        summary["planned_duration"] * RATE_HZ, abs=3
    )
    assert summary["executed_duration"] == pytest.approx(summary["planned_duration"], abs=0.05)
    scheduler = summary["control_scheduler"]
    assert scheduler == "SCHED_FIFO 40" or scheduler.startswith("SCHED_OTHER (")
    # The learned skill and its demonstrations are in the data folder's store.
    store = Store(data / "skillcell.sqlite")
    try:
        assert store.get_skill("painting").version == summary["version"] == 1
        assert store.counts()[0] == DEMOS
    finally:
        store.close()
    # No process of the demo outlives it (they all name the demo's config).
    assert processes_naming(str(data / "demo.toml")) == []


def processes_naming(text: str) -> list[str]:
    """Command lines of the running processes that contain ``text``."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                line = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:  # gone meanwhile
                continue
            if text in line:
                found.append(line)
    return found
