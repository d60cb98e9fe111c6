"""Executions recorded to MCAP as they run, and the remote export, on a real cell on loopback.

``skillcell serve`` and ``sim-robot`` as OS processes (multicast scouting off, 127.0.0.1); a
skill stored through the store API; the test's own session watches the setpoints and events.
The recording is read back with the ``mcap`` reader and compared message by message with what
the test's session received; the remote export is compared with the local one.
"""

from __future__ import annotations

import io
import json
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from harness.processes import (
    ProcessGroup,
    ServiceProcess,
    open_client_session,
    poll_until,
    skillcell_argv,
    write_service_config,
)
from skillcell.learning.skill import FeatureSetScore, GeneralizedTrajectory, LearnReport, Skill
from skillcell.learning.synthetic import generate
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ClientError, ServiceClient
from skillcell.service.node.config import load
from skillcell.service.node.zenoh_config import free_port
from skillcell.service.storage.store import SampleBatch, SampleBlock, Store
from watchers import StreamWatch

pytestmark = pytest.mark.integration

N_SKILL = 250
MAX_EXPORT_MB = 0.2  # a skill without demos fits, an execution recording does not
MAX_PARALLEL_EXPORTS = 1


def prepare(data: Path) -> None:
    store = Store(data / "skillcell.sqlite")
    demo = generate("painting", n_demos=1).demos[0]
    rows = np.full((len(demo.times), 9), np.nan)
    rows[:, 0], rows[:, 1:4], rows[:, 4:8] = demo.times, demo.positions, demo.orientations
    demo_id = store.create_demo("paint", "pen")
    store.write_batch(SampleBatch(blocks=[SampleBlock(demo_id, 0, rows)]))
    store.finish_demo(demo_id, "complete", rows.shape[0], float(demo.times[-1]), {})
    intended = generate("painting", n_demos=1).intended
    times = intended.times[:N_SKILL] - intended.times[0]
    trajectory = GeneralizedTrajectory.from_path(times, intended.positions[:N_SKILL])
    report = LearnReport("pos,vel", 1, 2, 1, FeatureSetScore((1.0,)), None, 0, ((0.0,),))
    store.store_skill("paint", Skill(trajectory, report), demo_ids=[demo_id], task="painting")
    store.close()


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mcap")
    data = tmp / "data"
    data.mkdir()
    prepare(data)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = write_service_config(
        tmp / "cell.toml", data, endpoint,
        "[robot]\nspeed_scale = 1.0\nrealtime_priority = 0\n"
        f"[recording]\nmax_export_mb = {MAX_EXPORT_MB}\n"
        f"max_parallel_exports = {MAX_PARALLEL_EXPORTS}\n",
    )  # fmt: skip
    group = ProcessGroup()
    service = ServiceProcess(group, config, tmp / "service.log", endpoint)
    try:
        service.start()
        group.start(skillcell_argv("sim-robot", "--config", str(config)), tmp / "robot.log")
        with open_client_session(endpoint) as session:
            keys = load(config).keys
            client = ServiceClient(session, keys, timeout_s=30.0)
            service.wait_ready(client)
            watch = StreamWatch()
            session.declare_subscriber(keys.robot_setpoint, watch.setpoints.on_sample)
            session.declare_subscriber(keys.events, watch.events.on_sample)

            def ready() -> bool:
                status = client.status()
                details = next(dict(c.details) for c in status.components if c.name == "executor")
                return details.get("control_process", "").startswith("pid") and (
                    details.get("robot_feedback", "never") != "never"
                )

            assert poll_until(ready, 60.0, 0.3), "executor not ready"
            time.sleep(1.0)  # gossip: this session reaches the control process directly
            yield {"client": client, "watch": watch, "data": data, "config": config, "tmp": tmp}
    finally:
        group.close()


def read(data: bytes) -> tuple[dict[str, list], dict[str, str]]:
    """skillcell's messages per topic (log time, publish time, decoded) and the metadata."""
    reader = make_reader(io.BytesIO(data))
    topics: dict[str, list] = {}
    for schema, channel, message in reader.iter_messages(log_time_order=False):
        assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
        if schema.name.startswith("foxglove."):
            continue  # Foxglove's own channels: tests/integration/test_integration_foxglove.py
        decoded = getattr(pb, schema.name.rsplit(".", 1)[1]).FromString(message.data)
        topics.setdefault(channel.topic, []).append(
            (message.log_time, message.publish_time, decoded)
        )
    (metadata,) = list(make_reader(io.BytesIO(data)).iter_metadata())
    return topics, dict(metadata.metadata)


