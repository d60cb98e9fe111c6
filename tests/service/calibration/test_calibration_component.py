"""The cell calibration in the service: the versioned table, solving a request, planning's view."""

from __future__ import annotations

import math
import sqlite3

import numpy as np
import pinocchio as pin
import pytest

from skillcell.proto import skillcell_pb2 as pb
from skillcell.robot.calibration import CellCalibration
from skillcell.robot.calibration_poses import generate_calibration_poses
from skillcell.robot.handeye import HandEyeError, HandEyeResult, se3_distance
from skillcell.robot.joint_move import JointMove, plan_joint_move
from skillcell.robot.limits import JointLimits
from skillcell.robot.model import RobotModel
from skillcell.robot.plan import PlanError
from skillcell.service.calibration.component import (
    CalibrationSettings,
    CalibrationTable,
    calibration_message,
    calibration_toml,
    current_calibration,
    pose_message,
    pose_se3,
    solve_request,
)
from skillcell.service.calibration.procedure import average_pose
from skillcell.service.sim.marker import MarkerTruth, parse_frame
from skillcell.service.storage import store as store_module
from skillcell.service.storage.store import NotFoundError, Store

TRUTH = MarkerTruth(
    parse_frame("0.47,0.018,-0.238,1.2,-0.8,92.0"), parse_frame("0.025,-0.03,0.07,12,-6,25")
)


@pytest.fixture(scope="module")
def ur5() -> RobotModel:
    return RobotModel.load("ur5")


@pytest.fixture(scope="module")
def request_message(ur5) -> pb.CalibrationRequest:
    prior = CellCalibration.default("ur5").base_T_tracker.to_se3()
    poses = generate_calibration_poses(ur5, prior)
    rng = np.random.default_rng(3)
    message = pb.CalibrationRequest(robot="ur5", marker="m1")
    for q, flange in zip(poses.q, poses.base_T_flange, strict=True):
        mean, spread = average_pose([TRUTH.measure(flange, rng) for _ in range(20)])
        pose = message.poses.add(q=q.tolist(), n_samples=20, spread_mm=spread * 1e3)
        pose.tracker_T_marker.CopyFrom(pose_message(mean))
    return message


def test_a_request_solves_to_the_truth(ur5, request_message):
    result = solve_request(request_message, ur5, CalibrationSettings())
    assert isinstance(result, HandEyeResult), result
    distance, angle = se3_distance(result.base_T_tracker, TRUTH.base_T_tracker)
    assert distance < 0.2e-3 and math.degrees(angle) < 0.05
    message = calibration_message(result, "ur5", "m1")
    assert message.n_poses == 12 and len(message.residuals) == 12
    assert message.worst_pose == result.worst_pose
    assert se3_distance(pose_se3(message.base_T_tracker), result.base_T_tracker)[0] < 1e-12


def test_a_bad_request_is_an_error_value(ur5, request_message):
    short = pb.CalibrationRequest()
    short.CopyFrom(request_message)
    short.poses[3].q.pop()
    result = solve_request(short, ur5, CalibrationSettings())
    assert isinstance(result, HandEyeError) and result.pose == 3 and "6 finite" in result.reason
    zero = pb.CalibrationRequest()
    zero.CopyFrom(request_message)
    zero.poses[1].tracker_T_marker.orientation.Clear()
    result = solve_request(zero, ur5, CalibrationSettings())
    assert isinstance(result, HandEyeError) and "quaternion" in result.reason
    strict = pb.CalibrationRequest()
    strict.CopyFrom(request_message)
    strict.max_position_residual_mm = 1e-4
    result = solve_request(strict, ur5, CalibrationSettings())
    assert isinstance(result, HandEyeError) and result.kind == "residual"


def test_the_table_versions_calibrations_and_planning_uses_the_newest(
    tmp_path, ur5, request_message
):
    store = Store(tmp_path / "db.sqlite")
    configured = CellCalibration.default("ur5")
    assert current_calibration(store, configured) == (configured, 0)
    table = CalibrationTable(store)
    with pytest.raises(NotFoundError, match="no cell calibration"):
        table.get()
    result = solve_request(request_message, ur5, CalibrationSettings())
    first = table.add(calibration_message(result, "ur5", "m1"), request_message)
    second = table.add(calibration_message(result, "ur5", "m1"), request_message)
    assert (first, second) == (1, 2) and table.newest_version() == 2
    assert table.get().version == 2 and table.get(1).version == 1
    with pytest.raises(NotFoundError, match="version 7"):
        table.get(7)
    planned, version = current_calibration(store, configured)
    assert version == 2
    assert planned.flange_T_tcp == configured.flange_T_tcp  # only the tracker frame changes
    assert se3_distance(planned.base_T_tracker.to_se3(), result.base_T_tracker)[0] < 1e-12
    # The TOML export loads as a calibration file with the same frame.
    path = tmp_path / "calibration.toml"
    path.write_text(calibration_toml(configured, table.get()))
    loaded = CellCalibration.load(path)
    assert se3_distance(loaded.base_T_tracker.to_se3(), result.base_T_tracker)[0] < 1e-12
    # Deleting the newest does not reuse its number (AUTOINCREMENT).
    with store.transaction() as con:
        con.execute("DELETE FROM cell_calibrations WHERE version = 2")
    third = table.add(calibration_message(result, "ur5", "m1"), request_message)
    assert third == 3
    store.close()


