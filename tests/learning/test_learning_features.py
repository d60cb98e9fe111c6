import numpy as np
import pytest

from skillcell.learning.demonstration import Demonstration
from skillcell.learning.features import (
    FeatureNormalizer,
    add_context,
    parse_feature_groups,
    raw_features,
    tool_twist,
    velocities,
)
from skillcell.learning.orientation import rotvec_to_quaternion


def test_velocity_of_a_noisy_line_is_close_to_the_true_speed():
    rng = np.random.default_rng(0)
    times = np.arange(500) / 100.0
    positions = np.column_stack([0.3 * times, -0.1 * times, np.zeros_like(times)])
    noisy = positions + 0.5e-3 * rng.standard_normal(positions.shape)
    smooth = velocities(times, noisy, window_s=0.15)
    naive = np.gradient(noisy, times, axis=0)
    truth = np.array([0.3, -0.1, 0.0])
    assert np.abs(smooth - truth).max() < 0.05
    # The filter beats plain differences on tracker noise by a wide margin.
    assert np.std(smooth[:, 0] - 0.3) < 0.2 * np.std(naive[:, 0] - 0.3)


def test_velocity_uses_the_real_time_stamps():
    times = np.cumsum(np.r_[0.0, np.full(99, 0.01), np.full(100, 0.02)])
    positions = np.column_stack([2.0 * times, np.zeros((times.size, 2))])
    np.testing.assert_allclose(velocities(times, positions)[:, 0], 2.0, atol=1e-9)


def test_constant_feature_is_dropped_with_a_warning_not_divided_by_zero():
    rng = np.random.default_rng(1)
    a = np.column_stack([rng.standard_normal(50), np.full(50, 3.0)])
    b = np.column_stack([rng.standard_normal(60), np.full(60, 3.0)])
    normalizer = FeatureNormalizer(names=["x", "z"])
    out = normalizer.fit_transform([a, b])
    assert normalizer.kept_.tolist() == [True, False]
    assert len(normalizer.warnings_) == 1 and "z" in normalizer.warnings_[0]
    stacked = np.concatenate(out)
    assert stacked.shape == (110, 1)
    assert np.isfinite(stacked).all()
    assert stacked.mean() == pytest.approx(0.0, abs=1e-12)
    assert stacked.std() == pytest.approx(1.0)


def test_axis_with_only_tremor_is_near_constant_relative_to_its_group():
    rng = np.random.default_rng(2)
    planar = np.column_stack(
        [
            rng.uniform(-0.3, 0.3, 400),
            rng.uniform(-0.2, 0.2, 400),
            0.2 + 3e-3 * rng.standard_normal(400),
        ]
    )
    normalizer = FeatureNormalizer(groups=["pos"] * 3, names=["x", "y", "z"]).fit([planar])
    assert normalizer.kept_.tolist() == [True, True, False]
    # Alone in its group the same column is kept: the test is relative to the group.
    alone = FeatureNormalizer(groups=["pos", "pos", "orient"]).fit([planar])
    assert alone.kept_.tolist() == [True, True, True]


def test_all_constant_features_raise():
    with pytest.raises(ValueError, match="constant"):
        FeatureNormalizer().fit([np.ones((10, 2))])


def test_feature_set_parsing():
    assert parse_feature_groups("pos,vel") == ("pos", "vel")
    assert parse_feature_groups("all") == ("pos", "vel", "orient")
    for bad in ("", "pos,speed", "pos,pos"):
        with pytest.raises(ValueError):
            parse_feature_groups(bad)


def test_twist_is_the_angle_about_the_tool_axis_only():
    twist = np.deg2rad(np.linspace(-10, 10, 21))
    swing = np.deg2rad(15.0)
    # Any swing about x, then the twist about the tool's own z.
    from skillcell.learning.orientation import quaternion_multiply

    q = quaternion_multiply(
        rotvec_to_quaternion(np.tile([swing, 0.0, 0.0], (21, 1))),
        rotvec_to_quaternion(np.column_stack([np.zeros(21), np.zeros(21), twist])),
    )
    reference = rotvec_to_quaternion(np.array([swing, 0.0, 0.0]))
    np.testing.assert_allclose(tool_twist(q, reference), twist, atol=1e-12)


def test_orient_feature_needs_orientations():
    demo = Demonstration(np.arange(10) / 100.0, np.zeros((10, 3)))
    with pytest.raises(ValueError, match="orientations"):
        raw_features([demo], ["orient"])


def test_context_columns_are_shifted_symbols_clamped_at_the_ends():
    symbols = np.arange(6)[:, None]
    out = add_context(symbols, context=1, step=2)
    np.testing.assert_array_equal(out[:, 0], [0, 1, 2, 3, 4, 5])
    np.testing.assert_array_equal(out[:, 1], [0, 0, 0, 1, 2, 3])
    np.testing.assert_array_equal(out[:, 2], [2, 3, 4, 5, 5, 5])
