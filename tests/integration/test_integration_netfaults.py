"""The service and its robot driver on two hosts (network namespaces, one veth link the test makes),
Zenoh over that link, with delay, jitter, loss and link-down between them.

- 5 ms ± 2 ms delay (tests/harness/delay_relay.py, both directions): an execution finishes; then
  1 % TCP packet loss on top (nftables, both directions): the next one finishes too; the driver
  sees no limit violation.
- link down mid-motion: the driver holds on the stale setpoint stream, the service stops the motion
  (jerk-limited) within the stale-feedback timeout; when the link returns nothing jumps (the driver
  checks every setpoint against the limits), and the next execution runs.
- the tracker's link down for 2 s mid-demonstration: every sample stored, or inside a reported gap.
- the link between the cell's host and the router down longer than Zenoh's lease: the cell
  executes on its own and rejoins the fleet by itself; 5 ms ± 2 ms delay and 1 % loss on that
  link: fleet queries and an execution requested through the router work. The cell reaches the
  router through its uplink (a ``skillcell router`` on its host, configs/fleet/uplink.toml).

Root only (skipped elsewhere, with the reason); every process is ended by PID and both namespaces
are deleted, also on failure.
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import pytest

from harness import netns
from harness.plant import store_painting_skill
from harness.processes import skillcell_argv
from skillcell.service.sim.showcase import stop_process
from skillcell.service.storage.store import Store

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(bool(netns.available()), reason=netns.available() or "available"),
]

RELAY = Path(__file__).resolve().parents[1] / "harness" / "delay_relay.py"
FLEET_BENCHMARK = Path(__file__).resolve().parents[2] / "benchmarks" / "fleet_queries.py"
STALE_MS = 100.0
SERVICE_PORT = 7447
ROUTER_PORT = 7446
RELAY_PORT = 7500
RELAY_PRIORITY = 45


def _cell(lab: netns.NetLab, tmp: Path) -> Path:
    data = tmp / "data"
    data.mkdir()
    store = Store(data / "skillcell.sqlite")
    store_painting_skill(store, "paint", n_samples=250)
    store_painting_skill(store, "paint_long", n_samples=900)
    store.close()
    config = tmp / "cell.toml"
    config.write_text(
        f'[service]\ncell = "cellN"\ndata_dir = "{data.as_posix()}"\n'
        f'[zenoh]\nlisten = ["tcp/{lab.service_ip}:{SERVICE_PORT}"]\nmulticast_scouting = false\n'
        f"connect_timeout_s = 20.0\n[robot]\nspeed_scale = 1.0\nstale_feedback_ms = {STALE_MS}\n"
        "[preview]\nenabled = false\n[learner]\nwarm_up = false\n"
    )
    return config


def _client(lab: netns.NetLab, config: Path, *args: str, timeout: float = 60.0) -> dict:
    """A client command on the service's host, its JSON output."""
    out = lab.run(
        lab.service_ns,
        skillcell_argv(*args, "--config", str(config), "--json"),
        timeout=timeout,
    )
    assert out.stdout.strip(), f"exit {out.returncode}: {out.stderr[-2000:]}"
    return json.loads(out.stdout)


def _wait_feedback(
    lab: netns.NetLab,
    config: Path,
    timeout: float = 90.0,
    ns: str | None = None,
    connect: tuple[str, ...] = (),
) -> None:
    """Until the executor's control process runs and the robot's feedback is fresh (status
    asked on the service's host, ``ns``: the lab's service namespace by default)."""
    deadline = time.monotonic() + timeout
    details: dict = {}
    while time.monotonic() < deadline:
        argv = skillcell_argv("status", "--config", str(config), "--json", *connect)
        out = lab.run(ns or lab.service_ns, argv)
        if out.returncode == 0:
            status = json.loads(out.stdout)
            details = next(
                (
                    c.get("details", {})
                    for c in status.get("components", [])
                    if c["name"] == "executor"
                ),
                {},
            )
            feedback = details.get("robot_feedback", "never")
            control = details.get("control_process", "")
            fresh = feedback.endswith("ms ago") and float(feedback.split()[0]) < STALE_MS
            if fresh and control.startswith("pid"):
                return
        time.sleep(0.1)
    raise AssertionError(f"no control process or fresh robot feedback in {timeout} s: {details}")


