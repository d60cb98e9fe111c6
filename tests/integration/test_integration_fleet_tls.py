"""A plant whose router runs mutual TLS and access control: ``skillcell router`` with
configs/fleet/router-mtls-acl.json5, one ``skillcell serve`` cell joining it with
configs/fleet/cell-mtls.json5 through its uplink (``skillcell router`` with
configs/fleet/uplink-mtls.json5), and an operator's and a viewer's client commands through the
router with configs/security/operator1-mtls.json5 and viewer1-mtls.json5 (``--router``).
Certificates are made at run time (tools/make_test_certs.py); 127.0.0.1 only, multicast scouting
off, every process ended by PID.
"""

from __future__ import annotations

import json
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh
from _security_support import REPO, Deployment, make_pki

from harness.plant import store_painting_skill
from harness.processes import ProcessGroup, poll_until, skillcell_argv
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import Keys, fleet_key
from skillcell.service.client.session import ClientError, ServiceClient
from skillcell.service.node.config import load
from skillcell.service.node.zenoh_config import free_port, worker_config
from skillcell.service.storage.store import Store

pytestmark = pytest.mark.integration

FLEET = REPO / "configs" / "fleet"
# The example addresses in configs/fleet/*.json5, rewritten to free loopback ports.
EXAMPLE_ROUTER = "10.10.0.1:7446"
EXAMPLE_CELL = "10.10.1.11:7447"
EXAMPLE_UPLINK = "127.0.0.1:7446"
CONNECT_TIMEOUT_S = 3.0
DENIED_TIMEOUT_S = 20.0  # --timeout of the viewer's commands the router denies


@dataclass
class TlsPlant:
    deployment: Deployment
    router: str  # the router's endpoint, tls/127.0.0.1:PORT
    group: ProcessGroup

    def operator_toml(self, name: str, device: str = "operator1", **replace: str) -> Path:
        """A client's TOML using a variant of ``<device>-mtls.json5`` (``replace`` as in
        :meth:`Deployment.config`)."""
        json5 = self.deployment.config(f"{device}-mtls.json5", **replace)
        toml = self.deployment.root / "run" / f"{name}.toml"
        toml.write_text(
            f'[zenoh]\nconfig_file = "{json5.as_posix()}"\n'
            f"connect_timeout_s = {CONNECT_TIMEOUT_S}\n"
        )
        return toml

    def client(self, toml: Path, *args: str, router: str = "") -> subprocess.CompletedProcess:
        argv = skillcell_argv(*args, "--router", router or self.router, "--config", str(toml))
        return subprocess.run(argv, capture_output=True, text=True, timeout=60, check=False)


def _fleet_config(deployment: Deployment, name: str, ports: dict[str, int]) -> Path:
    text = (FLEET / name).read_text()
    text = text.replace(EXAMPLE_UPLINK, f"127.0.0.1:{ports['uplink']}")
    text = text.replace(EXAMPLE_ROUTER, f"127.0.0.1:{ports['router']}")
    text = text.replace(EXAMPLE_CELL, f"127.0.0.1:{ports['cell']}")
    out = deployment.root / "run" / name
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(deployment.substitute(text))
    return out


