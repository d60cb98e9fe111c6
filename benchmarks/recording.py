"""CPU cost of recording an execution to MCAP: skillcell's recorder vs two ways to write the file.

The same stream of 6-joint JointSetpoint and JointState payloads (a random walk: values that do
not compress away) goes

- through ``ExecutionRecorder``: its Zenoh callbacks (arrival time, bytes into the deque) and
  its writer thread, to a finished file (the service's path, without Zenoh itself), with
  Foxglove's channels (``[foxglove] record``, the default) and without; the Foxglove case turns
  every state and setpoint (``record_rate_hz = 0``: the most it can cost; the default 100 Hz
  converts a fifth of a 500 Hz stream, the figure printed beside it);
- to the ``mcap`` writer directly, payload bytes as they are (the floor: no callback, no queue);
- to ``mcap-protobuf-support``'s Writer, which takes decoded messages: parse each payload, write
  the message (what a recorder that decodes would pay).

CPU seconds of the whole process (``time.process_time``: the writer thread included) per
message, the ratios, and the file's bytes per message.

    python benchmarks/recording.py [--messages 40000] [--json] [--smoke]
"""

from __future__ import annotations

import argparse
import io
import json
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from mcap.writer import Writer
from mcap_protobuf.schema import register_schema
from mcap_protobuf.writer import Writer as ProtobufWriter

from skillcell.learning.skill import FeatureSetScore, GeneralizedTrajectory, LearnReport, Skill
from skillcell.proto import skillcell_pb2 as pb
from skillcell.robot.model import RobotModel
from skillcell.service.executor.recording import ExecutionRecorder
from skillcell.service.files.recordings import list_recordings
from skillcell.service.node.config import Config, RecordingSection
from skillcell.service.storage.store import Store

# The UR5's joints: the Foxglove channels pose its links by forward kinematics of these.
JOINTS = list(RobotModel.load("ur5").joint_names)


def payloads(n: int, seed: int = 0) -> list[tuple[str, bytes]]:
    rng = np.random.default_rng(seed)
    q = np.cumsum(rng.normal(scale=1e-3, size=(n, 6)), axis=0)
    out = []
    for i in range(n):
        if i % 2 == 0:
            message = pb.JointSetpoint(sequence=i, time=i * 0.002, joint_names=JOINTS,
                                       q=q[i], qd=q[i] * 0.5, qdd=q[i] * 0.1)  # fmt: skip
            out.append(("setpoint", message.SerializeToString()))
        else:
            message = pb.JointState(time=i * 0.002, joint_names=JOINTS, q=q[i], qd=q[i] * 0.5)
            out.append(("state", message.SerializeToString()))
    return out


def ours(stream: list[tuple[str, bytes]], foxglove: bool) -> tuple[float, int]:
    folder = Path(tempfile.mkdtemp())
    config = Config()
    config.service.data_dir = str(folder)
    config.foxglove.record = foxglove
    config.foxglove.record_rate_hz = 0.0  # every state and setpoint
    store = Store(folder / "skillcell.sqlite")
    times = np.linspace(0.0, 1.0, 101)
    trajectory = GeneralizedTrajectory.from_path(times, np.column_stack([times] * 3))
    report = LearnReport("pos", 1, 2, 1, FeatureSetScore((1.0,)), None, 0, ((0.0,),))
    store.store_skill("bench", Skill(trajectory, report), demo_ids=[], task="painting")
    callbacks: dict[str, object] = {}
    ctx = SimpleNamespace(
        config=config, keys=config.keys, store=store,
        events=SimpleNamespace(error=lambda *a, **k: None),
        declare_subscriber=lambda key, handler, **_: callbacks.__setitem__(key, handler),
    )  # fmt: skip
    recorder = ExecutionRecorder(ctx, RecordingSection(linger_s=0.0))
    recorder.start()
    while foxglove and recorder._scene is None:  # built once at start, not measured
        time.sleep(0.01)
    on = {
        "setpoint": callbacks[config.keys.robot_setpoint],
        "state": callbacks[config.keys.robot_state],
    }
    samples = [(on[kind], SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda p=p: p)))
               for kind, p in stream]  # fmt: skip
    recorder.begin(1, "bench", 1, {})
    began = time.process_time()
    for callback, sample in samples:
        callback(sample)
    recorder.end(1, {"outcome": "finished"})
    while not list_recordings(folder / "recordings"):
        time.sleep(0.005)
    cpu = time.process_time() - began
    recorder.close()
    store.close()
    return cpu, list_recordings(folder / "recordings")[0].size


def raw_mcap(stream: list[tuple[str, bytes]]) -> tuple[float, int]:
    began = time.process_time()
    buffer = io.BytesIO()
    writer = Writer(buffer)
    writer.start()
    channels = {}
    for kind, message_type in (("setpoint", pb.JointSetpoint), ("state", pb.JointState)):
        schema = register_schema(writer, message_type)
        channels[kind] = writer.register_channel(f"/robot/{kind}", "protobuf", schema)
    for kind, payload in stream:
        now = time.time_ns()
        writer.add_message(channels[kind], log_time=now, data=payload, publish_time=now)
    writer.finish()
    return time.process_time() - began, len(buffer.getvalue())


def decoding(stream: list[tuple[str, bytes]]) -> tuple[float, int]:
    types = {"setpoint": pb.JointSetpoint, "state": pb.JointState}
    began = time.process_time()
    buffer = io.BytesIO()
    writer = ProtobufWriter(buffer)
    for kind, payload in stream:
        writer.write_message(f"/robot/{kind}", types[kind].FromString(payload))
    writer.finish()
    return time.process_time() - began, len(buffer.getvalue())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=40_000)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--smoke", action="store_true", help="2 000 messages")
    args = parser.parse_args()
    n = 2_000 if args.smoke else args.messages
    stream = payloads(n)
    rows = {}
    runs = (
        ("skillcell", lambda s: ours(s, foxglove=False)),
        ("skillcell_foxglove_every", lambda s: ours(s, foxglove=True)),
        ("mcap_raw", raw_mcap),
        ("mcap_protobuf", decoding),
    )
    for name, run in runs:
        cpu, size = run(stream)
        rows[name] = {"us_per_message": cpu / n * 1e6, "bytes_per_message": size / n}
    base = rows["skillcell"]["us_per_message"]
    every = rows["skillcell_foxglove_every"]["us_per_message"]
    at_100hz = base + (every - base) * 100.0 / 500.0  # a fifth of a 500 Hz stream converted
    result = {
        "messages": n,
        "rows": rows,
        "ratios": {k: v["us_per_message"] / base for k, v in rows.items() if k != "skillcell"},
        "cpu_share_1khz": base * 1e-6 * 1000,  # of one core, 500 setpoints + 500 states a second
        "foxglove_added_us_per_message_every": every - base,
        "foxglove_us_per_message_at_100hz": at_100hz,
        "cpu_share_1khz_foxglove_100hz": at_100hz * 1e-6 * 1000,
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return
    for name, row in rows.items():
        print(f"{name:<14} {row['us_per_message']:6.1f} us/message  "
              f"{row['bytes_per_message']:6.1f} B/message")  # fmt: skip
    print(f"skillcell at 1000 messages/s: {100 * result['cpu_share_1khz']:.1f} % of one core")
    print(f"Foxglove channels add {result['foxglove_added_us_per_message_every']:.1f} us per "
          f"message converted; at the default 100 Hz: {at_100hz:.1f} us/message, "
          f"{100 * result['cpu_share_1khz_foxglove_100hz']:.1f} % of one core")  # fmt: skip


if __name__ == "__main__":
    main()
