"""``skillcell demo --driver physics``, run a second time into the first run's data folder: the
whole job on MuJoCo's UR5 under its joint servo, as a real process tree (service, control
process, sim-tracker, ``skillcell driver physics``) over Zenoh on loopback, and a second run
that must learn a fresh skill from fresh demonstrations, not the first run's copies. One run
checks both (a demo run is the suite's slowest step: about a minute; 5 demos, tracker x20).
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from _demo_support import DEMOS, FinishedDemo, run_showcase
from test_integration_demo import processes_naming

from skillcell.service.storage.store import Store

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def second_run(finished_demo: FinishedDemo, tmp_path_factory: pytest.TempPathFactory):
    """The shared demo run's data folder, copied, and a ``--driver physics`` run into it."""
    data = tmp_path_factory.mktemp("second_run") / "data"
    shutil.copytree(finished_demo.data, data)
    return data, run_showcase(data, 600.0, "--driver", "physics")


def test_demo_records_learns_and_executes_painting_on_the_physics_robot(second_run):
    data, summary = second_run
    assert summary["driver"] == "physics"
    assert summary["outcome"] == "finished", summary["outcome_reason"]
    assert summary["ok"] is True  # no limit violation, no sequence gap
    assert summary["n_demos"] == DEMOS and summary["n_keypoints"] > 0
    # The driver's own figures: MuJoCo's joints behind their setpoints (a cycle late on a loaded
    # machine leaves them behind by its lateness: 66 mrad seen at load 18), the TCP off the path.
    assert 0 < summary["driver_tracking_error_rad"] < 0.2
    deviation = summary["tcp_deviation_mm"]
    assert 0 < deviation["p50"] <= deviation["p99"] <= deviation["max"]
    assert deviation["p99"] <= 0.5
    assert summary["torque_saturated_steps"] >= 0
    # The process switches landed where the measured robot was, within the goal.
    executed = [e for e in summary["switching_errors_mm"] if e is not None]
    assert executed and max(abs(e) for e in executed) <= 5.0
    assert processes_naming(str(data / "demo.toml")) == []


def test_a_second_demo_run_learns_a_fresh_skill_without_copies(finished_demo, second_run):
    """The second run into the first run's data folder must not learn the first one's copies."""
    data, second = second_run
    first = finished_demo.summary
    assert first["skill"] == "painting" and first["skill_note"] == ""
    assert second["skill"] == "painting-2"
    assert "fresh skill 'painting-2'" in second["skill_note"]
    assert f"has {DEMOS} demonstrations from an earlier run" in second["skill_note"]
    assert first["n_demos"] == second["n_demos"] == DEMOS
    store = Store(data / "skillcell.sqlite")
    try:
        for summary in (first, second):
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