@pytest.fixture(scope="module")
def plant(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TlsPlant]:
    root = tmp_path_factory.mktemp("fleet-tls")
    pki = make_pki(root / "pki", devices=("router", "cellA", "operator1", "viewer1"))
    deployment = Deployment(root=root, pki=pki, port=free_port())
    ports = {"router": free_port(), "uplink": free_port(), "cell": free_port()}
    router_json5, uplink_json5, cell_json5 = (
        _fleet_config(deployment, name, ports)
        for name in ("router-mtls-acl.json5", "uplink-mtls.json5", "cell-mtls.json5")
    )
    data = root / "cellA"
    data.mkdir()
    store = Store(data / "skillcell.sqlite")
    store_painting_skill(store, "paint")
    store_painting_skill(store, "scratch")  # deleted through the router by the operator
    store.close()
    cell_toml = root / "cellA.toml"
    cell_toml.write_text(
        f'[service]\ncell = "cellA"\ndata_dir = "{data.as_posix()}"\n'
        f'[zenoh]\nconfig_file = "{cell_json5.as_posix()}"\n'
        "[preview]\nenabled = false\n[learner]\nwarm_up = false\n"
    )
    group = ProcessGroup()
    plant = TlsPlant(deployment, f"tls/127.0.0.1:{ports['router']}", group)
    try:
        router = group.start(
            skillcell_argv("router", "--zenoh-config", str(router_json5)), root / "router.log"
        )
        uplink = group.start(
            skillcell_argv("router", "--zenoh-config", str(uplink_json5)), root / "uplink.log"
        )
        serve = group.start(
            skillcell_argv("serve", "--config", str(cell_toml), "--quiet"), root / "serve.log"
        )
        operator = plant.operator_toml("operator1")

        def joined() -> bool:
            for process, log in (
                (router, "router.log"),
                (uplink, "uplink.log"),
                (serve, "serve.log"),
            ):
                assert process.poll() is None, (root / log).read_text()[-3000:]
            # Joined once its library answers through the router (its liveliness token alone
            # can arrive before the queryables' routes do).
            out = plant.client(
                operator, "skills", "list", "--cell", "*", "--json", "--timeout", "3"
            )
            return out.returncode == 0 and '"cell": "cellA"' in out.stdout

        assert poll_until(joined, 90.0, 0.5), (root / "serve.log").read_text()[-3000:]
        yield plant
    finally:
        group.close()


def test_fleet_queries_through_a_mutual_tls_router(plant: TlsPlant) -> None:
    operator = plant.operator_toml("operator1")
    listing = plant.client(operator, "skills", "list", "--cell", "*", "--json")
    assert listing.returncode == 0, listing.stderr
    assert '"cell": "cellA"' in listing.stdout and '"name": "paint"' in listing.stdout
    status = plant.client(operator, "status", "--cell", "*")
    assert status.returncode == 0, status.stderr
    cell_lines = [line for line in status.stdout.splitlines() if line.startswith("cellA")]
    assert len(cell_lines) == 1 and "alive" in cell_lines[0], status.stdout


def test_the_router_refuses_clients_without_a_plant_certificate(plant: TlsPlant) -> None:
    refused = {
        # Same CN, signed by a CA the plant does not trust.
        "look-alike certificate": plant.operator_toml(
            "look-alike",
            **{
                "/operator1.pem": "/rogue-operator1.pem",
                "/operator1-key.pem": "/rogue-operator1-key.pem",
            },
        ),
        "no certificate": plant.operator_toml(
            "no-certificate", **{"enable_mtls: true,": "enable_mtls: false,"}
        ),
        "wrong ca": plant.operator_toml("wrong-ca", **{"/ca.pem": "/rogue-ca.pem"}),
    }
    for case, toml in refused.items():
        began = time.monotonic()
        out = plant.client(toml, "skills", "list", "--cell", "*", "--json")
        took = time.monotonic() - began
        assert out.returncode == 1, (case, out.stdout, out.stderr)
        assert f"cannot reach the router at {plant.router}" in out.stderr, (case, out.stderr)
        assert "refused handshake" in out.stderr, (case, out.stderr)
        assert out.stdout.strip() == "", (case, out.stdout)
        # Refused within the connect timeout (plus the interpreter's start), not a hang.
        assert took < CONNECT_TIMEOUT_S + 15.0, (case, took)
    # Plain TCP to the TLS-only router is refused as well.
    plain = plant.client(
        plant.operator_toml(
            "plain", **{'protocols: ["tls"]': 'protocols: ["tcp"]'}
        ),
        "status", "--cell", "*",
        router=plant.router.replace("tls/", "tcp/"),
    )  # fmt: skip
    assert plain.returncode == 1 and "cannot reach the router" in plain.stderr, plain.stderr


def _names(listing: subprocess.CompletedProcess) -> set[str]:
    assert listing.returncode == 0, listing.stderr
    return {
        skill["name"] for cell in json.loads(listing.stdout)["cells"] for skill in cell["skills"]
    }


