"""The ROS 2 bridge from outside: a Zenoh client that follows rmw_zenoh's rules, no skillcell code.

``skillcell serve`` (``[ros2] enabled``) and ``sim-robot`` run as processes on loopback. The
outside client builds its key expressions and attachments from rmw_zenoh's docs/design.md (commit
2feea92b) by hand and decodes and encodes messages with ``rosbags``: it sees the bridge's
liveliness tokens, receives JointState during an execution, and a PoseStamped stream it
publishes (with attachments) becomes a demonstration in the store.
"""

from __future__ import annotations

import struct
import threading
import time

import numpy as np
import pytest
import xxhash
import zenoh
from rosbags.typesys import Stores, get_typestore

from harness.processes import (
    ProcessGroup,
    ServiceProcess,
    open_client_session,
    poll_until,
    skillcell_argv,
    write_service_config,
)
from harness.seeding import store_painting_skill
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ServiceClient
from skillcell.service.node.config import load
from skillcell.service.node.zenoh_config import free_port
from skillcell.service.storage.samples import N_COLUMNS, PROCESS_ON
from skillcell.service.storage.store import Store
from watchers import StreamWatch

pytestmark = pytest.mark.integration

ROS = get_typestore(Stores.ROS2_JAZZY)
DOMAIN = 7
JOINTS = ["shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"]
JOINT_STATE = "sensor_msgs::msg::dds_::JointState_"
POSE = "geometry_msgs::msg::dds_::PoseStamped_"
JOINT_HASH = ROS.hash_rihs01("sensor_msgs/msg/JointState")
POSE_HASH = ROS.hash_rihs01("geometry_msgs/msg/PoseStamped")
# design.md: 8 bytes sequence (int64 LE), 8 bytes timestamp (ns, int64 LE), 1 byte GID length,
# 16 bytes GID.
ATTACHMENT = struct.Struct("<qqB16s")
OUR_GID = bytes(range(16))
EXTRA = f"""[robot]
speed_scale = 1.0
[ros2]
enabled = true
domain_id = {DOMAIN}
namespace = "/cell1"
joint_names = {JOINTS!r}
pose_topic = "/mocap/tool_pose"
pose_tool = "mocap"
""".replace("'", '"')


class Received:
    """JointState samples on one rmw_zenoh key: (attachment fields, decoded message)."""

    def __init__(self) -> None:
        self.items: list[tuple[tuple[int, int, int, bytes], object]] = []
        self.lock = threading.Lock()

    def on_sample(self, sample: zenoh.Sample) -> None:
        fields = ATTACHMENT.unpack(sample.attachment.to_bytes())
        message = ROS.deserialize_cdr(sample.payload.to_bytes(), "sensor_msgs/msg/JointState")
        with self.lock:
            self.items.append((fields, message))

    def snapshot(self) -> list:
        with self.lock:
            return list(self.items)


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ros2")
    data = tmp / "data"
    data.mkdir()
    store_painting_skill(data / "skillcell.sqlite", "paint", 250)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = write_service_config(tmp / "cell.toml", data, endpoint, EXTRA)
    group = ProcessGroup()
    service = ServiceProcess(group, config, tmp / "service.log", endpoint)
    try:
        service.start()
        group.start(skillcell_argv("sim-robot", "--config", str(config)), tmp / "robot.log")
        with open_client_session(endpoint) as session:
            keys = load(config).keys
            client = ServiceClient(session, keys, timeout_s=30.0)
            watch = StreamWatch()
            session.declare_subscriber(keys.robot_setpoint, watch.setpoints.on_sample)
            session.declare_subscriber(keys.events, watch.events.on_sample)
            service.wait_ready(client)

            def executor_ready() -> bool:
                status = client.status()
                details = next(dict(c.details) for c in status.components if c.name == "executor")
                return details.get("control_process", "").startswith("pid") and (
                    details.get("robot_feedback", "never") != "never"
                )

            assert poll_until(executor_ready, 60.0, 0.3), (tmp / "service.log").read_text()[-2000:]
            yield {"session": session, "client": client, "watch": watch, "data": data}
    finally:
        group.close()