def _relay_argv(target: str, relay_args: Sequence[str]) -> list[str]:
    """The delay relay on 127.0.0.1:RELAY_PORT towards ``target``. It stands in for the wire:
    SCHED_FIFO above the loops (40), so that CPU load from other processes does not show as
    network stalls."""
    return [
        "chrt", "-f", str(RELAY_PRIORITY), sys.executable, str(RELAY),
        "--listen", f"127.0.0.1:{RELAY_PORT}", "--target", target, *relay_args,
    ]  # fmt: skip


def _relay_stats(lab: netns.NetLab) -> dict:
    """The relay's counts (its last log line, printed when it was stopped)."""
    return json.loads((lab.root / "relay.log").read_text().strip().splitlines()[-1])


def _start(lab: netns.NetLab, config: Path, relay_args: list[str]):
    service = lab.start(
        lab.service_ns, skillcell_argv("serve", "--config", str(config), "--quiet"), "service.log"
    )
    relay = lab.start(
        lab.driver_ns, _relay_argv(f"{lab.service_ip}:{SERVICE_PORT}", relay_args), "relay.log"
    )
    robot = lab.start(
        lab.driver_ns,
        skillcell_argv(
            "sim-robot", "--config", str(config), "--json",
            "--connect", f"tcp/127.0.0.1:{RELAY_PORT}",
        ),
        "robot.log",
    )  # fmt: skip
    return service, relay, robot


def _robot_report(lab: netns.NetLab, robot) -> dict:
    stop_process(robot, timeout=20)
    return json.loads((lab.root / "robot.log").read_text().strip().splitlines()[-1])


def _logged_at(log: Path, kind: str) -> float:
    """Unix time of the first service log line naming ``kind`` (logging's local asctime)."""
    for line in log.read_text().splitlines():
        if f" {kind}:" in line:
            stamp = datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f")
            return stamp.timestamp()
    raise AssertionError(f"no {kind} in {log}")


@pytest.fixture
def lab(tmp_path: Path):
    with netns.NetLab(tmp_path) as opened:
        yield opened


def test_delay_jitter_then_loss_between_service_and_driver(
    lab: netns.NetLab, tmp_path: Path
) -> None:
    """5 ms ± 2 ms each way: an execution finishes; then 1 % TCP loss each way on top: the next
    execution finishes too; the driver sees no limit violation in either. One start-up of the
    service, relay and driver for both (the same processes, the loss rule added between); the
    service, listening beyond loopback in plain TCP, warns about it at start and in status."""
    config = _cell(lab, tmp_path)
    service, relay, robot = _start(lab, config, ["--delay-ms", "5", "--jitter-ms", "2"])
    try:
        _wait_feedback(lab, config)
        # Listening on the link's address with neither TLS nor access control (issue 25):
        # said at start and in status.
        status = _client(lab, config, "status")
        security = next(c for c in status["components"] if c["name"] == "security")
        assert "without TLS or access control" in security["details"]["warning"], security
        assert " service.unprotected:" in (lab.root / "service.log").read_text()
        delayed = _client(lab, config, "execute", "paint", "--wait", timeout=120)
        lab.loss(1)
        lossy = _client(lab, config, "execute", "paint", "--wait", timeout=120)
        dropped = lab.dropped()
    finally:
        report = _robot_report(lab, robot)
        stop_process(service, timeout=20)
        stop_process(relay, timeout=10)
    relay_stats = _relay_stats(lab)
    print(f"netfaults delay+loss: dropped {dropped} packets, relay {relay_stats}, robot {report}")
    for result in (delayed, lossy):
        assert result["reply"]["accepted"] is True, result
        assert result["outcome"]["kind"] == "execution.finished", result["outcome"]
    assert report["violations"] == 0, report
    assert dropped > 0, "the loss rule dropped nothing: no loss was tested"
    assert relay_stats["delay_ms_min"] >= 3.0 and relay_stats["delay_ms_max"] >= 5.0, relay_stats


