"""Checks of what an outside reader (tests/foxglove/js) reports of Foxglove messages: the
transform tree, the robot's look, and link poses against Pinocchio's forward kinematics."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from skillcell.robot.model import RobotModel
from skillcell.service.files import foxglove as fx
from skillcell.service.files import glb


def assert_tree(report: dict, scene: fx.CellScene) -> None:
    """One root (``world``), every frame reaches it, every spatial message names a frame of it,
    each child has one parent."""
    assert report["roots"] == [fx.WORLD]
    assert report["unknownFrames"] == []
    assert set(report["rootOf"].values()) == {fx.WORLD}
    assert all(len(parents) == 1 for parents in report["parents"].values())
    assert set(scene.frame_names) | {fx.TRACKER, fx.WORKPIECE} <= set(report["parents"])


def assert_robot_look(report: dict, robot: RobotModel) -> None:
    models = report["models"]
    assert len(models) == len(robot.visual_model.geometryObjects)
    assert {m["media"] for m in models} == {glb.MEDIA_TYPE}
    assert {m["magic"] for m in models} == {"glTF"} and all(m["bytes"] > 1000 for m in models)
    assert {m["frame"] for m in models} <= set(report["parents"])


def assert_poses_match_fk(sample: dict, robot: RobotModel, q: np.ndarray) -> None:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, np.asarray(q, dtype=float))
    for name, pose in sample.items():
        index = robot.tcp_frame_id if name == fx.TCP else robot.model.getFrameId(name)
        expected = data.oMf[index]
        assert np.allclose(pose["p"], expected.translation, atol=1e-12), name
        got = pin.Quaternion(pose["q"][3], *pose["q"][:3]).matrix()
        assert np.allclose(got, expected.rotation, atol=1e-12), name


def assert_samples_match_fk(report: dict, robot: RobotModel, minimum: int) -> None:
    """Each sampled /tf against Pinocchio's FK of the /joints/state of the same instant."""
    samples = [s for s in report["samples"] if fx.TCP in s["poses"]]
    assert len(samples) >= minimum
    for sample in samples:
        joints = sample["joints"]
        assert joints["stamp"] == sample["stamp"]  # the same instant
        q = np.array([joints["position"][name] for name in robot.joint_names])
        assert_poses_match_fk(sample["poses"], robot, q)
