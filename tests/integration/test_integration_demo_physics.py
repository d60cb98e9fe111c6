"""``skillcell demo --driver physics``: the whole job on MuJoCo's UR5 under its joint servo, as a
real process tree (service, control process, sim-tracker, ``skillcell driver physics``) over
Zenoh on loopback. The one slow test of the drivers (about a minute; 5 demos, tracker x20).
"""

from __future__ import annotations

import pytest
from _demo_support import DEMOS, run_showcase
from test_integration_demo import processes_naming

pytestmark = pytest.mark.integration


def test_demo_records_learns_and_executes_painting_on_the_physics_robot(tmp_path):
    data = tmp_path / "data"
    summary = run_showcase(data, 600.0, "--driver", "physics")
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