def test_link_down_stops_the_motion_and_nothing_jumps_when_it_returns(
    lab: netns.NetLab, tmp_path: Path
) -> None:
    config = _cell(lab, tmp_path)
    service, relay, robot = _start(lab, config, ["--delay-ms", "0", "--jitter-ms", "0"])
    try:
        _wait_feedback(lab, config)
        execute = lab.start(
            lab.service_ns,
            skillcell_argv("execute", "paint_long", "--wait", "--json", "--config", str(config)),
            "execute.log",
        )
        time.sleep(4.0)  # approach done, well into the skill
        down_at = time.time()
        lab.link(up=False)
        execute.wait(timeout=60)
        time.sleep(1.0)
        lab.link(up=True)
        _wait_feedback(lab, config)
        again = _client(lab, config, "execute", "paint", "--wait", timeout=120)
    finally:
        lab.link(up=True)
        report = _robot_report(lab, robot)
        stop_process(service, timeout=20)
        stop_process(relay, timeout=10)
    outcome = json.loads((lab.root / "execute.log").read_text().strip().splitlines()[-1])
    event = outcome["outcome"]
    assert event["kind"] == "execution.stopped", event
    assert "stale" in event["details"]["reason"], event
    stopping = _logged_at(lab.root / "service.log", "execution.stopping")
    reacted_ms = (stopping - down_at) * 1e3
    print(f"netfaults link-down: stop began {reacted_ms:.0f} ms after link down; {event}")
    print(f"netfaults link-down: robot {report}")
    # The stop begins when the newest feedback is STALE_MS old (plus one check period and the
    # log line): within the stale-feedback timeout of the last state that crossed the link.
    assert 0.0 < reacted_ms < STALE_MS + 100.0, reacted_ms
    assert report["stale_holds"] >= 1, report
    assert report["violations"] == 0, report
    assert again["outcome"]["kind"] == "execution.finished", again


