"""The config ``skillcell demo`` writes: read back by the service's own loader."""

from __future__ import annotations

from pathlib import Path

from skillcell.service.node.config import load
from skillcell.service.sim.showcase import ShowcaseOptions, write_config


def test_the_demo_config_turns_the_foxglove_live_view_on_only_when_asked(tmp_path: Path) -> None:
    quiet = load(write_config(ShowcaseOptions(data_dir=tmp_path / "a"), "tcp/127.0.0.1:7500", 7001))
    assert quiet.foxglove.enabled is False
    assert quiet.zenoh.listen == ["tcp/127.0.0.1:7500"] and quiet.preview.port == 7001
    assert quiet.robot.driver_id == "sim"  # the executor follows the demo's driver kind
    options = ShowcaseOptions(data_dir=tmp_path / "b", foxglove_port=8799, driver="physics")
    live = load(write_config(options, "tcp/127.0.0.1:7501", 7002))
    assert live.robot.driver_id == "physics"
    assert live.foxglove.enabled is True and live.foxglove.port == 8799
    assert live.foxglove.host == "127.0.0.1" and live.foxglove.services == []  # read-only
