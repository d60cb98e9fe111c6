"""The live view's configuration: off by default, loopback, read-only; bad values refused with
the reason. Its streams are checked from outside in tests/integration/test_integration_foxglove.py
(a real cell, the npm @foxglove/ws-protocol client)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from harness.processes import poll_until
from skillcell.proto import skillcell_pb2 as pb
from skillcell.robot.model import RobotModel
from skillcell.service.executor.foxglove_live import FoxgloveLive
from skillcell.service.node.config import Config, ConfigError, from_dict
from skillcell.service.storage.store import Store


def test_the_live_view_is_off_loopback_and_read_only_by_default():
    section = Config().foxglove
    assert (section.enabled, section.host, section.port, section.services) == (
        False, "127.0.0.1", 8765, [],
    )  # fmt: skip
    live = FoxgloveLive()
    live.start(SimpleNamespace(config=Config()))  # disabled: no server, no subscriber
    assert live.port == 0
    live.close()


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"services": ["stop", "estop"]}, r"foxglove.services: unknown \['estop'\]"),
        ({"port": 0}, "foxglove.port must be a TCP port"),
        ({"rate_hz": -1.0}, "foxglove.rate_hz must be >= 0"),
        ({"record_rate_hz": float("nan")}, "foxglove.record_rate_hz must be >= 0"),
        ({"colour": "red"}, "colour"),
    ],
)
def test_a_bad_foxglove_section_is_refused_with_the_reason(values, message):
    with pytest.raises(ConfigError, match=message):
        from_dict({"foxglove": values})


def test_services_are_taken_as_configured():
    config = from_dict({"foxglove": {"enabled": True, "services": ["stop", "pause", "resume"]}})
    assert config.foxglove.services == ["stop", "pause", "resume"]


def test_a_state_it_cannot_draw_is_said_and_the_view_goes_on(tmp_path):
    """A real server on an ephemeral loopback port; the Zenoh side replaced by its callbacks."""
    config = Config()
    config.service.data_dir = str(tmp_path)
    config.foxglove.enabled, config.foxglove.port, config.foxglove.rate_hz = True, 0, 0.0
    callbacks: dict[str, object] = {}
    warnings: list[tuple] = []
    store = Store(tmp_path / "s.sqlite")
    ctx = SimpleNamespace(
        config=config, keys=config.keys, store=store,
        events=SimpleNamespace(warning=lambda *a, **k: warnings.append(a),
                               error=lambda *a, **k: warnings.append(a)),
        declare_subscriber=lambda key, handler, **_: callbacks.__setitem__(key, handler),
    )  # fmt: skip
    live = FoxgloveLive()
    try:
        live.start(ctx)
        assert live.port > 0
        on_state = callbacks[config.keys.robot_state]
        bad = pb.JointState(joint_names=["elbow_joint"], q=[0.1])
        good = pb.JointState(joint_names=RobotModel.load("ur5").joint_names, q=[0.0] * 6)
        for state in (bad, good, bad):
            on_state(SimpleNamespace(payload=SimpleNamespace(to_bytes=state.SerializeToString)))
        assert poll_until(lambda: live.n_logged == 3, 10.0)
        assert live.n_not_drawn == 2
        (warning,) = warnings  # the second held back (one per 5 s)
        assert warning[1] == "foxglove.not_drawn" and "lacks joints" in warning[2]
    finally:
        live.close()
        store.close()
