"""The bridge component in an in-process service: off by default, bad input gives an event."""

from __future__ import annotations

import sys
import threading
import time
from types import SimpleNamespace

import pytest
import zenoh
from rosbags.typesys import Stores, get_typestore

from harness.inprocess import InProcessService, loopback_config
from harness.processes import poll_until
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.ingest.recorder import Recorder
from skillcell.service.node.config import Config, ConfigError
from skillcell.service.ros2.bridge import Ros2Bridge

ROS = get_typestore(Stores.ROS2_JAZZY)
HASH = ROS.hash_rihs01("sensor_msgs/msg/JointState")
STATES = f"0/joint_states/sensor_msgs::msg::dds_::JointState_/{HASH}"


def tokens(session: zenoh.Session) -> list[str]:
    replies = session.liveliness().get("@ros2_lv/**", timeout=1.0)
    return [str(r.ok.key_expr) for r in replies if r.ok is not None]


def details(service: InProcessService) -> dict[str, str]:
    status = service.client.status()
    return next(dict(c.details) for c in status.components if c.name == "ros2")


def test_the_bridge_is_off_by_default(tmp_path):
    config = loopback_config(tmp_path)
    with InProcessService(config, [Recorder, Ros2Bridge]) as service:
        assert tokens(service.session) == []
        assert details(service) == {"enabled": "false"}


def test_enabled_without_the_ros2_extra_is_a_config_error(monkeypatch):
    config = Config()
    config.ros2.enabled = True
    monkeypatch.setitem(sys.modules, "skillcell.service.ros2.messages", None)  # import fails
    with pytest.raises(ConfigError, match=r"skillcell\[ros2\]"):
        Ros2Bridge().start(SimpleNamespace(config=config))  # type: ignore[arg-type]


def test_bad_joint_messages_give_events_and_the_bridge_goes_on(tmp_path, caplog):
    config = loopback_config(
        tmp_path, ros2={"enabled": True, "joint_names": ["j1", "j2"], "max_rate_hz": 0.0}
    )
    with InProcessService(config, [Recorder, Ros2Bridge]) as service:
        received: list[object] = []
        service.session.declare_subscriber(
            STATES,
            lambda s: received.append(
                ROS.deserialize_cdr(s.payload.to_bytes(), "sensor_msgs/msg/JointState")
            ),
        )
        assert poll_until(lambda: len(tokens(service.session)) == 4, 5.0)
        time.sleep(0.3)
        state_key = service.keys.robot_state
        service.session.put(state_key, b"\xff\xff not protobuf")
        three = pb.JointState(time=1.0, joint_names=["a", "b", "c"], q=[0.0, 0.1, 0.2])
        service.session.put(state_key, three.SerializeToString())
        good = pb.JointState(time=2.0, joint_names=["a", "b"], q=[0.3, 0.4], qd=[0.0, 0.5])
        service.session.put(state_key, good.SerializeToString())
        assert poll_until(lambda: len(received) == 1, 5.0)
        assert received[0].name == ["j1", "j2"]
        assert list(received[0].position) == [0.3, 0.4]
        assert list(received[0].velocity) == [0.0, 0.5]
        kinds = service.events.kinds()
        assert "ros2.bad_joint_message" in kinds and "ros2.joint_mismatch" in kinds
        assert details(service)["state_published"] == "1"
        assert service.alive()
        assert {"ros2-setpoints", "ros2-states", "ros2-poses"} <= bridge_threads()
    assert bridge_threads() == set()  # closing ended them
    closing = [r.getMessage() for r in caplog.records if r.getMessage().startswith("closing")]
    assert closing == []  # the bridge closed without an error


def bridge_threads() -> set[str]:
    return {t.name for t in threading.enumerate() if t.name.startswith("ros2-")}


def test_joint_streams_are_thinned_to_max_rate_hz(tmp_path):
    config = loopback_config(tmp_path, ros2={"enabled": True, "max_rate_hz": 20.0})
    with InProcessService(config, [Recorder, Ros2Bridge]) as service:
        received: list[float] = []
        service.session.declare_subscriber(STATES, lambda s: received.append(time.monotonic()))
        assert poll_until(lambda: len(tokens(service.session)) == 4, 5.0)
        time.sleep(0.3)
        started = time.monotonic()
        for i in range(200):  # 200 states at ~500 Hz: 0.4 s
            state = pb.JointState(time=i * 0.002, joint_names=["a"], q=[0.001 * i])
            service.session.put(service.keys.robot_state, state.SerializeToString())
            time.sleep(0.002)
        elapsed = time.monotonic() - started
        time.sleep(0.3)
        assert 2 <= len(received) <= elapsed * 20 + 2
        published = details(service)
        assert int(published["state_published"]) == len(received)
        assert int(published["state_skipped"]) == 200 - len(received)
