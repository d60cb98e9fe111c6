"""The example Zenoh configs of configs/security/, exercised with plain zenoh-python sessions.

Separate OS processes on 127.0.0.1 (free port, multicast scouting off), certificates made at run
time with tools/make_test_certs.py. A "listener" probe plays the service's side of the key space
with the service's json5 config; one "talker" probe per device tries everything a device could
try, and the test compares what got through with each role's rights.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import pytest
import zenoh
from _security_support import (
    CONFIGS,
    Deployment,
    Probe,
    listener,
    make_pki,
    probes,
    serve_probe,
)
from _security_support import talker as talker_argv

from skillcell.proto.keys import Keys
from skillcell.service.node.zenoh_config import free_port
from skillcell.service.ros2.messages import POSE_STAMPED, type_hash

pytestmark = pytest.mark.integration

KEYS = Keys.for_cell("cell1")
SKILL = "paint"
DEVICES = ("tracker1", "robot-driver", "operator1", "viewer1", "ros2-router")
SERVICE_CONFIGS = {"mtls": "service-mtls-acl.json5", "usrpwd": "service-usrpwd-acl.json5"}


def as_control_process(deployment: Deployment) -> dict[str, object]:
    """Overrides that turn the service's json5 into its control process's session.

    A Zenoh client of the service (a peer would not route its setpoints to the driver, another
    peer), with no listener and no access control of its own: its one link is to the service,
    which enforces the rules (a client applying the service's rules denies itself everything).
    """
    return {
        "mode": "client",
        "listen/endpoints": [],
        "connect/endpoints": [f"tls/127.0.0.1:{deployment.port}"],
        "access_control/enabled": False,
    }


# The ROS 2 bridge's keys with [ros2]'s defaults (domain 0, no namespace), as the ACLs name them.
ROS2_JOINTS = f"sensor_msgs::msg::dds_::JointState_/{type_hash('sensor_msgs/msg/JointState')}"
ROS2_POSE = f"0/tracker_pose/geometry_msgs::msg::dds_::PoseStamped_/{type_hash(POSE_STAMPED)}"
ROS2_GRAPH = "@ros2_lv/0/**"
ROS2_NODE = "@ros2_lv/0/5c7a08a574941765bd55f477647a8282/0/0/NN/%/%/skillcell"

# What a device tries, as (name, talker action). Puts carry the device name as payload.
QUERIES = {
    "list skills": KEYS.skills,
    "status": KEYS.status,
    "read skill": KEYS.skill(SKILL),
    "delete skill": f"{KEYS.skill(SKILL)}?delete=1",
    "learn": KEYS.learn(SKILL),
    "execute": KEYS.execute(SKILL),
    "list demos": KEYS.demos,
    "delete demo": f"{KEYS.demos}?delete=1",
    "record": KEYS.record,
    "stop robot": KEYS.robot_stop,
}
PUTS = {
    "tracker sample": KEYS.tracker_pose("tool1"),
    "robot state": KEYS.robot_state,
    "setpoint": KEYS.robot_setpoint,
    "event": KEYS.events,
    "pose as service": KEYS.alive_service,
    "ros2 pose": ROS2_POSE,
}
SUBSCRIPTIONS = {
    "setpoints": KEYS.robot_setpoint,
    "robot states": KEYS.robot_state,
    "events": KEYS.events,
    "ros2 joint setpoints": f"0/joint_setpoints/{ROS2_JOINTS}",
    "ros2 joint states": f"0/joint_states/{ROS2_JOINTS}",
}

# The rights each role has in service-*-acl.json5; everything else must be denied.
ALLOWED = {
    "tracker1": {
        *("tracker sample", "record", "announce"),
        *("list skills", "status", "events", "alive"),
    },
    "robot-driver": {
        *("robot state", "setpoints", "announce"),
        *("list skills", "status", "events", "alive"),
    },
    "operator1": {*QUERIES, "setpoints", "events", "alive"},
    "viewer1": {"list skills", "status", "events", "alive"},
    # The executor's control process: a Zenoh client of the service with the service's own
    # config and identity; it streams setpoints and follows the robot state.
    "service": {"setpoint", "robot states", "events", "alive"},
    # The ROS 2 side of the bridge: its topics and its graph, nothing of skillcell's keys.
    "ros2-router": {"ros2 pose", "ros2 joint setpoints", "ros2 joint states", "ros2 graph"},
}
EVERYTHING = {*QUERIES, *PUTS, *SUBSCRIPTIONS, "alive", "announce", "ros2 graph", "ros2 announce"}


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_pki(tmp_path_factory.mktemp("pki"))


@pytest.fixture
def deployment(tmp_path: Path, pki: Path) -> Deployment:
    return Deployment(root=tmp_path, pki=pki, port=free_port())


def service_side(config: Path, seconds: float = 40.0) -> list[str]:
    """A listener that declares what the service declares, publishes setpoints and events."""
    return listener(
        config,
        subs=[
            KEYS.tracker_pose_all,
            KEYS.robot_state,
            KEYS.robot_setpoint,
            KEYS.events,
            KEYS.alive_service,
            ROS2_POSE,
        ],
        queryables=[
            KEYS.skills,
            KEYS.skill_any,
            KEYS.learn_any,
            KEYS.execute_any,
            KEYS.demos,
            KEYS.demos_of_any,
            KEYS.record,
            KEYS.status,
            KEYS.robot_stop,
        ],
        # What the service sends out: setpoints, events, and the driver's states it routes.
        publish=(KEYS.robot_setpoint, KEYS.robot_state, KEYS.events, *ros2_joint_keys()),
        tokens=(KEYS.alive_service, ROS2_NODE),
        alive_subs=(f"{KEYS.prefix}/alive/**", ROS2_GRAPH),
        seconds=seconds,
    )


def ros2_joint_keys() -> list[str]:
    return [key for name, key in SUBSCRIPTIONS.items() if name.startswith("ros2 ")]


def ros2_token(device: str) -> str:
    """A ROS 2 node token a device could declare (the bridge needs none: denied)."""
    return f"@ros2_lv/0/{device.encode().hex()}/0/0/NN/%/%/node"


def device_actions(device: str) -> list[str]:
    tag = device.encode().hex()
    actions = [f"sub:{key}" for key in SUBSCRIPTIONS.values()]
    # Let the service's declarations reach the device: a put with no known subscriber is
    # dropped by the sender.
    actions += ["sleep:0.5"]
    actions += [f"put:{key}={tag}" for key in PUTS.values()]
    actions += [f"get:{selector}" for selector in QUERIES.values()]
    # Ask who is alive before declaring tokens of our own (a session sees its own tokens).
    actions += [f"alive:{KEYS.prefix}/alive/**", f"alive:{ROS2_GRAPH}"]
    actions += [f"token:{KEYS.alive(device)}", f"token:{KEYS.alive_service}"]
    actions += [f"token:{ros2_token(device)}", "sleep:1.0"]
    return actions


def what_got_through(service: Probe, device: Probe, device_name: str) -> set[str]:
    """The device's actions that had an effect: replies, received samples, accepted puts."""
    done: set[str] = set()
    replied = {e["selector"] for e in device.named("get_done") if e["replies"] > 0}
    answers = {e["payload"] for e in device.named("reply") if e["ok"]}
    for name, selector in QUERIES.items():
        if selector in replied:
            assert f"reply:{selector.split('?')[0]}".encode().hex() in answers
            done.add(name)
    tag = device_name.encode().hex()
    # A session's own puts reach its own subscribers: count only what came from the service.
    received = {e["key"] for e in device.named("sample") if e["payload"] != tag}
    done |= {name for name, key in SUBSCRIPTIONS.items() if key in received}
    seen = {e["key"] for e in device.named("alive") if e["tokens"] > 0}
    if f"{KEYS.prefix}/alive/**" in seen:
        done.add("alive")
    if ROS2_GRAPH in seen:
        done.add("ros2 graph")
    stored = {e["key"] for e in service.named("sample") if e["payload"] == tag}
    done |= {name for name, key in PUTS.items() if key in stored}
    tokens = {e["key"] for e in service.named("token") if e["kind"] == "put"}
    if KEYS.alive(device_name) in tokens:
        done.add("announce")
    if ros2_token(device_name) in tokens:
        done.add("ros2 announce")
    return done


def run_matrix(
    service_config: Path,
    device_configs: dict[str, Path],
    settings: dict[str, dict[str, object]] | None = None,
) -> dict[str, set[str]]:
    results: dict[str, set[str]] = {}
    with probes() as started:
        service = Probe(service_side(service_config))
        started.append(service)
        service.wait_for("ready")
        talkers = {}
        for device, config in device_configs.items():
            overrides = (settings or {}).get(device)
            talkers[device] = Probe(
                talker_argv(config, *device_actions(device), settings=overrides)
            )
            started.append(talkers[device])
        for device, probe in talkers.items():
            assert probe.wait_exit(30) == 0, probe.output()
            assert probe.named("connected"), f"{device} did not connect: {probe.output()}"
        # The devices stayed connected for a second after their puts: anything let through
        # has arrived by now (the allowed puts prove the path works).
        time.sleep(0.3)
        for device, probe in talkers.items():
            results[device] = what_got_through(service, probe, device)
        # No device could declare the service's liveliness token (the service's own token is
        # local, so its subscriber sees only remote ones; "announce" shows those arrive).
        service_tokens = [
            e
            for e in service.named("token")
            if e["key"] == KEYS.alive_service and e["kind"] == "put"
        ]
        assert service_tokens == []
    return results


def answered(started: list[Probe], cases: dict[str, Path], selector: str) -> dict[str, bool]:
    """Whether a device with each config gets a reply to ``selector`` (all tried at once)."""
    running = {}
    for name, config in cases.items():
        running[name] = Probe(talker_argv(config, f"get:{selector}", connect_timeout=2.5))
        started.append(running[name])
    for probe in running.values():
        probe.wait_exit(20)
    return {
        name: any(e["replies"] for e in probe.named("get_done")) for name, probe in running.items()
    }


# ---------------------------------------------------------------- the files themselves


def all_examples() -> list[str]:
    return sorted(p.name for p in CONFIGS.glob("*.json5"))


def test_every_example_json5_is_a_valid_zenoh_config(deployment: Deployment) -> None:
    names = all_examples()
    assert {"service-tls.json5", "service-mtls-acl.json5", "service-usrpwd-acl.json5"} <= set(names)
    deployment.write_dictionary()
    for name in names:
        conf = zenoh.Config.from_file(str(deployment.config(name)))
        # Every example is TLS-only and never scouts by multicast.
        assert json.loads(conf.get_json("transport/link/protocols")) == ["tls"], name
        assert json.loads(conf.get_json("scouting/multicast/enabled")) is False, name


def test_no_private_key_or_real_password_is_committed() -> None:
    for path in CONFIGS.iterdir():
        text = path.read_text()
        assert "PRIVATE KEY" not in text, path
        for match in re.finditer(r'password:\s*"([^"]*)"', text):
            assert match.group(1).startswith("CHANGE-ME-"), path


def test_mtls_and_usrpwd_services_enforce_the_same_rules(deployment: Deployment) -> None:
    deployment.write_dictionary()
    mtls = zenoh.Config.from_file(str(deployment.config("service-mtls-acl.json5")))
    usrpwd = zenoh.Config.from_file(str(deployment.config("service-usrpwd-acl.json5")))
    for key in ("access_control/rules", "access_control/policies", "access_control/enabled"):
        assert json.loads(mtls.get_json(key)) == json.loads(usrpwd.get_json(key)), key
    assert json.loads(mtls.get_json("access_control/default_permission")) == "deny"
    ids = lambda conf: [s["id"] for s in json.loads(conf.get_json("access_control/subjects"))]  # noqa: E731
    assert ids(mtls) == ids(usrpwd)


# ---------------------------------------------------------------- TLS and mutual TLS


def test_tls_service_accepts_a_device_that_trusts_the_ca_only_over_tls(
    deployment: Deployment,
) -> None:
    with probes() as started:
        service = serve_probe(started, deployment.config("service-tls.json5"), ["demo/q"])
        cases = {
            "good": deployment.config("client-tls.json5"),
            "plain tcp": deployment.config(
                "client-tls.json5",
                **{
                    '["tls/127.0.0.1': '["tcp/127.0.0.1',
                    'protocols: ["tls"]': 'protocols: ["tcp"]',
                },
            ),
            "wrong ca": deployment.config("client-tls.json5", **{"/ca.pem": "/rogue-ca.pem"}),
        }
        reached = answered(started, cases, "demo/q")
        assert reached == {"good": True, "plain tcp": False, "wrong ca": False}
        assert [e["selector"] for e in service.named("query")] == ["demo/q"]


def test_mtls_service_refuses_devices_without_a_cell_certificate(deployment: Deployment) -> None:
    with probes() as started:
        serve_probe(started, deployment.config("service-mtls-acl.json5"), [KEYS.status])
        viewer = "viewer1-mtls.json5"
        cases = {
            "own certificate": deployment.config(viewer),
            # Same CN, signed by a CA the cell does not trust.
            "look-alike certificate": deployment.config(
                viewer,
                **{
                    "/viewer1.pem": "/rogue-operator1.pem",
                    "/viewer1-key.pem": "/rogue-operator1-key.pem",
                },
            ),
            "no certificate": deployment.config(
                viewer, **{"enable_mtls: true,": "enable_mtls: false,"}
            ),
        }
        reached = answered(started, cases, KEYS.status)
        assert reached == {
            "own certificate": True,
            "look-alike certificate": False,
            "no certificate": False,
        }


# ---------------------------------------------------------------- access control


@pytest.mark.parametrize("scheme", sorted(SERVICE_CONFIGS))
def test_access_control_gives_each_device_exactly_its_role(
    deployment: Deployment, scheme: str
) -> None:
    deployment.write_dictionary()
    service = SERVICE_CONFIGS[scheme]
    devices = {d: deployment.config(f"{d}-{scheme}.json5") for d in DEVICES}
    devices["service"] = deployment.config(service)
    results = run_matrix(
        deployment.config(service), devices, {"service": as_control_process(deployment)}
    )
    for device in devices:
        assert results[device] == ALLOWED[device], device
    assert all(r <= EVERYTHING for r in results.values())


def test_usrpwd_service_refuses_wrong_passwords_and_unknown_users(deployment: Deployment) -> None:
    deployment.write_dictionary()
    with probes() as started:
        serve_probe(started, deployment.config("service-usrpwd-acl.json5"), [KEYS.status])
        operator = "operator1-usrpwd.json5"
        # The placeholder becomes this run's password unless a case replaces it first.
        cases = {
            "right password": deployment.config(operator),
            "wrong password": deployment.config(
                operator, **{"CHANGE-ME-operator1": "not-the-password"}
            ),
            "unknown user": deployment.config(
                operator, **{'user: "operator1"': 'user: "intruder"'}
            ),
            "no credentials": deployment.config(
                operator, **{'usrpwd: { user: "operator1", password: "CHANGE-ME-operator1" },': ""}
            ),
        }
        reached = answered(started, cases, KEYS.status)
        assert reached == {
            "right password": True,
            "wrong password": False,
            "unknown user": False,
            "no credentials": False,
        }


def test_devices_refuse_a_service_whose_certificate_names_another_host(
    deployment: Deployment,
) -> None:
    # The service certificate names 127.0.0.1 and localhost only; serve it on 127.0.0.2.
    other_host = {"tls/127.0.0.1:": "tls/127.0.0.2:"}
    with probes() as started:
        serve_probe(started, deployment.config("service-tls.json5", **other_host), ["q"])
        checked = deployment.config("client-tls.json5", **other_host)
        unchecked = deployment.config(
            "client-tls.json5",
            **other_host,
            **{"verify_name_on_connect: true": "verify_name_on_connect: false"},
        )
        reached = answered(started, {"name checked": checked, "name not checked": unchecked}, "q")
        # Reachable and CA-signed, yet refused: the name check is what protects the device.
        assert reached == {"name checked": False, "name not checked": True}
