"""The fleet's pure parts: router config, fleet keys, a copied skill's report and trajectory
back from the wire, and naming the unreachable part of a refused copy."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import zenoh

from skillcell.learning.skill import (
    ExcludedDemo,
    FeatureSetScore,
    GeneralizedTrajectory,
    LearnReport,
    ProcessProfile,
    ProcessSwitch,
)
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import cell_of_key, fleet_key
from skillcell.service.client.session import _unreachable
from skillcell.service.executor.planning import PlanFailure
from skillcell.service.library.skill_copy import failing_segment, refusal
from skillcell.service.node.config import ZenohSection, load
from skillcell.service.node.zenoh_config import endpoints_of, router_config, worker_config
from skillcell.service.storage.records import (
    report_from_message,
    report_message,
    trajectory_from_messages,
    trajectory_messages,
)
from skillcell.service.storage.store import SkillRecord

ROOT = Path(__file__).resolve().parents[3]


def test_router_config_is_a_router_on_its_listen_endpoints() -> None:
    conf = router_config(ZenohSection(listen=["tcp/127.0.0.1:7446"]))
    assert json.loads(conf.get_json("mode")) == "router"
    assert endpoints_of(conf, "listen") == ["tcp/127.0.0.1:7446"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    override = router_config(ZenohSection(), listen=["tcp/127.0.0.1:9000"])
    assert endpoints_of(override, "listen") == ["tcp/127.0.0.1:9000"]


def test_router_config_takes_a_zenoh_file_like_the_service(tmp_path: Path) -> None:
    conf = router_config(ZenohSection(config_file=str(ROOT / "configs/fleet/zenohd-router.json5")))
    assert json.loads(conf.get_json("mode")) == "router"
    assert endpoints_of(conf, "listen") == ["tcp/10.10.0.1:7446"]
    with pytest.raises(ValueError, match="not found"):
        router_config(ZenohSection(config_file=str(tmp_path / "missing.json5")))


def test_example_configs_load() -> None:
    # The cell reaches the plant router through its uplink on the same computer.
    uplink = load(ROOT / "configs/fleet/uplink.toml").zenoh
    assert load(ROOT / "configs/fleet/cell.toml").zenoh.connect == uplink.listen
    assert uplink.connect == ["tcp/router.plant:7446"]
    uplink_conf = router_config(uplink)
    assert endpoints_of(uplink_conf, "connect") == ["tcp/router.plant:7446"]
    assert load(ROOT / "configs/fleet/router.toml").zenoh.listen == ["tcp/10.10.0.1:7446"]


def test_an_unreachable_router_is_named_and_over_tls_the_handshake_too() -> None:
    error = zenoh.ZError("Unable to connect to any of [...]. Timeout!")
    plain = worker_config(ZenohSection(), connect=["tcp/127.0.0.1:9"])
    said = _unreachable(plain, ["tcp/127.0.0.1:9"], error)
    assert said.startswith("cannot reach the router at tcp/127.0.0.1:9: Unable to connect")
    assert "handshake" not in said
    assert _unreachable(plain, None, error).startswith("cannot reach the service: ")
    tls = worker_config(ZenohSection(), connect=["tls/127.0.0.1:9"])
    assert "refused handshake" in _unreachable(tls, ["tls/127.0.0.1:9"], error)


def test_fleet_keys() -> None:
    assert fleet_key("skills") == "skillcell/*/skills"
    assert cell_of_key("skillcell/cellB/skills") == "cellB"
    assert cell_of_key("skillcell/*/skills") is None
    assert cell_of_key("other/cellB/skills") is None


def _record() -> SkillRecord:
    report = LearnReport(
        "pos,vel", 4, 5, 4, FeatureSetScore((0.9, 0.8, 0.95)), FeatureSetScore((0.7, 0.6, 0.8)),
        1, ((0.1, 0.5), (0.2, 0.6), (0.3, 0.7)), {"total": 1.5}, ("a warning",), (0, 2, 3),
        (ExcludedDemo(1, "demo 8", 4.2, "too far"),), 8, 1,
        (ProcessSwitch(True, 0.25, 10.0, 1.5, 3), ProcessSwitch(False, 0.75, 40.0, 2.0, 3)), 3,
    )  # fmt: skip
    return SkillRecord(
        name="paint", version=3, created=1.0, task="painting", features="pos,vel",
        demo_ids=(7, 8, 9, 10), crf_mean=0.88, crf_std=0.06, n_keypoints=5, duration=2.0,
        report=report, n_versions=3,
    )  # fmt: skip


def test_a_report_survives_the_wire() -> None:
    record = _record()
    report, demo_ids = report_from_message(report_message(record))
    assert demo_ids == [7, 8, 9, 10]
    assert report == record.report


def test_a_trajectory_survives_the_wire_and_bad_ones_are_refused() -> None:
    times = np.linspace(0.0, 1.0, 5)
    positions = np.column_stack([times, times**2, np.zeros(5)])
    trajectory = GeneralizedTrajectory.from_path(times, positions)
    back = trajectory_from_messages(*trajectory_messages(trajectory))
    assert np.array_equal(back.positions, trajectory.positions)
    assert np.array_equal(back.keypoint_times, trajectory.keypoint_times)
    path, keypoints = trajectory_messages(trajectory)
    del path.positions[-1]
    with pytest.raises(ValueError, match="3 position"):
        trajectory_from_messages(path, keypoints)
    path, keypoints = trajectory_messages(trajectory)
    path.positions[0] = float("nan")
    with pytest.raises(ValueError, match="not finite"):
        trajectory_from_messages(path, keypoints)
    path, keypoints = trajectory_messages(trajectory)
    path.times[1] = 0.0
    with pytest.raises(ValueError, match="increase"):
        trajectory_from_messages(path, keypoints)


def test_a_process_signal_survives_the_wire_and_a_broken_one_is_refused() -> None:
    times = np.linspace(0.0, 1.0, 5)
    positions = np.column_stack([times, times**2, np.zeros(5)])
    level = np.array([0.0, 0.8, 0.8, 0.0, 0.0])
    profile = ProcessProfile(
        switch_times=np.array([0.25, 0.75]), switch_on=np.array([True, False]), level=level,
        switch_path=np.array([0.01, 0.04]), spread=np.array([0.0015, 0.002]),
        n_demos=np.array([3, 3]), n_signal_demos=3,
    )  # fmt: skip
    trajectory = replace(GeneralizedTrajectory.from_path(times, positions), process=profile)
    wire_report = report_message(_record())  # its switches are the profile's
    back = trajectory_from_messages(*trajectory_messages(trajectory), wire_report)
    for name in ("switch_times", "switch_on", "level", "switch_path", "spread", "n_demos"):
        np.testing.assert_allclose(getattr(back.process, name), getattr(profile, name))
    assert back.process.n_signal_demos == 3
    path, keypoints = trajectory_messages(trajectory)
    with pytest.raises(ValueError, match="switching points"):
        trajectory_from_messages(path, keypoints)  # levels without the report's switches
    del path.process_level[-1]
    with pytest.raises(ValueError, match="4 levels for 5 samples"):
        trajectory_from_messages(path, keypoints, wire_report)


def test_a_refusal_names_the_unreachable_part() -> None:
    times = np.linspace(0.0, 4.0, 41)
    trajectory = GeneralizedTrajectory(
        times, np.zeros((41, 3)), None, np.array([0.0, 1.0, 2.0, 4.0]), np.zeros((4, 3))
    )
    assert failing_segment(trajectory, 1.5) == "key points 1-2"
    assert failing_segment(trajectory, 4.0) == "after key point 3"
    pose = pb.Pose(position=pb.Vector3(x=1.9, y=0.0, z=0.1))
    reply = refusal(trajectory, PlanFailure("unreachable: no IK solution", 15, pose))
    assert not reply.accepted and reply.failing_waypoint == 15
    assert reply.failing_segment == "key points 1-2"
    assert reply.failing_time == pytest.approx(1.5)
    assert reply.reason.startswith("cannot reach sample 15 at 1.50 s (key points 1-2)")
    assert "(1.900, 0.000, 0.100) m" in reply.reason
    plain = refusal(trajectory, PlanFailure("limits: too fast"))
    assert plain.reason == "limits: too fast" and not plain.HasField("failing_waypoint")


def test_the_router_acl_example_is_the_mtls_router_plus_access_control() -> None:
    # router-mtls-acl.json5 repeats router-mtls.json5's listener and TLS block (json5 has no
    # include); the plant test runs the ACL file, so this keeps the two alike.
    plain = zenoh.Config.from_file(str(ROOT / "configs/fleet/router-mtls.json5"))
    acl = zenoh.Config.from_file(str(ROOT / "configs/fleet/router-mtls-acl.json5"))
    for key in ("mode", "listen", "connect", "scouting", "transport"):
        assert json.loads(acl.get_json(key)) == json.loads(plain.get_json(key)), key
    control = json.loads(acl.get_json("access_control"))
    assert control["enabled"] is True and control["default_permission"] == "deny"
    assert json.loads(plain.get_json("access_control/enabled")) is False
    # Subjects by certificate CN only (an interface or zid subject would widen a role).
    for subject in control["subjects"]:
        named = {k for k, v in subject.items() if v is not None}
        assert named == {"id", "cert_common_names"}, subject
