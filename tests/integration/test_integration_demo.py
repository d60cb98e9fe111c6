"""The main job, ``skillcell demo``, end to end as a user runs it (shorter: 5 demos, tracker x20;
one run shared with the process-signal test, tests/integration/conftest.py).

Real processes (service, sim-tracker, sim-robot, the control process) over Zenoh on loopback,
SQLite in a temporary data folder, no browser and no preview hold.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from _demo_support import DEMOS, run_showcase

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


def test_a_second_demo_run_learns_a_fresh_skill_without_copies(finished_demo, tmp_path):
    """Run again into the first run's data folder (a copy): the second run must not learn the
    first one's copies."""
    data = tmp_path / "data"
    shutil.copytree(finished_demo.data, data)
    summaries = [finished_demo.summary, run_showcase(data)]
    first, second = summaries
    assert first["skill"] == "painting" and first["skill_note"] == ""
    assert second["skill"] == "painting-2"
    assert "fresh skill 'painting-2'" in second["skill_note"]
    assert f"has {DEMOS} demonstrations from an earlier run" in second["skill_note"]
    assert first["n_demos"] == second["n_demos"] == DEMOS
    store = Store(data / "skillcell.sqlite")
    try:
        for summary in summaries:
            record = store.get_skill(summary["skill"])
            assert len(record.demo_ids) == DEMOS
            samples = [store.demo_samples(i)[:, 1:4] for i in record.demo_ids]  # x, y, z
            for i in range(len(samples)):
                for j in range(i + 1, len(samples)):
                    same_shape = samples[i].shape == samples[j].shape
                    assert not (same_shape and np.array_equal(samples[i], samples[j])), (
                        f"skill {summary['skill']}: demos {record.demo_ids[i]} and "
                        f"{record.demo_ids[j]} are copies"
                    )
    finally:
        store.close()
