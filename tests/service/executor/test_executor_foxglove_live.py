"""The live view's configuration: off by default, loopback, read-only; bad values refused with
the reason. Its streams are checked from outside in tests/integration/test_integration_foxglove.py
(a real cell, the npm @foxglove/ws-protocol client)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from skillcell.service.executor.foxglove_live import FoxgloveLive
from skillcell.service.node.config import Config, ConfigError, from_dict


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
