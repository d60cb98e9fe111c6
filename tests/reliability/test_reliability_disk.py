"""Disk full and unwritable data folders, for real: a 2 MB tmpfs, a read-only remount.

Needs root (mount); the mounts are undone in a ``finally``. The service must say clearly what is
wrong, keep answering queries, and keep the samples it could not write yet (written once there
is room again).
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from harness.cases import report_cases
from harness.inprocess import InProcessService, loopback_config
from harness.processes import poll_until, skillcell_argv
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ClientError
from skillcell.service.ingest.recorder import Recorder
from skillcell.service.learner.component import Learner
from skillcell.service.library.component import Library

pytestmark = [
    pytest.mark.integration,
    pytest.mark.skipif(os.geteuid() != 0, reason="mounting a tmpfs needs root"),
]


def mount(*args: str) -> None:
    subprocess.run(["mount", *args], check=True, capture_output=True)


@contextlib.contextmanager
def tmpfs(path: Path, size: str) -> Iterator[Path]:
    path.mkdir(parents=True, exist_ok=True)
    mount("-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path))
    try:
        yield path
    finally:
        for _ in range(50):  # the service may still hold the file for a moment
            if subprocess.run(["umount", str(path)], capture_output=True).returncode == 0:
                break
            time.sleep(0.1)
        else:
            subprocess.run(["umount", "-l", str(path)], check=False)


def publish_samples(session: zenoh.Session, key: str, n: int) -> None:
    publisher = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    for k in range(n):
        sample = pb.TrackerSample(time=0.01 * k, position=pb.Vector3(x=0.001 * k, y=0.2, z=0.3))
        publisher.put(sample.SerializeToString())
    publisher.undeclare()


@contextlib.contextmanager
def recording_on_a_full_disk(tmp_path: Path, n_samples: int) -> Iterator[tuple]:
    """A service on a 2 MB tmpfs whose open recording of ``n_samples`` has filled it:
    yields (cell, START reply, the tmpfs folder)."""
    with tmpfs(tmp_path / "data", "2m") as data:
        config = loopback_config(data, recorder={"stop_grace_s": 0.3})
        with InProcessService(config, [Recorder, Library, Learner]) as cell:
            start = cell.client.record(pb.RecordRequest.START, tool="pen", skill="paint")
            publish_samples(cell.session, cell.keys.tracker_pose("pen"), n_samples)
            assert poll_until(lambda: cell.events.of_kind("record.write_failed"), 30)
            yield cell, start, data


def test_disk_full_is_reported_queries_go_on_and_no_sample_is_lost(tmp_path: Path):
    n_samples = 40_000  # ~4 MB of rows and WAL: more than the 2 MB filesystem holds
    with recording_on_a_full_disk(tmp_path, n_samples) as (cell, start, data):
        client = cell.client
        failure = cell.events.of_kind("record.write_failed")[0]
        assert "full" in failure.message, failure.message
        # The service stays up for queries while the disk is full.
        assert client.status().recordings[0].demo_id == start.demo_id
        assert client.skills().skills == []
        assert [d.id for d in client.demos().demos] == [start.demo_id]
        # Room again: the samples kept in memory reach the disk; the demo completes whole.
        mount("-o", "remount,size=64m", str(data))
        stop = client.record(pb.RecordRequest.STOP, tool="pen", end_time=0.01 * (n_samples - 1))
        assert stop.state == pb.COMPLETE
        assert stop.demo.n_samples == n_samples
        stored = cell.ctx.store.load_demonstration(start.demo_id)
        assert stored.n_steps == n_samples
        assert cell.alive()
        failures = len(cell.events.of_kind("record.write_failed"))
    report_cases("disk.full", 1, samples=n_samples, write_failures_reported=failures, lost=0)


def test_a_stop_while_the_disk_is_full_never_completes_a_demo_with_unwritten_samples(
    tmp_path: Path,
):
    """STOP is refused (UNAVAILABLE, "full") while samples are unwritten; the recording stays
    open, so nothing is reported complete that is not on disk."""
    n_samples = 40_000
    with recording_on_a_full_disk(tmp_path, n_samples) as (cell, start, _):
        client = cell.client
        with pytest.raises(ClientError) as refused:
            client.record(pb.RecordRequest.STOP, tool="pen", end_time=0.01 * (n_samples - 1))
        assert "full" in str(refused.value)
        assert refused.value.code == pb.ErrorReply.UNAVAILABLE
        assert client.status().recordings[0].demo_id == start.demo_id
        demo = next(d for d in client.demos().demos if d.id == start.demo_id)
        assert demo.state == pb.RECORDING


def test_serve_on_an_unwritable_data_folder_exits_with_a_clear_error(tmp_path: Path):
    folder = tmp_path / "ro"
    folder.mkdir()
    mount("--bind", str(folder), str(folder))
    try:
        mount("-o", "remount,bind,ro", str(folder))
        result = subprocess.run(
            skillcell_argv("serve", "--data", str(folder / "data"), "--listen", "tcp/127.0.0.1:0"),
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        subprocess.run(["umount", str(folder)], check=False)
    assert result.returncode == 2, result.stderr[-2000:]
    assert "Traceback" not in result.stderr
    assert "read-only" in result.stderr.lower() or "readonly" in result.stderr.lower()
    report_cases("disk.unwritable_start", 1)


def test_serve_with_a_file_in_place_of_the_data_folder_exits_with_a_clear_error(tmp_path: Path):
    blocker = tmp_path / "data"
    blocker.write_text("not a folder")
    result = subprocess.run(
        skillcell_argv("serve", "--data", str(blocker), "--listen", "tcp/127.0.0.1:0"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2, result.stderr[-2000:]
    assert "Traceback" not in result.stderr
    assert str(blocker) in result.stderr
    report_cases("disk.file_in_place", 1)
