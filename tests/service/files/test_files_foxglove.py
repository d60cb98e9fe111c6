"""Foxglove's schemas in a skill export, read from outside: the file goes through the npm
``@mcap/core`` reader (CRCs checked) and every message through protobufjs with the descriptors
the file embeds (those of ``foxglove-schemas-protobuf``), message by message
(tests/foxglove/js/check_recording.mjs); the transform tree, the frames every spatial message
names, the scene entities and the robot's link poses are checked here against Pinocchio."""

from __future__ import annotations

import json
import re
import struct
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from foxglove_schemas_protobuf.Log_pb2 import Log
from test_files_mcap_export_import import a_skill, add_demo, demo_rows

from harness.foxglove_checks import assert_poses_match_fk, assert_robot_look, assert_tree
from harness.node_checks import run_node
from skillcell.proto import skillcell_pb2 as pb
from skillcell.robot.calibration import CellCalibration, Frame
from skillcell.robot.model import RobotModel
from skillcell.service.files import foxglove as fx
from skillcell.service.files import glb
from skillcell.service.files.mcap_export import ExportRequest, export
from skillcell.service.storage.store import Store

EPOCH = 1_766_300_000.0  # demonstrations stamped on a tracker's Unix clock


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel.load("ur5")


@pytest.fixture(scope="module")
def calibration() -> CellCalibration:
    base = CellCalibration.default("ur5")
    return CellCalibration(
        base_T_tracker=base.base_T_tracker,
        placement=Frame.from_rpy((0.05, -0.02, 0.0), (0.0, 0.0, 0.2)),
    )


def test_a_link_mesh_is_a_glb_of_the_stl_turned_to_y_up(robot):
    mesh = glb.read_stl(_stl(robot))
    data = glb.glb(glb.z_up_to_y_up(mesh), (1, 0, 0, 1))
    magic, version, total = struct.unpack_from("<III", data)
    assert (magic, version, total) == (0x46546C67, 2, len(data))
    length, kind = struct.unpack_from("<II", data, 12)
    document = json.loads(data[20 : 20 + length])
    assert kind == 0x4E4F534A and document["accessors"][0]["count"] == mesh.shape[0] * 3
    start = 20 + length + 8
    positions = np.frombuffer(data, "<f4", mesh.size, start).reshape(-1, 3)
    # Foxglove turns a glTF +90 deg about x (Y-up to Z-up): that brings back the STL's vertices.
    turned = positions @ pin.utils.rotate("x", np.pi / 2).T
    assert np.allclose(turned, mesh.reshape(-1, 3), atol=1e-6)


def _stl(robot: RobotModel):
    for obj in robot.visual_model.geometryObjects:
        twin = obj.meshPath.replace("/visual/", "/collision/").replace(".dae", ".stl")
        return twin
    raise AssertionError("no mesh")


def test_an_event_is_a_foxglove_log_of_the_same_level():
    event = pb.Event(level=pb.Event.WARNING, source="executor", kind="execution.stopped",
                     message="stopped", details={"execution": "3"})  # fmt: skip
    log = fx.log_message(event, 1_500_000_000)
    assert log.level == Log.WARNING and log.name == "executor"
    assert log.message == "[execution.stopped] stopped (execution=3)"
    assert log.timestamp.seconds == 1 and log.timestamp.nanos == 500_000_000


def test_a_state_without_its_joints_is_refused_with_the_reason(robot, calibration):
    scene = fx.CellScene(robot, calibration)
    with pytest.raises(ValueError, match="lacks joints"):
        scene.robot_frames(["elbow_joint"], [0.1], 0)


def test_a_skill_export_read_from_outside_draws_the_cell(tmp_path, robot, calibration):
    store = Store(tmp_path / "s.sqlite")
    try:
        ids = [
            add_demo(store, "paint", demo_rows(120, EPOCH, seed=1)),
            add_demo(store, "paint", demo_rows(90, EPOCH + 600.0, seed=2), tool="gun"),
        ]
        store.store_skill("paint", a_skill(), demo_ids=ids, task="painting")
        scene = fx.CellScene(robot, calibration)
        out = tmp_path / "skill.mcap"
        summary = export(store, ExportRequest(skill="paint"), out, scene)
    finally:
        store.close()
    report = run_node("check_recording.mjs", str(out))
    assert report["messages"] == report["summaryCount"] == summary.n_messages
    topics = report["topics"]
    assert {t: topics[t]["schema"] for t in topics if t.startswith(("/tf", "/scene"))} == {
        "/tf": "foxglove.FrameTransforms", "/scene/robot": "foxglove.SceneUpdate",
        "/scene/demos": "foxglove.SceneUpdate", "/scene/skill": "foxglove.SceneUpdate",
        "/scene/plan": "foxglove.SceneUpdate",
    }  # fmt: skip
    assert_tree(report, scene)
    # One clock: the skill's time line from 0, its demos each from 0 too (not decades).
    assert int(report["start"]) == 0 and int(report["end"]) < 2e9
    entities = report["entities"]
    for demo_id, n in zip(ids, (120, 90), strict=True):
        assert entities[f"/scene/demos:demo/{demo_id}"]["points"] == n
    path = entities["/scene/skill:skill/paint/path"]
    assert path["points"] == 30 and path["frame"] == fx.WORKPIECE
    assert entities["/scene/skill:skill/paint/keypoints"]["spheres"] == 3
    assert entities["/scene/plan:skill/paint/planned_tcp"]["points"] == 30
    assert_robot_look(report, robot)
    # The robot at home, where Pinocchio puts it.
    home = {name: report["latest"][name] for name in scene.frame_names}
    assert_poses_match_fk(home, robot, robot.home)


def test_the_layout_opens_topics_and_joints_the_recordings_have(robot):
    layout = json.loads((Path(__file__).parents[3] / "docs" / "foxglove-layout.json").read_text())
    panels = layout["configById"]
    three_d = panels["3D!cell"]
    assert set(three_d["topics"]) <= set(fx.TOPIC_TYPES) and three_d["followTf"] == fx.WORLD
    assert panels["RosOut!log"]["topicToRender"] == fx.TOPIC_LOG
    paths = [p["value"] for key, panel in panels.items() if key.startswith("Plot!")
             for p in panel["paths"]]  # fmt: skip
    pattern = re.compile(r'^(/joints/(?:state|setpoint))\.joints\[:\]\{name=="(\w+)"\}\.position$')
    matched = [pattern.match(path) for path in paths]
    assert all(matched), paths
    assert {m.group(1) for m in matched} == {fx.TOPIC_JOINT_STATE, fx.TOPIC_JOINT_SETPOINT}
    assert sorted({m.group(2) for m in matched}) == sorted(robot.joint_names)

    # Every panel the layout tree names is configured.
    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)