def test_the_router_enforces_roles_by_certificate(plant: TlsPlant) -> None:
    """router-mtls-acl.json5: a viewer reads and nothing more, an operator operates; the cell
    itself has no access control (its links are its uplink's), so the router alone decides."""
    viewer = plant.operator_toml("viewer1", device="viewer1")
    operator = plant.operator_toml("operator1")
    listing = plant.client(viewer, "skills", "list", "--cell", "*", "--json")
    assert {"paint", "scratch"} <= _names(listing), listing.stdout
    assert '"cell": "cellA"' in listing.stdout
    status = plant.client(viewer, "status", "--cell", "*")
    assert status.returncode == 0, status.stderr
    assert any(
        line.startswith("cellA") and "alive" in line for line in status.stdout.splitlines()
    ), status.stdout
    # Destructive commands: the router drops the viewer's query and ends it unanswered at once
    # (Zenoh 1.10), so the command fails well within its timeout, naming what it asked.
    copy_to_b = ("--from", "cellA", "--to", "cellB")
    denied = {
        "skillcell/cellA/skills/scratch": (
            "skills",
            "delete",
            "scratch",
            "--version",
            "1",
            "--cell",
            "cellA",
        ),
        "skillcell/cellA/skills/paint/execute": ("execute", "paint", "--cell", "cellA"),
        "skillcell/cellA/robot/stop": ("stop", "--cell", "cellA"),
        # A copy's first step, reading the source skill, is already an operator's right.
        "skillcell/cellA/skills/paint": ("skills", "copy", "paint", *copy_to_b),
    }
    for key, args in denied.items():
        began = time.monotonic()
        out = plant.client(viewer, *args, "--timeout", str(DENIED_TIMEOUT_S))
        took = time.monotonic() - began
        assert out.returncode == 1 and out.stdout.strip() == "", (args, out.stdout, out.stderr)
        assert f"no reply from {key}: no queryable matched" in out.stderr, out.stderr
        assert "access control, at the service or at the router" in out.stderr, out.stderr
        assert took < DENIED_TIMEOUT_S, (args, took)  # refused, not timed out or hung
    assert "scratch" in _names(plant.client(operator, "skills", "list", "--cell", "*", "--json"))
    # The operator's same commands go through: the delete is done, and its event reaches the
    # viewer's subscription through the router; the execute reaches the cell's executor, which
    # answers (this plant has no robot driver: "rejected: the control loop process is not ready
    # yet" when measured).
    seen: list[pb.Event] = []
    with zenoh.open(worker_config(load(viewer).zenoh, connect=[plant.router])) as session:
        session.declare_subscriber(
            fleet_key("events"), lambda s: seen.append(pb.Event.FromString(s.payload.to_bytes()))
        )
        time.sleep(1.0)  # the subscription's declaration reaches the cell
        deleted = plant.client(
            operator, "skills", "delete", "scratch", "--version", "1", "--cell", "cellA"
        )
        assert deleted.returncode == 0, deleted.stderr
        assert poll_until(lambda: any(e.kind == "skill.deleted" for e in seen), 10.0, 0.1), seen
    assert "scratch" not in _names(
        plant.client(operator, "skills", "list", "--cell", "*", "--json")
    )
    executed = plant.client(operator, "execute", "paint", "--cell", "cellA", "--timeout", "10")
    assert "no reply" not in executed.stderr, executed.stderr
    assert executed.returncode == 0 or "rejected:" in executed.stdout, executed
    stopped = plant.client(operator, "stop", "--cell", "cellA")
    assert stopped.returncode == 0, stopped.stderr
    # A copy: the operator's reads of the source (skill with trajectory, calibration) pass the
    # router; the target cellB is not in this plant, so its copy queryable is missing...
    copied = plant.client(operator, "skills", "copy", "paint", *copy_to_b)
    assert copied.returncode == 1, copied.stdout
    assert "no reply from skillcell/cellB/skills/paint/copy: no queryable" in copied.stderr, (
        copied.stderr
    )
    # ...and the copy query itself reaches cellA's copy queryable for the operator (which
    # refuses a copy from itself), not for the viewer.
    request = pb.SkillCopyRequest(provenance=pb.SkillProvenance(source_cell="cellA"), dry_run=True)
    for toml, answer in ((operator, "already in cell cellA"), (viewer, "no queryable matched")):
        settings = load(toml).zenoh
        with zenoh.open(worker_config(settings, connect=[plant.router])) as session:
            client = ServiceClient(session, Keys.for_cell("cellA"), timeout_s=DENIED_TIMEOUT_S)
            with pytest.raises(ClientError, match=answer):
                client.copy_skill("paint", request)
