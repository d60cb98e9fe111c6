"""The tracker bridge end to end: tracker → service → stored demo → learned skill.

- libmotioncapture's own ``mock`` system (still bodies at a pose of our choosing) covers the
  plumbing in this process: bridge → Zenoh → recorder → SQLite, and the bridge in ``status``.
- A moving body in a real wire format: OptiTrack NatNet 3.0 frames over UDP on 127.0.0.1 from
  tests/harness/natnet_server.py (a process of its own, built from the published packet layout),
  decoded by libmotioncapture's NatNet client inside ``skillcell tracker`` (a process too, driven
  on its stdin like a person at the keyboard). That client binds its data socket to 0.0.0.0
  (motioncapture 1.1: ``interface_ip`` only picks the multicast interface), so both processes
  run in a network namespace the fixture makes, with only its own loopback
  (``harness.netns.LoopbackNamespace``, root; skipped with the reason otherwise), and the
  tracker reaches the in-process service over a Unix socket. The server streams Motive's Y-up
  frame; the config leaves the axes at the OptiTrack default, so the stored demos must come
  back in Z up. Four demonstrations are recorded and learned; then the body disappears
  mid-demonstration (its tracking-valid flag cleared for 60 frames) and the demo reports a gap
  of that length, with no stale or interpolated pose in it.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from harness import netns
from harness.demo_sets import short_task
from harness.processes import poll_until
from harness.running import Running, running_service
from skillcell.learning.orientation import quaternion_multiply
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.ingest.recorder import Recorder
from skillcell.service.learner.component import Learner
from skillcell.service.library.component import Library
from skillcell.service.node.config import Config
from skillcell.service.trackers.bridge import Bridge, connect
from skillcell.service.trackers.frames import parse_axes
from skillcell.service.trackers.monitor import TrackerMonitor
from skillcell.service.trackers.settings import settings_from

HARNESS = Path(__file__).resolve().parents[2] / "harness"
RATE_HZ = 200.0
N_SAMPLES = 300
HIDDEN = slice(120, 180)  # frames in which the body is not tracked: 0.3 s at 200 Hz
OPTIONS = {"run_hmm": "false", "crf_max_iter": "20"}
FACTORIES = [Recorder, Library, Learner, TrackerMonitor]


def tracker_component(status: pb.ServiceStatus, name: str) -> dict[str, str]:
    found = [dict(c.details) for c in status.components if c.name == f"tracker {name}"]
    assert found, [c.name for c in status.components]
    return found[0]


def test_the_mock_system_feeds_a_recording_and_shows_in_status(tmp_path: Path):
    with running_service(tmp_path, FACTORIES) as cell:
        settings = settings_from({"system": "mock", "bodies": ["wand=tool1"], "rate_hz": 100})
        with Bridge(cell.client, settings, connect(settings), skill="still") as bridge:
            assert bridge.wait_for_bodies(5.0)
            (started,) = bridge.start_recording()
            assert bridge.wait(0.6, threading.Event())
            (stopped,) = bridge.stop_recording()
            time.sleep(0.1)
            bridge.publish_status()
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:
                status = cell.client.status()
                if any(c.name == "tracker mock" for c in status.components):
                    break
                time.sleep(0.05)
        assert stopped.state == pb.COMPLETE and started.demo_id == stopped.demo_id
        samples = cell.ctx.store.demo_samples(stopped.demo_id)
        assert len(samples) == stopped.demo.n_samples > 10
        # Where libmotioncapture's mock put the body (settings.mock_bodies), unit quaternion.
        np.testing.assert_allclose(samples[:, 1:4], [[0.0, 0.0, 0.5]] * len(samples))
        np.testing.assert_allclose(samples[:, 4:8], [[0.0, 0.0, 0.0, 1.0]] * len(samples))
        assert np.all(np.diff(samples[:, 0]) > 0)
        details = tracker_component(status, "mock")
        assert details["system"] == "mock" and details["frame"] == "tracker"
        assert int(details["frames"]) > 10 and float(details["rate_hz"]) > 0
        assert details["lost_tool1"] == "0" and "lost_frames" in details


# --- NatNet over loopback UDP, libmotioncapture's client in skillcell tracker ---------------


class Lines:
    """A process's stdout lines on a queue (reads bounded in time)."""

    def __init__(self, process: subprocess.Popen) -> None:
        self.process = process
        self.seen: list[str] = []
        self._queue: queue.SimpleQueue[str] = queue.SimpleQueue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.process.stdout:
            self._queue.put(line.rstrip("\n"))

    def send(self, line: str) -> None:
        self.process.stdin.write(line + "\n")
        self.process.stdin.flush()

    def wait_for(self, test, timeout_s: float = 30.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self._queue.get(timeout=0.1)
            except queue.Empty:
                assert self.process.poll() is None, f"exited: {self.seen[-20:]}"
                continue
            self.seen.append(line)
            if test(line):
                return line
        raise AssertionError(f"nothing matched in {timeout_s} s: {self.seen[-20:]}")

    def json_with(self, key: str, timeout_s: float = 30.0) -> dict:
        def has(line: str) -> bool:
            return line.startswith("{") and key in json.loads(line)

        return json.loads(self.wait_for(has, timeout_s))[key]


def motive_frames(positions: np.ndarray, orientations: np.ndarray, path: Path, hidden=None):
    """Tracker-frame poses (Z up) as Motive streams them (Y up): p = Rᵀ p', q = R⁻¹ ⊗ q'."""
    rotation = parse_axes("x,-z,y")  # the OptiTrack default the bridge applies
    inverse = np.array([-0.7071067811865476, 0.0, 0.0, 0.7071067811865476])  # -90° about x
    tracked = np.ones((len(positions), 1), dtype=bool)
    if hidden is not None:
        tracked[hidden] = False
    np.savez(
        path,
        ids=np.array([7]),
        positions=(positions @ rotation)[:, None, :],
        orientations=quaternion_multiply(inverse, orientations)[:, None, :],
        tracked=tracked,
    )


@dataclass
class NatNetCell:
    cell: Running
    server: Lines
    bridge: Lines
    folder: Path

    def record(self, frames: Path) -> dict:
        self.bridge.send("start")
        self.bridge.json_with("started")
        self.server.send(f"stream {frames} {RATE_HZ}")
        self.server.wait_for(lambda line: line.startswith("done"))
        self.bridge.send("stop")
        return self.bridge.json_with("stopped")


def _end(process: subprocess.Popen) -> None:
    if process.poll() is None:
        os.kill(process.pid, signal.SIGTERM)
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.kill(process.pid, signal.SIGKILL)
            process.wait(timeout=10)


@pytest.fixture(scope="module")
def natnet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[NatNetCell]:
    """The NatNet server and ``skillcell tracker`` in a network namespace of their own (only its
    loopback: libmotioncapture's NatNet client binds 0.0.0.0 and has no option for another
    address), the tracker reaching the in-process service over a Unix socket."""
    reason = netns.available(tools=("ip",))
    if reason:
        pytest.skip(f"the NatNet tests run in a network namespace: {reason}")
    folder = tmp_path_factory.mktemp("natnet")
    config = Config()
    config.recorder.nominal_rate_hz = RATE_HZ
    socket_endpoint = f"unixsock-stream/{folder / 'zenoh.sock'}"
    with (
        netns.LoopbackNamespace() as namespace,
        running_service(folder, FACTORIES, config, also_listen=[socket_endpoint]) as cell,
    ):
        started: list[subprocess.Popen] = []
        try:
            server = subprocess.Popen(
                namespace.argv([sys.executable, str(HARNESS / "natnet_server.py"), "7=wand"]),
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
            )  # fmt: skip
            started.append(server)
            server_lines = Lines(server)
            _, command_port, _ = server_lines.wait_for(lambda s: s.startswith("ports")).split()
            toml = folder / "tracker.toml"
            toml.write_text(
                "[tracker]\n"
                'system = "optitrack"\nhost = "127.0.0.1"\nbodies = ["wand=pen"]\n'
                f"rate_hz = {RATE_HZ}\nstatus_interval_s = 0.2\n"
                f'[tracker.options]\nport_command = "{command_port}"\n'
            )
            bridge = subprocess.Popen(
                namespace.argv(
                    [sys.executable, "-m", "skillcell.service.cli", "tracker", "--config",
                     str(toml), "--connect", socket_endpoint, "--skill", "wave", "--control",
                     "stdin", "--json"]
                ),
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
            )  # fmt: skip
            started.append(bridge)
            bridge_lines = Lines(bridge)
            bridge_lines.json_with("streaming", timeout_s=60)
            yield NatNetCell(cell, server_lines, bridge_lines, folder)
        finally:
            for process in reversed(started):
                _end(process)


def _matched(stored: np.ndarray, source: np.ndarray) -> np.ndarray:
    """For each stored row, the distance to the nearest source row."""
    return np.min(np.linalg.norm(stored[:, None, :] - source[None, :, :], axis=2), axis=1)


def test_natnet_demos_are_recorded_in_z_up_and_learned(natnet: NatNetCell):
    demos = short_task("peening", n_demos=4, seed=3, n_samples=N_SAMPLES)
    replies = []
    for i, demo in enumerate(demos):
        frames = natnet.folder / f"demo{i}.npz"
        motive_frames(demo.positions, demo.orientations, frames)
        replies.append((demo, natnet.record(frames)))
    store = natnet.cell.ctx.store
    for demo, reply in replies:
        assert reply["state"] == "COMPLETE", reply
        samples = store.demo_samples(int(reply["demo_id"]))
        # Every frame's pose arrives (a few may be lost to a busy machine: the library keeps
        # only the newest datagram), each one the source's pose in Z up (float32 on the wire).
        assert len(samples) >= 0.6 * demo.n_steps
        assert _matched(samples[:, 1:4], demo.positions).max() < 1e-5
        dots = np.abs(np.sum(samples[:, None, 4:8] * demo.orientations[None], axis=2))
        assert (1 - dots.max(axis=1)).max() < 1e-5
    report = natnet.cell.client.learn("wave", pb.LearnRequest(options=OPTIONS), timeout_s=300)
    assert report.version == 1 and report.n_demos == 4
    status = natnet.cell.client.status()
    details = tracker_component(status, "optitrack")
    assert details["axes"] == "x,-z,y" and details["frame"] == "tracker"
    assert int(details["frames"]) >= 0.6 * sum(d.n_steps for d in demos)
    assert float(details["rate_hz"]) > 0 and "lost_frames" in details


def lost_counts(natnet: NatNetCell) -> int:
    details = tracker_component(natnet.cell.client.status(), "optitrack")
    return int(details["lost_pen"]) + int(details["lost_frames"])


def test_a_body_lost_from_view_is_a_gap_with_its_duration(natnet: NatNetCell):
    (demo,) = short_task("peening", n_demos=1, seed=8, n_samples=N_SAMPLES)
    frames = natnet.folder / "hidden.npz"
    motive_frames(demo.positions, demo.orientations, frames, hidden=HIDDEN)
    before = lost_counts(natnet)
    reply = natnet.record(frames)
    assert reply["state"] == "COMPLETE", reply
    quality = reply["demo"]["quality"]
    hidden_s = (HIDDEN.stop - HIDDEN.start) / RATE_HZ
    longest = max(quality["gaps"], key=lambda gap: gap["duration"])
    # The gap spans the hidden frames (plus one period), a busy machine's hiccups stay short.
    assert hidden_s <= longest["duration"] < hidden_s + 0.15, quality
    assert quality["max_gap"] == longest["duration"]
    samples = natnet.cell.ctx.store.demo_samples(int(reply["demo_id"]))
    in_gap = (samples[:, 0] > longest["start"]) & (
        samples[:, 0] < longest["start"] + longest["duration"]
    )
    assert not in_gap.any()
    # No stale and no interpolated pose: nothing stored lies near the poses of the hidden frames
    # that the visible ones do not also come close to.
    visible = np.delete(demo.positions, np.r_[HIDDEN], axis=0)
    hidden = demo.positions[HIDDEN.start + 5 : HIDDEN.stop - 5]
    far = _matched(hidden, visible) > 1e-3
    assert far.any()
    assert _matched(hidden[far], samples[:, 1:4]).min() > 1e-4
    # Each hidden frame is counted: as a frame without the body, or, when the bridge fell
    # behind and libmotioncapture kept only the newest datagram, as a lost frame.
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        lost = lost_counts(natnet) - before
        if lost >= HIDDEN.stop - HIDDEN.start:
            break
        time.sleep(0.1)
    assert lost >= HIDDEN.stop - HIDDEN.start


def test_a_body_lost_at_the_end_is_named_and_not_made_a_gap(natnet: NatNetCell):
    (demo,) = short_task("peening", n_demos=1, seed=9, n_samples=200)
    frames = natnet.folder / "lost_at_end.npz"
    motive_frames(demo.positions, demo.orientations, frames, hidden=slice(140, 200))
    before = lost_counts(natnet)
    reply = natnet.record(frames)
    warning = next(line for line in reversed(natnet.bridge.seen) if '"warning"' in line)
    assert "pen: body not seen for the last" in warning
    assert natnet.bridge.seen.index(warning) > len(natnet.bridge.seen) - 3  # this demo's stop
    samples = natnet.cell.ctx.store.demo_samples(int(reply["demo_id"]))
    # The demo ends at the last pose seen: nothing stale after it, and no gap made up.
    assert len(samples) <= 140
    assert _matched(samples[-1:, 1:4], demo.positions[130:140]).max() < 1e-5
    # A gap within the visible part is frames the bridge lost and counted (behind on a loaded
    # machine, libmotioncapture keeps only the newest datagram: once 0.12 s, 22 frames, in CI),
    # never one made up: the 60 hidden frames are counted as frames without the body.
    missing = round(reply["demo"]["quality"].get("max_gap", 0.0) * RATE_HZ) - 1
    assert poll_until(lambda: lost_counts(natnet) - before - 60 >= missing, 5.0), (
        reply["demo"]["quality"],
        lost_counts(natnet) - before,
    )


def test_a_system_holding_a_lost_bodys_last_pose_gives_a_gap(natnet: NatNetCell):
    (demo,) = short_task("peening", n_demos=1, seed=10, n_samples=N_SAMPLES)
    held = demo.positions.copy(), demo.orientations.copy()
    held[0][100:140], held[1][100:140] = held[0][99], held[1][99]  # tracked, but frozen
    frames = natnet.folder / "held.npz"
    motive_frames(*held, frames)
    reply = natnet.record(frames)
    quality = reply["demo"]["quality"]
    longest = max(quality["gaps"], key=lambda gap: gap["duration"])
    assert 40 / RATE_HZ <= longest["duration"] < 40 / RATE_HZ + 0.15, quality
    samples = natnet.cell.ctx.store.demo_samples(int(reply["demo_id"]))
    # The held pose is stored once (its first frame, a real measurement), never repeated.
    repeats = np.all(np.abs(samples[:, 1:4] - demo.positions[99]) < 1e-6, axis=1)
    assert repeats.sum() <= 1