def liveliness_tokens(session: zenoh.Session) -> list[str]:
    replies = session.liveliness().get(f"@ros2_lv/{DOMAIN}/**", timeout=5.0)
    return sorted(str(reply.ok.key_expr) for reply in replies if reply.ok is not None)


def test_bridge_announces_its_node_and_entities_as_rmw_zenoh_does(cell):
    tokens = liveliness_tokens(cell["session"])
    zid = cell["client"].status().zid  # the service's Zenoh session id, as zenoh prints it
    qos = "::,10:,:,:,,"  # KEEP_LAST 10, RELIABLE, VOLATILE: only the depth is not rmw_zenoh's
    head = f"@ros2_lv/{DOMAIN}/{zid}/0"
    assert tokens == sorted(
        [
            f"{head}/0/NN/%/%cell1/skillcell",
            f"{head}/1/MP/%/%cell1/skillcell/%cell1%joint_setpoints/{JOINT_STATE}/{JOINT_HASH}/{qos}",
            f"{head}/2/MP/%/%cell1/skillcell/%cell1%joint_states/{JOINT_STATE}/{JOINT_HASH}/{qos}",
            f"{head}/3/MS/%/%cell1/skillcell/%mocap%tool_pose/{POSE}/{POSE_HASH}/{qos}",
        ]
    )


def test_joint_states_reach_a_ros2_subscriber_during_an_execution(cell):
    session, client, watch = cell["session"], cell["client"], cell["watch"]
    setpoints, states = Received(), Received()
    session.declare_subscriber(
        f"{DOMAIN}/cell1/joint_setpoints/{JOINT_STATE}/{JOINT_HASH}", setpoints.on_sample
    )
    session.declare_subscriber(
        f"{DOMAIN}/cell1/joint_states/{JOINT_STATE}/{JOINT_HASH}", states.on_sample
    )
    assert poll_until(lambda: len(states.snapshot()) > 5, 10.0), "no executed joint states"
    since_setpoints, since_events = watch.mark()
    reply = client.query(
        client.keys.execute("paint"),
        pb.ExecuteReply,
        pb.ExecuteRequest(skill="paint", speed_scale=1.0),
    )
    assert reply.accepted, reply.reason
    ended = watch.events.wait_for(
        ("execution.finished", "execution.stopped", "execution.failed"),
        since_events,
        reply.planned_duration + 30,
    )
    assert ended.kind == "execution.finished", ended.message
    time.sleep(0.5)
    ours = watch.setpoints.since(since_setpoints)
    bridged = setpoints.snapshot()
    assert len(ours) > 100
    # The executor's own stream is untouched by the bridge: gap-free, one setpoint per cycle.
    assert np.all(np.diff([s[0] for s in ours]) == 1)
    assert int(ended.details["cycles"]) == len(ours)
    # The 500 Hz setpoints thinned to max_rate_hz (100 by default): about a fifth of them.
    assert 0.5 * len(ours) / 5 <= len(bridged) <= 1.1 * len(ours) / 5 + 2
    tokens = liveliness_tokens(session)
    setpoint_token = next(t for t in tokens if "/MP/" in t and "joint_setpoints" in t)
    gid = xxhash.xxh3_128_intdigest(setpoint_token.encode()).to_bytes(16, "little")
    sequences = [fields[0] for fields, _ in bridged]
    assert np.all(np.diff(sequences) == 1), "attachment sequence numbers must count up by one"
    for (_, stamp_ns, gid_size, sender), message in bridged:
        assert gid_size == 16 and sender == gid  # rmw_zenoh_cpp's GID of the publisher
        header = message.header.stamp
        assert header.sec * 10**9 + header.nanosec == stamp_ns
        assert list(message.name) == JOINTS
        assert message.position.shape == (6,) and message.velocity.shape == (6,)
    # The JointStates are a subsequence of the execution's setpoints: each one exactly (q, qd),
    # in the executor's order.
    k = 0
    for n, (_, message) in enumerate(bridged):
        while k < len(ours) and not (
            np.array_equal(message.position, ours[k][2])
            and np.array_equal(message.velocity, ours[k][3])
        ):
            k += 1
        assert k < len(ours), f"JointState {n} is no later setpoint of the execution"
        k += 1
    names = {tuple(m.name) for _, m in states.snapshot()}
    assert names == {tuple(JOINTS)}


