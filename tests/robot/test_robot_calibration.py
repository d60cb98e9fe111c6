"""Loading the cell calibration: a TOML file of frames, or the robot's default layout."""

from __future__ import annotations

import pytest

from skillcell.robot.calibration import CalibrationError, CellCalibration, Frame


def test_no_file_is_the_robot_s_default_layout():
    assert CellCalibration.load(None, "panda") == CellCalibration.default("panda")
    assert CellCalibration.load("", "ur5") == CellCalibration.default("ur5")


def test_a_file_sets_its_frames_and_the_others_keep_the_defaults(tmp_path):
    path = tmp_path / "cell.toml"
    path.write_text("[placement]\nposition = [0.0, 0.05, 0.0]\n")
    loaded = CellCalibration.load(path, "ur5")
    default = CellCalibration.default("ur5")
    assert loaded.placement.position == pytest.approx((0.0, 0.05, 0.0))
    assert loaded.base_T_tracker == default.base_T_tracker
    assert loaded.placement != Frame()


def test_unknown_frames_and_missing_files_are_errors(tmp_path):
    path = tmp_path / "cell.toml"
    path.write_text("[bogus]\nposition = [0.0, 0.0, 0.0]\n")
    with pytest.raises(CalibrationError, match="bogus"):
        CellCalibration.load(path)
    with pytest.raises(OSError):
        CellCalibration.load(tmp_path / "missing.toml")
