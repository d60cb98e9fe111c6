"""The session configs of service/node/zenoh_config.py, checked on real Zenoh sessions on
loopback."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import zenoh

from skillcell.service.node.config import ZenohSection
from skillcell.service.node.zenoh_config import (
    client_config,
    free_port,
    service_config,
    worker_config,
)


def test_worker_config_is_a_zenoh_client_without_listener_or_access_control():
    settings = ZenohSection(listen=["tcp/127.0.0.1:7447"])
    conf = worker_config(settings, ["tcp/127.0.0.1:9999"], timeout_s=2.5)
    assert json.loads(conf.get_json("listen/endpoints")) == []
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9999"]
    assert json.loads(conf.get_json("connect/timeout_ms")) == 2500
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("access_control/enabled")) is False
    # Without connect endpoints it connects where a client would: the service's listener.
    default = worker_config(settings)
    assert json.loads(default.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]


def test_a_worker_reaches_a_client_that_only_knows_the_service():
    """A client command (a peer with no listener) connected only to the service receives what
    a worker publishes: the service routes for the worker, its client."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = ZenohSection(listen=[endpoint])
    received = threading.Event()
    with (
        zenoh.open(service_config(settings)),
        zenoh.open(client_config(settings, timeout_s=5.0)) as client,
    ):
        client.declare_subscriber("test/worker/stream", lambda _sample: received.set())
        with zenoh.open(worker_config(settings, timeout_s=5.0)) as worker:
            publisher = worker.declare_publisher("test/worker/stream")
            deadline = time.monotonic() + 10.0
            while not received.is_set() and time.monotonic() < deadline:
                publisher.put(b"x")
                received.wait(0.1)
    assert received.is_set(), "the client never received the worker's samples"


def test_client_connects_where_its_config_file_says(tmp_path: Path):
    """A device's json5 names its service's endpoint; the default listen must not replace it."""
    device = tmp_path / "device.json5"
    device.write_text('{ connect: { endpoints: ["tcp/127.0.0.1:17471"] } }')
    conf = client_config(ZenohSection(config_file=str(device)))
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:17471"]
    # The command line still wins.
    conf = client_config(ZenohSection(config_file=str(device)), connect=["tcp/127.0.0.1:9"])
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:9"]


def test_a_listener_beyond_loopback_without_tls_or_access_control_is_warned_about():
    """Issue 25: what serve warns about at start and in status (no socket is opened here)."""
    from skillcell.service.node.zenoh_config import exposure_warning, service_config

    def warning(*listen: str, **zenoh_options) -> str:
        return exposure_warning(service_config(ZenohSection(listen=list(listen), **zenoh_options)))

    assert warning("tcp/127.0.0.1:7447") == ""
    assert warning("tcp/[::1]:7447") == ""
    assert "tcp/0.0.0.0:7447" in warning("tcp/127.0.0.1:7448", "tcp/0.0.0.0:7447")
    assert "without TLS or access control" in warning("tcp/192.168.1.20:7447")
    assert warning("tls/0.0.0.0:7447") == ""