def pose_cdr(stamp_ns: int, position, orientation) -> bytes:
    T = ROS.types
    sec, nanosec = divmod(stamp_ns, 10**9)
    message = T["geometry_msgs/msg/PoseStamped"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id="mocap"
        ),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=position[0], y=position[1], z=position[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](
                x=orientation[0], y=orientation[1], z=orientation[2], w=orientation[3]
            ),
        ),
    )
    return bytes(ROS.serialize_cdr(message, "geometry_msgs/msg/PoseStamped"))


def test_a_pose_stamped_stream_is_recorded_as_a_demonstration(cell):
    session, client, watch = cell["session"], cell["client"], cell["watch"]
    key = f"{DOMAIN}/mocap/tool_pose/{POSE}/{POSE_HASH}"
    publisher = session.declare_publisher(key)
    assert poll_until(lambda: publisher.matching_status.matching, 10.0)
    since = watch.events.mark()
    started = client.record(pb.RecordRequest.START, tool="mocap", skill="ros_demo")
    assert started.accepted, started.message
    t0 = 1_700_000_000 * 10**9
    n = 150
    poses = []
    for i in range(n):
        stamp = t0 + i * 10_000_000  # 100 Hz
        position = (0.4 + 0.001 * i, -0.1, 0.3 + 0.0005 * i)
        orientation = (0.0, 0.0, np.sin(0.001 * i), np.cos(0.001 * i))
        poses.append((stamp, position, orientation))
        attachment = ATTACHMENT.pack(i + 1, time.time_ns(), 16, OUR_GID)
        publisher.put(pose_cdr(stamp, position, orientation), attachment=attachment)
        if i == 50:  # not rmw_zenoh's: no attachment, a short one, bytes that are not CDR
            publisher.put(pose_cdr(stamp + 1, position, orientation))
            publisher.put(pose_cdr(stamp + 2, position, orientation), attachment=b"\x01\x02")
            publisher.put(b"\x00\x01\x00\x00garbage", attachment=attachment)
        if i == 60:  # a CDR pose the recorder refuses: NaN position
            bad = pose_cdr(stamp + 3, (np.nan, 0.0, 0.0), orientation)
            publisher.put(bad, attachment=attachment)
        time.sleep(0.002)
    stopped = client.record(
        pb.RecordRequest.STOP, tool="mocap", end_time=(t0 + (n - 1) * 10_000_000) * 1e-9
    )
    assert stopped.accepted, stopped.message
    demo = stopped.demo
    assert demo.skill == "ros_demo" and demo.tool == "mocap"
    assert demo.state == pb.COMPLETE
    assert demo.n_samples == n
    assert demo.quality.n_invalid == 1  # the NaN, rejected by the recorder's own checks
    rejected = watch.events.of_kind("ros2.bad_pose", since)
    assert rejected, watch.events.kinds(since)  # rate-limited: the first one at least
    assert "attachment" in rejected[0].message
    store = Store(cell["data"] / "skillcell.sqlite")
    try:
        samples = store.demo_samples(demo.id)
    finally:
        store.close()
    assert samples.shape == (n, N_COLUMNS)
    assert np.isnan(samples[:, PROCESS_ON]).all()  # a PoseStamped has no process signal
    expected = np.array([[s * 1e-9, *p, *q] for s, p, q in poses])
    np.testing.assert_allclose(samples[:, 0], expected[:, 0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(samples[:, 1:8], expected[:, 1:8], rtol=0, atol=1e-12)