def test_an_older_data_folder_gains_the_table_without_a_migration(tmp_path):
    path = tmp_path / "old.sqlite"
    raw = sqlite3.connect(path)
    raw.executescript(store_module._MIGRATIONS[0] + "PRAGMA user_version = 1;")
    raw.commit()
    raw.close()
    store = Store(path)
    version = store.schema_version
    CalibrationTable(store)
    CalibrationTable(store)  # idempotent
    assert store.schema_version == version
    tables = {r[0] for r in store.connection().execute("SELECT name FROM sqlite_master")}
    assert "cell_calibrations" in tables
    store.close()


def test_a_joint_move_holds_its_target_and_refuses_what_is_outside(ur5):
    limits = JointLimits.for_robot(ur5)
    target = ur5.home + 0.3
    move = plan_joint_move(ur5.home, target, limits, 0.3, 500.0)
    assert isinstance(move, JointMove) and move.duration > 0.2
    np.testing.assert_array_equal(move.reference.q, [target, target])
    assert not move.reference.qd.any() and move.reference.duration == pytest.approx(1 / 500)
    outside = ur5.home.copy()
    outside[1] = limits.upper[1]
    refused = plan_joint_move(ur5.home, outside, limits)
    assert (
        isinstance(refused, PlanError) and refused.kind == "limits" and "joint 1" in refused.reason
    )
    assert plan_joint_move(ur5.home, ur5.home[:3], limits).kind == "invalid_request"
    assert plan_joint_move(ur5.home, target, limits, 1.5).kind == "invalid_request"


def test_the_simulated_tracker_measures_in_its_own_frame():
    flange = pin.SE3(pin.rpy.rpyToMatrix(3.0, 0.1, 0.2), np.array([0.4, 0.1, 0.2]))
    exact = TRUTH.measure(flange)
    base_T_marker = flange * TRUTH.flange_T_marker
    assert se3_distance(TRUTH.base_T_tracker * exact, base_T_marker)[0] < 1e-12
    rng = np.random.default_rng(0)
    noisy = [TRUTH.measure(flange, rng) for _ in range(2000)]
    offsets = np.array([n.translation - exact.translation for n in noisy])
    np.testing.assert_allclose(offsets.std(axis=0), 1e-4, rtol=0.1)
    mean, spread = average_pose(noisy)
    assert se3_distance(mean, exact)[0] < 1e-5
    assert spread == pytest.approx(math.sqrt(3) * 1e-4, rel=0.1)


def test_thresholds_come_from_the_config_section():
    from skillcell.service.node.config import ConfigError

    settings = CalibrationSettings.from_values({"max_position_residual_mm": 2, "marker": "m"})
    assert settings.max_position_residual_mm == 2.0 and settings.max_rotation_residual_deg == 0.5
    with pytest.raises(ConfigError, match="max_rotation_residual_deg"):
        CalibrationSettings.from_values({"max_rotation_residual_deg": "x"})
    with pytest.raises(ConfigError, match="positive"):
        CalibrationSettings.from_values({"max_position_residual_mm": -1.0})


def test_a_pose_that_stands_out_is_asked_again_then_left_out(tmp_path, request_message):
    """Over the real queryable (a Service in this process with the Calibrator, a client on
    loopback, SQLite): with ``remeasure_suspect`` the service names the pose and stores
    nothing; measured again and good, nothing is left out; bad again, it is left out, named in
    the stored calibration, and the figures are those of the other poses."""
    from harness.inprocess import InProcessService, loopback_config
    from harness.processes import poll_until
    from skillcell.service.calibration.component import Calibrator
    from skillcell.service.client.session import ClientError

    bad_index = 4
    bad = pb.CalibrationRequest()
    bad.CopyFrom(request_message)
    glitch = pose_se3(bad.poses[bad_index].tracker_T_marker)
    glitch = pin.SE3(glitch.rotation, glitch.translation + np.array([0.004, -0.003, 0.0]))
    bad.poses[bad_index].tracker_T_marker.CopyFrom(pose_message(glitch))
    bad.remeasure_suspect = True
    with InProcessService(loopback_config(tmp_path / "data"), [Calibrator]) as cell:
        client = cell.client
        first = client.query(client.keys.calibration_solve, pb.CalibrationReply, bad)
        assert not first.accepted and first.kind == "remeasure" and first.pose == bad_index
        assert f"pose {bad_index} stands out" in first.reason
        with pytest.raises(ClientError, match="no cell calibration"):
            client.query(client.keys.calibration, pb.Calibration)  # nothing stored
        # Measured again and good: solved on every pose.
        good = pb.CalibrationRequest()
        good.CopyFrom(request_message)
        good.remeasure_suspect = True
        again = client.query(client.keys.calibration_solve, pb.CalibrationReply, good)
        assert again.accepted and list(again.calibration.left_out) == []
        assert again.calibration.version == 1
        # Bad twice: the client asks without remeasure_suspect, the pose is left out.
        bad.remeasure_suspect = False
        kept = client.query(client.keys.calibration_solve, pb.CalibrationReply, bad)
        assert kept.accepted, kept.reason
        stored = client.query(client.keys.calibration, pb.Calibration)
        assert stored.version == 2 and list(stored.left_out) == [bad_index]
        assert len(stored.left_out_reasons) == 1 and stored.n_poses == 12
        assert stored.residuals[bad_index].position_mm > 3.0  # its residual is still shown
        assert stored.max_position_mm < 1.0  # the figures are over the poses used
        distance, angle = se3_distance(pose_se3(stored.base_T_tracker), TRUTH.base_T_tracker)
        assert distance < 0.3e-3 and math.degrees(angle) < 0.05

        def told() -> bool:
            kinds = cell.events.kinds()
            return "calibration.remeasure" in kinds and kinds.count("calibration.stored") == 2

        assert poll_until(told, 10.0), cell.events.kinds()
