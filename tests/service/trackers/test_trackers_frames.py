"""A system's axes and units onto the tracker frame (Z up, metres), and the stream counts."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skillcell.service.trackers.frames import (
    FrameConvention,
    FrameError,
    axes_from_screen,
    parse_axes,
)
from skillcell.service.trackers.settings import parse_body, settings_from
from skillcell.service.trackers.stats import FrameStats


def test_motive_y_up_becomes_z_up():
    convention = FrameConvention("x,-z,y", "m")
    # Motive: y is up, z points toward the viewer; up must become the tracker's z.
    np.testing.assert_allclose(convention.positions([0.0, 1.0, 0.0]), [0.0, 0.0, 1.0])
    np.testing.assert_allclose(convention.positions([0.0, 0.0, 1.0]), [0.0, -1.0, 0.0])
    # It is the rotation of +90 degrees about x, checked against scipy's.
    expected = Rotation.from_euler("x", 90, degrees=True).as_matrix()
    np.testing.assert_allclose(convention.rotation, expected, atol=1e-12)


def test_orientations_turn_on_the_left_and_match_scipy():
    rng = np.random.default_rng(4)
    convention = FrameConvention("x,-z,y", "mm")
    system_R_body = Rotation.random(20, random_state=rng)
    positions = rng.normal(size=(20, 3)) * 500
    got = convention.orientations(system_R_body.as_quat())
    expected = Rotation.from_matrix(convention.rotation) * system_R_body
    assert np.allclose(np.abs(np.sum(got * expected.as_quat(), axis=1)), 1.0)
    np.testing.assert_allclose(
        convention.positions(positions), positions @ convention.rotation.T / 1000
    )
    # The per-frame path in plain floats gives the same numbers.
    for p, q, gp, gq in zip(
        positions, system_R_body.as_quat(), convention.positions(positions), got, strict=True
    ):
        fp, fq = convention.pose(tuple(p), tuple(q))
        np.testing.assert_allclose(fp, gp, rtol=1e-12)
        np.testing.assert_allclose(fq, gq, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize(
    ("spec", "message"),
    [("x,y", "three"), ("x,x,z", "once"), ("x,y,-z", "mirror"), ("x,w,z", "not one of")],
)
def test_a_bad_mapping_is_refused(spec, message):
    with pytest.raises(FrameError, match=message):
        parse_axes(spec)


def test_unknown_units_are_refused():
    with pytest.raises(FrameError, match="units"):
        FrameConvention("x,y,z", "inch")


def test_screen_axes_of_c3d_exports():
    assert axes_from_screen("+X", "+Z") == "x,y,z"  # Vicon Nexus, Qualisys
    assert axes_from_screen("+X", "+Y") == "x,-z,y"  # Motive: Y up
    with pytest.raises(FrameError, match="same axis"):
        axes_from_screen("+Y", "-Y")


def test_settings_defaults_and_refusals():
    settings = settings_from({"system": "optitrack", "bodies": ["wand=tool1"]})
    assert settings.frames.axes == "x,-z,y" and settings.bridge == "optitrack"
    assert settings_from({"system": "vicon", "bodies": ["t"]}).frames.axes == "x,y,z"
    assert settings.repeated_poses == "lost"  # a held pose is a lost body...
    assert settings_from({"system": "mock", "bodies": ["t"]}).repeated_poses == "keep"  # still
    with pytest.raises(ValueError, match="one of"):
        settings_from({"system": "kinect", "bodies": ["t"]})
    with pytest.raises(ValueError, match="unknown key"):
        settings_from({"system": "mock", "bodies": ["t"], "axis": "x,y,z"})
    with pytest.raises(ValueError, match="same tool"):
        settings_from({"system": "mock", "bodies": ["a=t", "b=t"]})
    with pytest.raises(ValueError, match="NAME=TOOL"):
        parse_body("Wand 2")  # not a key chunk: it must be mapped


def test_lost_frames_and_bodies_are_counted():
    stats = FrameStats(("a", "b"), rate_hz=100.0)
    t = 0.0
    for i in range(50):
        t += 0.03 if i == 20 else 0.01  # one interval of three periods: two frames lost
        stats.frame(t, ("b",) if 30 <= i < 40 else ())
    details = stats.details(t)
    assert details["lost_frames"] == "2"
    assert details["lost_a"] == "0" and details["lost_b"] == "10"
    assert 90 < float(details["rate_hz"]) < 100