def _wait_status(lab: netns.NetLab, config: Path, what: str, timeout: float = 90.0) -> None:
    """Until the service answers status (``what`` = "ready") or reports a recording."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        out = lab.run(lab.service_ns, skillcell_argv("status", "--config", str(config), "--json"))
        if out.returncode == 0 and (what == "ready" or json.loads(out.stdout).get("recordings")):
            return
        time.sleep(0.2)
    raise AssertionError(f"service not {what} in {timeout} s")


def test_tracker_link_drop_mid_demonstration_loses_nothing(
    lab: netns.NetLab, tmp_path: Path
) -> None:
    """The tracker on the other host; its link down for 2 s mid-demonstration: every sample is
    recorded (late), or the missing ones are inside a reported gap, never silently dropped."""
    config = _cell(lab, tmp_path)
    service = lab.start(
        lab.service_ns, skillcell_argv("serve", "--config", str(config), "--quiet"), "service.log"
    )
    tracker = None
    try:
        _wait_status(lab, config, "ready")
        tracker = lab.start(
            lab.driver_ns,
            skillcell_argv(
                "sim-tracker", "--task", "painting", "--demos", "1", "--skill", "dropped",
                "--config", str(config), "--connect", f"tcp/{lab.service_ip}:{SERVICE_PORT}",
                "--json", "--timeout", "30",
            ),
            "tracker.log",
        )  # fmt: skip
        _wait_status(lab, config, "recording")
        time.sleep(1.0)
        lab.link(up=False)
        time.sleep(2.0)
        lab.link(up=True)
        assert tracker.wait(timeout=120) == 0, (lab.root / "tracker.log").read_text()[-2000:]
    finally:
        lab.link(up=True)
        if tracker is not None and tracker.poll() is None:
            stop_process(tracker)
        stop_process(service, timeout=20)
    line = [
        json.loads(text)
        for text in (lab.root / "tracker.log").read_text().splitlines()
        if text.startswith("{")
    ][-1]
    demo = line["reply"]["demo"]
    quality = demo.get("quality", {})
    published, stored = int(line["published"]), int(demo["n_samples"])
    gaps = quality.get("gaps", [])
    in_gaps = sum(float(g["duration"]) for g in gaps) * 100.0  # the tracker's 100 Hz
    print(f"netfaults tracker drop: {stored}/{published} samples stored, gaps {gaps}, {quality}")
    assert line["reply"]["state"] == "COMPLETE", line
    missing = published - stored
    assert missing == 0 or (gaps and in_gaps >= missing), (missing, gaps)


@dataclass
class RouterLink:
    """The router on one host (the lab's first namespace), a cell with its sim-robot on the other;
    the cell connects to the router directly or through the delay relay on its own host."""

    lab: netns.NetLab
    config: Path
    router_ep: str
    cell_ep: str

    @property
    def router_ns(self) -> str:
        return self.lab.service_ns

    @property
    def cell_ns(self) -> str:
        return self.lab.driver_ns

    def fleet(self) -> list[str]:
        """The cells alive in ``status --cell '*'`` through the router (asked on its host)."""
        argv = ["status", "--cell", "*", "--router", self.router_ep, "--json", "--timeout", "3"]
        out = self.lab.run(self.router_ns, skillcell_argv(*argv), timeout=30)
        if not out.stdout.strip():
            return []
        return [c["cell"] for c in json.loads(out.stdout)["cells"] if c["alive"]]

    def local(self, *args: str, timeout: float = 60.0) -> dict:
        """A client command on the cell's host, to the cell itself (its config's connect
        endpoint is its uplink); its JSON output."""
        argv = skillcell_argv(*args, "--config", str(self.config), "--connect", self.cell_ep)
        out = self.lab.run(self.cell_ns, [*argv, "--json"], timeout)
        assert out.stdout.strip(), out.stderr[-2000:]
        return json.loads(out.stdout)


@contextlib.contextmanager
def _router_link(
    lab: netns.NetLab, tmp_path: Path, relay_args: tuple[str, ...] = ()
) -> Iterator[tuple[RouterLink, dict]]:
    """Router, cell (with its uplink) and sim-robot running, the cell in the fleet with fresh
    robot feedback. The plant layout of configs/fleet/: the cell connects to its uplink, a
    ``skillcell router`` on the cell's host, which connects to the plant router; ``relay_args``:
    the uplink reaches the plant router through the delay relay with these arguments.
    Yields the link and a dict that holds the robot's final report (``"robot"``) and, with a
    relay, its counts (``"relay"``) once the block is left; every process is ended by PID."""
    router_ep = f"tcp/{lab.service_ip}:{ROUTER_PORT}"
    cell_ep = f"tcp/{lab.driver_ip}:{SERVICE_PORT}"
    uplink_ep = f"tcp/127.0.0.1:{ROUTER_PORT}"  # on the cell's host
    to_router = f"tcp/127.0.0.1:{RELAY_PORT}" if relay_args else router_ep
    router_config, uplink_config = tmp_path / "router.toml", tmp_path / "uplink.toml"
    for path, listen, connect in (
        (router_config, router_ep, ()),
        (uplink_config, uplink_ep, (to_router,)),
    ):
        path.write_text(
            f'[zenoh]\nlisten = ["{listen}"]\nconnect = {json.dumps(list(connect))}\n'
            "multicast_scouting = false\n"
        )
    config = _cell(lab, tmp_path)
    text = config.read_text().replace(
        f'listen = ["tcp/{lab.service_ip}:{SERVICE_PORT}"]',
        f'listen = ["{cell_ep}"]\nconnect = ["{uplink_ep}"]',
    )
    config.write_text(text)
    link = RouterLink(lab, config, router_ep, cell_ep)
    router = lab.start(
        link.router_ns, skillcell_argv("router", "--config", str(router_config)), "r.log"
    )
    relay = None
    if relay_args:
        relay = lab.start(
            link.cell_ns, _relay_argv(f"{lab.service_ip}:{ROUTER_PORT}", relay_args), "relay.log"
        )
    uplink = lab.start(
        link.cell_ns, skillcell_argv("router", "--config", str(uplink_config)), "uplink.log"
    )
    service = lab.start(
        link.cell_ns, skillcell_argv("serve", "--config", str(config), "--quiet"), "service.log"
    )
    robot = lab.start(
        link.cell_ns,
        skillcell_argv("sim-robot", "--config", str(config), "--json", "--connect", cell_ep),
        "robot.log",
    )
    after: dict = {}
    try:
        deadline = time.monotonic() + 90
        while link.fleet() != ["cellN"]:
            assert time.monotonic() < deadline, "the cell never joined the fleet"
            time.sleep(0.2)
        _wait_feedback(lab, config, ns=link.cell_ns, connect=("--connect", cell_ep))
        yield link, after
    finally:
        lab.link(up=True)
        after["robot"] = _robot_report(lab, robot)
        stop_process(service, timeout=20)
        stop_process(uplink, timeout=10)
        stop_process(router, timeout=10)
        if relay is not None:
            stop_process(relay, timeout=10)
            after["relay"] = _relay_stats(lab)


def test_cell_router_link_down_longer_than_the_lease(lab: netns.NetLab, tmp_path: Path) -> None:
    """The link between cell and router down for longer than Zenoh's lease (10 s): the cell
    executes on its own meanwhile, and is back in the fleet by itself when the link returns."""
    with _router_link(lab, tmp_path) as (link, after):
        lab.link(up=False)
        down_at, down_wall = time.monotonic(), time.time()
        executed = link.local("execute", "paint_long", "--wait", timeout=120)
        while time.monotonic() - down_at < 12.0:  # past the 10 s lease
            time.sleep(0.5)
        gone = link.fleet()
        lab.link(up=True)
        up_at = time.monotonic()
        while link.fleet() != ["cellN"]:
            assert time.monotonic() - up_at < 60, "the cell did not rejoin within 60 s"
            time.sleep(0.2)
        rejoined_s = time.monotonic() - up_at
    report = after["robot"]
    print(
        f"netfaults cell-router: fleet while down {gone}, rejoined {rejoined_s:.1f} s after link up"
    )
    if executed["outcome"]["kind"] != "execution.finished":
        stopping = _logged_at(lab.root / "service.log", "execution.stopping")
        print(
            f"netfaults cell-router: stopped {stopping - down_wall:.2f} s after the link went down"
        )
    assert executed["outcome"]["kind"] == "execution.finished", executed
    assert gone == [], gone
    assert report["violations"] == 0, report


def test_delay_jitter_and_loss_between_cell_and_router(lab: netns.NetLab, tmp_path: Path) -> None:
    """5 ms ± 2 ms each way (the relay on the cell's host) and 1 % TCP loss each way on the cell's
    link to the router: fleet queries through the router answer with the cell's skills, and an
    execution requested through the router finishes on the cell with no limit violation."""
    with _router_link(lab, tmp_path, ("--delay-ms", "5", "--jitter-ms", "2")) as (link, after):
        lab.loss(1)
        listing = lab.run(
            link.router_ns,
            skillcell_argv("skills", "list", "--cell", "*", "--router", link.router_ep, "--json"),
        )
        timed = lab.run(
            link.router_ns,
            [
                sys.executable,
                str(FLEET_BENCHMARK),
                "--at",
                link.router_ep,
                "--cells",
                "1",
                "--queries",
                "100",
            ],
            timeout=120,
        )
        # Requested through the router: its events (and the robot's state, which `--wait`
        # follows) cross the delayed, lossy link while the cell runs the motion on its own host.
        executed = json.loads(
            lab.run(
                link.router_ns,
                skillcell_argv(
                    "execute", "paint", "--cell", "cellN", "--router", link.router_ep, "--wait",
                    "--json",
                ),
                timeout=120,
            ).stdout
        )  # fmt: skip
        dropped = lab.dropped()
    report, relay_stats = after["robot"], after["relay"]
    assert listing.returncode == 0, listing.stderr[-2000:]
    cells = json.loads(listing.stdout)["cells"]
    assert [c["cell"] for c in cells] == ["cellN"], cells
    assert sorted(s["name"] for s in cells[0]["skills"]) == ["paint", "paint_long"], cells
    assert timed.returncode == 0, timed.stderr[-2000:]
    queries = json.loads(timed.stdout)
    print(
        f"netfaults cell-router delay+loss: dropped {dropped} packets, fleet queries {queries}, "
        f"relay {relay_stats}, robot {report}, outcome {executed['outcome']}"
    )
    assert queries["complete"] == queries["queries"], queries
    # Every query crossed the delayed link twice (query to the cell, reply back).
    assert queries["p50_ms"] >= 2 * 3.0, queries
    assert executed["outcome"]["kind"] == "execution.finished", executed["outcome"]
    assert report["violations"] == 0, report
    assert dropped > 0, "the loss rule dropped nothing: no loss was tested"
    assert relay_stats["delay_ms_min"] >= 3.0 and relay_stats["delay_ms_max"] >= 5.0, relay_stats
