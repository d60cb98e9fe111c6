"""A secure service never runs deaf or exposed without saying so.

In peer mode ``zenoh.open`` succeeds even when no link comes up; the service must report a
``connect`` endpoint it could not reach (here: a peer whose certificate the cell CA did not
sign), and a client command must fail clearly. The meshcat preview, which has no authentication,
must listen on loopback only. Real `skillcell serve` and client commands, 127.0.0.1, free ports.
"""

from __future__ import annotations

import contextlib
import subprocess
import time
from collections.abc import Iterator

import pytest
from _security_support import (
    Deployment,
    Probe,
    listener,
    make_pki,
    probes,
    skillcell,
    stop,
    wait_for_line,
)

from skillcell.service.node.zenoh_config import free_port

pytestmark = pytest.mark.integration

ROGUE_CERT = {
    "/service.pem": "/rogue-operator1.pem",
    "/service-key.pem": "/rogue-operator1-key.pem",
}


def listening_addresses(port: int) -> set[str]:
    """Local addresses with a TCP socket listening on ``port`` (from /proc/net/tcp, tcp6)."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with contextlib.suppress(FileNotFoundError), open(table) as rows:
            next(rows)
            for row in rows:
                local, state = row.split()[1], row.split()[3]
                address, port_hex = local.split(":")
                if state == "0A" and int(port_hex, 16) == port:  # 0A: LISTEN
                    found.add(address)
    return found


@pytest.fixture(scope="module")
def started(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict]:
    """A rogue peer, and the service told to connect to it, with its preview on."""
    root = tmp_path_factory.mktemp("startup")
    deployment = Deployment(root=root, pki=make_pki(root / "pki"), port=free_port())
    deployment.install()
    rogue_port, preview_port = free_port(), free_port()
    rogue = deployment.config(
        "service-tls.json5", **ROGUE_CERT, **{"127.0.0.1:7447": f"127.0.0.1:{rogue_port}"}
    )
    service_toml = deployment.config(
        "service-mtls.toml", **{"port = 7000": f"port = {preview_port}"}
    )
    log = root / "service.log"
    with probes() as running:
        running.append(Probe(listener(rogue, [], [], seconds=120)))
        running[0].wait_for("ready")
        endpoint = f"tls/127.0.0.1:{rogue_port}"
        service = subprocess.Popen(
            skillcell("serve", "--config", str(service_toml), "--connect", endpoint),
            stdout=log.open("w"), stderr=subprocess.STDOUT,
        )  # fmt: skip
        try:
            wait_for_line(log, "skillcell serve: ready", service, timeout=60)
            yield {
                "deployment": deployment, "log": log, "endpoint": endpoint,
                "preview_port": preview_port, "rogue_probe": running[0],
            }  # fmt: skip
        finally:
            stop(service)


def test_service_reports_a_peer_with_a_bad_certificate(started: dict) -> None:
    text = started["log"].read_text()
    # Reported before the service says it is ready, naming the endpoint; it is not silent.
    warning = f"warning: no link to {started['endpoint']}"
    assert warning in text
    assert text.index(warning) < text.index("skillcell serve: ready")
    assert started["rogue_probe"].named("peers") == [], "the TLS handshake must have failed"


def test_client_with_a_look_alike_certificate_fails_clearly(started: dict) -> None:
    deployment: Deployment = started["deployment"]
    look_alike = deployment.config(
        "operator1-mtls.json5",
        **{
            "/operator1.pem": "/rogue-operator1.pem",
            "/operator1-key.pem": "/rogue-operator1-key.pem",
        },
    )
    toml = deployment.config(
        "operator1-mtls.toml", **{"/etc/skillcell/operator1-mtls.json5": str(look_alike)}
    )
    honest = deployment.etc / "operator1-mtls.toml"
    runs = {
        name: subprocess.Popen(
            skillcell("status", "--config", str(config), "--json"),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for name, config in (("refused", toml), ("accepted", honest))
    }
    results = {}
    for name, process in runs.items():
        out, err = process.communicate(timeout=60)
        results[name] = subprocess.CompletedProcess(process.args, process.returncode, out, err)
    refused, accepted = results["refused"], results["accepted"]
    assert accepted.returncode == 0, accepted.stderr
    assert refused.returncode != 0
    assert "cannot reach the service" in refused.stderr


def test_preview_listens_on_loopback_only(started: dict) -> None:
    port = started["preview_port"]
    deadline = time.monotonic() + 20
    while not listening_addresses(port) and time.monotonic() < deadline:
        time.sleep(0.2)
    # 0100007F is 127.0.0.1 in /proc/net/tcp's byte order; nothing on an all-interfaces address.
    assert listening_addresses(port) == {"0100007F"}, listening_addresses(port)
    # ... and the service says so at start.
    said = f"preview at http://127.0.0.1:{port}/"
    deadline = time.monotonic() + 20
    while said not in started["log"].read_text() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert "(bound to 127.0.0.1: this machine only)" in started["log"].read_text()


def test_status_names_the_preview_address(started: dict) -> None:
    status = subprocess.run(
        skillcell("status", "--config", str(started["deployment"].etc / "operator1-mtls.toml"),
                  "--json"),
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert status.returncode == 0, status.stderr
    assert f"http://127.0.0.1:{started['preview_port']}/" in status.stdout