def test_an_execution_is_recorded_with_every_setpoint_state_and_event(cell):
    client, watch = cell["client"], cell["watch"]
    recordings = cell["data"] / "recordings"
    since_setpoints, since_events = watch.mark()
    began = time.time_ns()
    reply = client.query(
        client.keys.execute("paint"), pb.ExecuteReply, pb.ExecuteRequest(speed_scale=1.0)
    )
    assert reply.accepted, reply.reason
    # Finished, or stopped when a loaded machine starves the robot's feedback: recorded alike.
    ended = ("execution.finished", "execution.stopped", "execution.failed")
    finished = watch.events.wait_for(ended, since_events, 60.0)
    outcome = finished.details["outcome"]
    assert outcome in ("finished", "stopped"), finished.message
    assert poll_until(lambda: list(recordings.glob("*.mcap")), 10.0), "no recording written"
    time.sleep(0.3)
    (path,) = recordings.glob("*.mcap")
    assert path.name.endswith("-e1-paint.mcap") and not list(recordings.glob("*.part"))
    topics, metadata = read(path.read_bytes())
    assert set(topics) == {
        "/skills/paint", "/skills/paint/trajectory", "/skills/paint/keypoints",
        "/robot/setpoint", "/robot/state", "/events",
    }  # fmt: skip
    # Every setpoint of the motion, in order, equal to what this session received.
    seen = watch.setpoints.since(since_setpoints)
    recorded = topics["/robot/setpoint"]
    assert len(recorded) == int(finished.details["cycles"]) == len(seen)
    for (log_ns, pub_ns, message), (sequence, t, q, qd, qdd) in zip(recorded, seen, strict=True):
        assert (message.sequence, message.time) == (sequence, t)
        assert list(message.q) == q.tolist() and list(message.qd) == qd.tolist()
        assert list(message.qdd) == qdd.tolist() and log_ns == pub_ns
    log_times = np.array([r[0] for r in recorded])
    assert np.all(np.diff(log_times) >= 0) and began <= log_times[0] <= time.time_ns()
    # The service's clock: the motion's setpoints span its executed duration (500 Hz) and the
    # cycles the loop missed (it stays on its grid: a loaded machine left 0.78 s of them).
    executed = float(finished.details["executed_duration"])
    missed_s = int(finished.details["missed_cycles"]) / 500.0
    assert (log_times[-1] - log_times[0]) / 1e9 == pytest.approx(executed + missed_s, abs=0.5)
    assert np.all(np.diff([r[2].sequence for r in recorded]) == 1)
    states = topics["/robot/state"]
    assert len(states) > 0.5 * len(recorded) and all(len(s[2].q) == 6 for s in states)
    assert all(log_times[0] - 1e9 < s[0] < log_times[-1] + 1e9 for s in states)
    kinds = [e[2].kind for e in topics["/events"]]
    assert kinds.index("execution.planned") < kinds.index("execution.started")
    assert kinds.index("execution.started") < kinds.index(finished.kind)
    # The learned trajectory on its own time line from the recording's start.
    trajectory = topics["/skills/paint/trajectory"]
    assert len(trajectory) == N_SKILL and len(topics["/skills/paint"]) == 1
    start_ns = trajectory[0][0]
    assert [r[0] - start_ns for r in trajectory] == [round(r[2].time * 1e9) for r in trajectory]
    assert start_ns <= log_times[0]
    assert metadata["outcome"] == outcome and metadata["skill"] == "paint"
    assert json.loads(metadata["topics"])["/robot/setpoint"] == len(recorded)
    assert metadata["dropped"] == "0"
    # The executor's status names the recording.
    status = client.status()
    details = next(dict(c.details) for c in status.components if c.name == "executor")
    assert path.name in details["recording"]
    # Exported as it is: locally by name or as the latest; remotely refused above the limit.
    out = cell["tmp"] / "execution.mcap"
    for name in ("latest", path.stem):
        result = subprocess.run(
            skillcell_argv("export", "--data", str(cell["data"]), "--execution", name, "-o",
                           str(out)),
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert result.returncode == 0, result.stderr
        assert out.read_bytes() == path.read_bytes()
    size = path.stat().st_size / 1e6
    if size > MAX_EXPORT_MB:  # a whole execution (~1.3 MB); one stopped early may be smaller
        with pytest.raises(ClientError, match=f"execution latest is {size:.1f} MB, above"):
            client.get(client.keys.export, params={"execution": "latest"})
    else:
        sample = client.get(client.keys.export, params={"execution": path.stem})
        assert sample.payload.to_bytes() == path.read_bytes()


def test_remote_export_equals_the_local_one_and_large_files_are_refused(cell):
    client, data, tmp = cell["client"], cell["data"], cell["tmp"]
    config = str(cell["config"])
    remote = tmp / "remote.mcap"
    local = tmp / "local.mcap"
    for args, out in (
        (["--remote", "--config", config], remote),
        (["--data", str(data)], local),
    ):
        result = subprocess.run(
            skillcell_argv("export", "--skill", "paint", "--no-demos", "-o", str(out), "--json",
                           *args),
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert result.returncode == 0, result.stderr
        assert json.loads(result.stdout)["topics"]["/skills/paint/trajectory"] == N_SKILL
    remote_topics, _ = read(remote.read_bytes())
    local_topics, _ = read(local.read_bytes())
    assert remote_topics == local_topics
    # With its demo the file is larger than the limit: refused with the size.
    with pytest.raises(ClientError, match=r"MB, above \[recording\] max_export_mb = 0.2 MB") as err:
        client.get(client.keys.export, params={"skill": "paint"})
    assert err.value.code == pb.ErrorReply.FAILED
    with pytest.raises(ClientError, match="unknown export parameter"):
        client.get(client.keys.export, params={"colour": "red"})
    with pytest.raises(ClientError, match="unknown skill 'nope'") as err:
        client.get(client.keys.export, params={"skill": "nope"})
    assert err.value.code == pb.ErrorReply.NOT_FOUND
    result = subprocess.run(
        skillcell_argv("export", "--remote", "--config", config, "--demo", "77", "-o",
                       str(tmp / "x.mcap")),
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert result.returncode == 1 and "no demo with id 77" in result.stderr
    assert not (tmp / "x.mcap").exists()


def test_exports_beyond_the_parallel_limit_are_refused_busy_and_every_slot_comes_back(cell):
    """A flood of export queries must not build without bound in the service's process (the
    hostile suite once had 11 at once, starving its robot-state subscriber): beyond ``[recording]
    max_parallel_exports`` BUSY, and a slot is free again after every answer, a refusal too."""
    client = cell["client"]

    def refused_busy() -> int:
        status = client.status()
        return int(
            next(dict(c.details) for c in status.components if c.name == "exporter")["refused_busy"]
        )

    before = refused_busy()
    n_clients = 8
    barrier = threading.Barrier(n_clients)
    outcomes: list[object] = [None] * n_clients

    def ask(index: int) -> None:
        barrier.wait(timeout=10)
        try:
            sample = client.get(
                client.keys.export, params={"skill": "paint", "with_demos": "false"}
            )
            outcomes[index] = sample.payload.to_bytes()
        except ClientError as error:
            outcomes[index] = error

    threads = [threading.Thread(target=ask, args=(i,)) for i in range(n_clients)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    files = [o for o in outcomes if isinstance(o, bytes)]
    refusals = [o for o in outcomes if isinstance(o, ClientError)]
    assert len(files) + len(refusals) == n_clients, outcomes
    assert files and refusals, outcomes
    for error in refusals:
        assert error.code == pb.ErrorReply.BUSY, error
        assert "1 exports are being built ([recording] max_parallel_exports)" in str(error)
    for data in files:  # whole files: a refusal did not cut an answer short
        assert read(data)[0]["/skills/paint/trajectory"], "an export without the trajectory"
    assert refused_busy() - before == len(refusals)
    # Every slot came back: after an answer, after a refusal for size, after an unknown skill.
    for params, code in (
        ({"skill": "paint"}, pb.ErrorReply.FAILED),
        ({"skill": "nope"}, pb.ErrorReply.NOT_FOUND),
    ):
        with pytest.raises(ClientError) as err:
            client.get(client.keys.export, params=params)
        assert err.value.code == code
    sample = client.get(client.keys.export, params={"skill": "paint", "with_demos": "false"})
    assert read(sample.payload.to_bytes())[0]["/skills/paint/trajectory"]
