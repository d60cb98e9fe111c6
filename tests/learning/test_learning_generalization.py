import numpy as np
import pytest

from skillcell.learning.barycenter import winsorized_values
from skillcell.learning.corpus import generate_set
from skillcell.learning.demonstration import Demonstration
from skillcell.learning.dtw import aligned_rms
from skillcell.learning.generalization import (
    anchor_points,
    at_rest,
    generalize,
    generalize_keypoints,
    knot_spacing,
    position_medoid,
    replicate_smoothing_spline,
    weighted_smoothing_spline,
)
from skillcell.learning.orientation import quaternion_to_rotvec, rotvec_to_quaternion


def test_anchor_points_place_keypoints_at_every_stride():
    anchors = anchor_points(np.array([0, 10, 30]), 3)
    np.testing.assert_allclose(anchors, [0, 2.5, 5, 7.5, 10, 15, 20, 25, 30])


def test_inverse_variance_weights_follow_the_consistent_points():
    # Two kinds of pooled points on the same time line: a tight group (small variance) and a
    # scattered one. The spline must stay near the tight group's mean where they conflict.
    rng = np.random.default_rng(0)
    times = np.repeat(np.linspace(0, 10, 41), 2)
    truth = np.sin(times / 2)
    tight = np.arange(times.size) % 2 == 0
    values = truth + np.where(tight, 0.001, 0.3) * rng.standard_normal(times.size)
    values[~tight] += 0.2  # the scattered points are also biased
    variance = np.where(tight, 0.001**2, 0.3**2)
    weighted = weighted_smoothing_spline(times, values[:, None], 1.0 / variance[:, None])[0]
    uniform = weighted_smoothing_spline(
        times, values[:, None], np.full((times.size, 1), 1.0 / 0.1**2)
    )[0]
    grid = np.linspace(0, 10, 200)
    err_weighted = np.abs(weighted(grid) - np.sin(grid / 2)).max()
    err_uniform = np.abs(uniform(grid) - np.sin(grid / 2)).max()
    assert err_weighted < 0.01
    assert err_uniform > 0.05


def test_high_variance_points_are_smoothed_more():
    # A noisy stretch: residuals there are allowed to be large, the quiet stretch is followed.
    rng = np.random.default_rng(1)
    t = np.linspace(0, 10, 400)
    noise = np.where(t > 5, 0.2, 0.002)
    y = t * 0.1 + noise * rng.standard_normal(t.size)
    spline = weighted_smoothing_spline(t, y[:, None], 1.0 / noise[:, None] ** 2)[0]
    quiet = np.abs(spline(t[t < 5]) - y[t < 5]).mean()
    rough = np.abs(spline(t[t > 5]) - 0.1 * t[t > 5]).mean()
    assert quiet < 0.004
    assert rough < 0.05  # smoothed towards the line, not through the noise (~0.16 mean abs)


def make_demo(n, warp, offset, rng, name):
    u = np.linspace(0, 1, n)
    tau = u + warp * np.sin(np.pi * u)
    positions = np.column_stack([np.cos(2 * tau), np.sin(3 * tau), 0.1 * tau]) + offset
    positions += 1e-3 * rng.standard_normal(positions.shape)
    angle = 0.3 * tau
    q = rotvec_to_quaternion(np.column_stack([np.zeros(n), np.zeros(n), angle]))
    return Demonstration(np.arange(n) / 100.0, positions, q, name=name), tau


def test_paper_generalization_recovers_the_common_path_on_the_reference_time_line():
    rng = np.random.default_rng(2)
    demos, taus = [], []
    for i, (n, warp) in enumerate([(300, 0.0), (260, 0.1), (340, -0.1), (310, 0.05)]):
        offset = 0.005 * rng.standard_normal(3)
        d, tau = make_demo(n, warp, offset, rng, f"d{i}")
        demos.append(d)
        taus.append(tau)
    reference = 0
    ref_tau = taus[0]
    # Exact warps: each sample's reference time is where the reference has the same tau.
    reference_times = [np.interp(tau, ref_tau, demos[0].times) for tau in taus]
    keypoints = [np.searchsorted(tau, np.linspace(0, 1, 8)).clip(0, len(tau) - 1) for tau in taus]
    keypoints = [np.r_[0, k[1:-1], len(t) - 1] for k, t in zip(keypoints, taus, strict=True)]
    out = generalize_keypoints(demos, keypoints, reference_times, reference, points_per_segment=6)
    assert out.times.shape == (300,) and out.positions.shape == (300, 3)
    truth = np.column_stack([np.cos(2 * ref_tau), np.sin(3 * ref_tau), 0.1 * ref_tau])
    mean_offset = np.mean([d.positions[0] - truth[0] for d in demos], axis=0)
    error = np.linalg.norm(out.positions - truth - mean_offset, axis=1)
    assert np.sqrt(np.mean(error**2)) < 4e-3
    # Orientation: the twist 0.3·tau about z, averaged as rotations.
    angle = quaternion_to_rotvec(out.orientations)[:, 2]
    assert np.abs(angle - 0.3 * ref_tau).max() < 0.01
    np.testing.assert_allclose(np.linalg.norm(out.orientations, axis=1), 1.0)
    assert out.keypoint_times.shape == (8,) and out.keypoint_positions.shape == (8, 3)
    assert np.all(np.diff(out.keypoint_times) > 0)


def _jerk(times, positions):
    dt = times[1] - times[0]
    return np.linalg.norm(np.diff(positions, n=3, axis=0), axis=1) / dt**3


def _rest_to_rest_demos(rng):
    """Demos of one path that starts and ends at rest (smoothstep progress), warped in time,
    with 1 mm tracker noise, a few mm offset, and exact reference times."""
    demos, taus = [], []
    for i, (n, warp) in enumerate([(300, 0.0), (270, 0.08), (330, -0.08), (310, 0.04)]):
        u = np.linspace(0, 1, n)
        s = u + warp * np.sin(np.pi * u)
        tau = 3 * s**2 - 2 * s**3  # zero speed at both ends
        truth = np.column_stack([0.2 * np.cos(3 * tau), 0.2 * np.sin(2 * tau), 0.05 * tau])
        positions = truth + 0.003 * rng.standard_normal(3) + 1e-3 * rng.standard_normal((n, 3))
        demos.append(Demonstration(np.arange(n) / 100.0, positions, None, name=f"d{i}"))
        taus.append(tau)
    reference_times = [np.interp(tau, taus[0], demos[0].times) for tau in taus]
    keypoints = [np.r_[0, np.searchsorted(t, np.linspace(0, 1, 8)[1:-1]), len(t) - 1] for t in taus]
    tau = taus[0]
    intended = np.column_stack([0.2 * np.cos(3 * tau), 0.2 * np.sin(2 * tau), 0.05 * tau])
    return demos, keypoints, reference_times, intended


def test_paper_generalization_is_smooth_at_rest_at_the_ends_and_closer_than_the_demos():
    demos, keypoints, reference_times, intended = _rest_to_rest_demos(np.random.default_rng(5))
    assert at_rest(demos) == (True, True)
    out = generalize_keypoints(demos, keypoints, reference_times, 0, points_per_segment=8)
    times = out.times
    # No jump: no step much beyond the intended path's largest step.
    steps = np.linalg.norm(np.diff(out.positions, axis=0), axis=1)
    intended_steps = np.linalg.norm(np.diff(intended, axis=0), axis=1)
    assert steps.max() < 1.5 * intended_steps.max()
    # Tracker noise is averaged out, not turned into jerk (the noisy demos' jerk p99 is ~1e3×).
    jerk, intended_jerk = _jerk(times, out.positions), _jerk(times, intended)
    assert np.percentile(jerk, 99) < 3 * np.percentile(intended_jerk, 99)
    assert np.percentile(_jerk(times, demos[0].positions), 99) > 100 * np.percentile(jerk, 99)
    # At rest at both ends, like the demos: the end speed a small fraction of the top speed.
    speed = steps * 100.0
    assert max(speed[0], speed[-1]) < 0.05 * speed.max()
    # Closer to the intended path than the demos are (offsets average out partly).
    mean_offset = np.mean([d.positions[0] - intended[0] for d in demos], axis=0)
    error = np.sqrt(np.mean(np.sum((out.positions - intended - mean_offset) ** 2, axis=1)))
    demo_error = np.mean([aligned_rms(d.positions, intended) for d in demos])
    assert error < 0.5 * demo_error


def test_ends_of_demos_cut_mid_motion_are_left_free():
    demos, _, _, _ = _rest_to_rest_demos(np.random.default_rng(6))
    cut = [
        Demonstration(d.times[: len(d.times) // 2], d.positions[: len(d.times) // 2]) for d in demos
    ]
    assert at_rest(cut) == (True, False)
    assert at_rest(
        [
            Demonstration(d.times[::-1][:150][::-1] - d.times[-150], d.positions[-150:])
            for d in demos
        ]
    ) == (False, True)


def test_a_trajectory_from_a_path_keeps_it_and_has_its_ends_as_key_points():
    from skillcell.learning.skill import GeneralizedTrajectory

    times = [0.5, 0.6, 0.7]
    positions = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 2.0, 0.0]]
    trajectory = GeneralizedTrajectory.from_path(times, positions)
    np.testing.assert_array_equal(trajectory.times, times)
    np.testing.assert_array_equal(trajectory.positions, positions)
    assert trajectory.orientations is None
    np.testing.assert_array_equal(trajectory.keypoint_times, [0.5, 0.7])
    np.testing.assert_array_equal(trajectory.keypoint_positions, [positions[0], positions[-1]])


def _uniform_speed(times, positions, rate=100.0):
    """Speed of a trajectory resampled uniformly in time (its samples need not be uniform)."""
    grid = np.arange(times[0], times[-1], 1.0 / rate)
    resampled = np.column_stack([np.interp(grid, times, positions[:, c]) for c in range(3)])
    return grid[:-1], np.linalg.norm(np.diff(resampled, axis=0), axis=1) * rate


def test_barycenter_generalization_is_smooth_at_rest_and_closer_than_the_demos():
    demos, keypoints, _, intended = _rest_to_rest_demos(np.random.default_rng(5))
    out = generalize(demos, keypoints, position_medoid(demos))
    assert np.all(np.diff(out.times) > 0)
    _, speed = _uniform_speed(out.times, out.positions)
    # Tracker noise averaged out, not turned into jerk; at rest at both ends.
    dt = 0.01
    grid = np.arange(out.times[0], out.times[-1], dt)
    path = np.column_stack([np.interp(grid, out.times, out.positions[:, c]) for c in range(3)])
    jerk = np.linalg.norm(np.diff(path, n=3, axis=0), axis=1) / dt**3
    assert np.percentile(jerk, 99) < 3 * np.percentile(_jerk(demos[0].times, intended), 99)
    assert max(speed[0], speed[-1]) < 0.05 * speed.max()
    # Closer to the intended path (shape) than the demos are.
    mean_offset = np.mean([d.positions[0] - intended[0] for d in demos], axis=0)
    error = aligned_rms(out.positions, intended + mean_offset)
    assert error < 0.5 * np.mean([aligned_rms(d.positions, intended) for d in demos])
    assert out.keypoint_times[0] == 0.0 and np.all(np.diff(out.keypoint_times) > 0)
    assert out.keypoint_times[-1] == pytest.approx(out.times[-1])


def _with_pause(demo: Demonstration, at: float, seconds: float) -> Demonstration:
    """The demo holding still for ``seconds`` at fraction ``at`` of its samples (tracker noise
    on the held position)."""
    k = int(at * demo.n_steps)
    rate = demo.sample_rate
    n_pause = int(seconds * rate)
    held = demo.positions[k] + 1e-3 * np.random.default_rng(9).standard_normal((n_pause, 3))
    positions = np.concatenate([demo.positions[:k], held, demo.positions[k:]])
    return Demonstration(np.arange(positions.shape[0]) / rate, positions, None, name=demo.name)


def test_a_pause_in_one_demo_does_not_appear_in_the_generalized_trajectory():
    demos, keypoints, _, _ = _rest_to_rest_demos(np.random.default_rng(7))
    durations = [d.duration for d in demos]
    paused = 1
    demos[paused] = _with_pause(demos[paused], 0.5, 2.0)
    keypoints[paused] = np.r_[keypoints[paused][:-1], demos[paused].n_steps - 1]
    # From the medoid, as learn_skill does. (Started from the paused demo itself, the average
    # keeps its samples through the pause and the tool still slows to a few % of its speed.)
    out = generalize(demos, keypoints, position_medoid(demos))
    times, speed = _uniform_speed(out.times, out.positions)
    inner = (times > 0.2 * times[-1]) & (times < 0.8 * times[-1])
    # The tool never stops mid-way (the paused demo stands still for 2 s there) ...
    assert speed[inner].min() > 0.25 * np.median(speed[inner])
    # ... and the duration is the others' (a mean of the timings would add 0.5 s).
    assert out.times[-1] < max(durations) + 0.1
    assert out.times[-1] < np.mean([d.duration for d in demos]) - 0.2


def test_a_pause_of_the_reference_demo_itself_barely_appears():
    demos, keypoints, _, _ = _rest_to_rest_demos(np.random.default_rng(7))
    paused = position_medoid(demos)
    demos[paused] = _with_pause(demos[paused], 0.5, 1.0)
    keypoints[paused] = np.r_[keypoints[paused][:-1], demos[paused].n_steps - 1]
    out = generalize(demos, keypoints, paused)  # the average starts as the paused demo
    times, speed = _uniform_speed(out.times, out.positions)
    inner = (times > 0.2 * times[-1]) & (times < 0.8 * times[-1])
    slow = np.sum(speed[inner] < 0.25 * np.median(speed[inner])) * np.median(np.diff(times))
    # The reference stands still for 1 s: its samples stay in the average, but the median
    # time step over the demos passes them in 0.07 s (on the reference's own timing 0.74 s).
    assert slow < 0.1, slow


def test_the_generalized_trajectory_leaves_its_rest_as_slowly_as_the_demos():
    # The average's time line once ran three times too fast over the first and last ~0.3 s
    # (edge-padded smoothing of the times): the tool shot out of its rest.
    demos, keypoints, _, _ = _rest_to_rest_demos(np.random.default_rng(11))
    out = generalize(demos, keypoints, position_medoid(demos))

    def time_to_half_speed(times, positions):
        t, speed = _uniform_speed(times, positions)
        smooth = np.convolve(speed, np.ones(9) / 9, mode="same")  # tracker noise off the demos
        head = t[np.argmax(smooth >= 0.5 * smooth.max())] - t[0]
        tail = t[-1] - t[len(smooth) - 1 - np.argmax(smooth[::-1] >= 0.5 * smooth.max())]
        return head, tail

    demo_head, demo_tail = np.median([time_to_half_speed(d.times, d.positions) for d in demos], 0)
    head, tail = time_to_half_speed(out.times, out.positions)
    assert head > 0.8 * demo_head
    assert tail > 0.8 * demo_tail


def _tremor_curves(rng, n_curves=6, amplitude=1e-3):
    """Curves of one smooth shape (1 cm bump of 0.3 s on a slow sine), each with a tremor of
    its own (9 Hz, random phase) and 0.1 mm noise, sampled at 100 Hz."""
    times = np.arange(0.0, 4.0, 0.01)
    shape = 0.05 * np.sin(0.8 * times) + 0.01 * np.exp(-0.5 * ((times - 2.0) / 0.1) ** 2)
    phases = rng.uniform(0, 2 * np.pi, n_curves)
    tremor = amplitude * np.sin(2 * np.pi * 9.0 * times[None, :] + phases[:, None])
    curves = shape[None, :] + tremor + 1e-4 * rng.standard_normal((n_curves, times.size))
    return times, curves[:, :, None], shape


def test_replicate_spline_smooths_away_each_curves_own_tremor_and_keeps_the_shape():
    times, curves, shape = _tremor_curves(np.random.default_rng(3))
    spline = replicate_smoothing_spline(times, curves)[0]
    n_curves, n_points, _ = curves.shape
    gcv = weighted_smoothing_spline(
        np.tile(times, n_curves), curves.reshape(-1, 1), np.ones((n_curves * n_points, 1))
    )[0]
    inner = (times > 0.2) & (times < times[-1] - 0.2)  # free ends follow the last samples more
    mean_error = np.abs(curves[:, :, 0].mean(axis=0) - shape)[inner].max()
    assert mean_error > 2e-4  # the averaged tremor is there to be removed
    error = np.abs(spline(times) - shape)[inner].max()
    # GCV takes the tremor left in the mean for shape; cross-validation over curves does not.
    assert error < 0.6 * mean_error
    assert error < 0.8 * np.abs(gcv(times) - shape)[inner].max()
    bump = np.abs(times - 2.0) < 0.1
    assert np.abs(spline(times) - shape)[bump].max() < 2e-4  # the 1 cm bump is kept


def test_replicate_spline_needs_two_curves():
    times, curves, _ = _tremor_curves(np.random.default_rng(4), n_curves=2)
    assert len(replicate_smoothing_spline(times, curves)) == 1
    with pytest.raises(ValueError, match="two curves"):
        replicate_smoothing_spline(times, curves[:1])


def _with_shortcut(demo: Demonstration, start: float, stop: float) -> Demonstration:
    """The demo with the samples between fractions ``start`` and ``stop`` of it on the straight
    chord between their ends: a stroke cut short, as a person skipping part of the path."""
    i, j = int(start * demo.n_steps), int(stop * demo.n_steps)
    positions = demo.positions.copy()
    u = np.linspace(0.0, 1.0, j - i)[:, None]
    positions[i:j] = (1.0 - u) * positions[i] + u * positions[j]
    return Demonstration(demo.times, positions, None, name=demo.name)


def _distance_to_path(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Each point's distance to the nearest of a dense path's samples."""
    return np.min(np.linalg.norm(points[:, None, :] - path[None, :, :], axis=2), axis=1)


def test_one_demo_cutting_a_stroke_short_barely_bends_the_generalized_path():
    demos, keypoints, _, intended = _rest_to_rest_demos(np.random.default_rng(11))
    path = intended + np.mean([d.positions[0] - intended[0] for d in demos], axis=0)
    clean = _distance_to_path(generalize(demos, keypoints, position_medoid(demos)).positions, path)
    demos[2] = _with_shortcut(demos[2], 0.3, 0.7)
    gap = _distance_to_path(demos[2].positions, path).max()  # how far the cut leaves the path
    assert gap > 0.025
    cut = _distance_to_path(generalize(demos, keypoints, position_medoid(demos)).positions, path)
    # A plain mean of the 4 demos bends about a quarter of the gap towards the chord (measured
    # 0.82 of it added to the clean set's error without the winsorized values, 0.38 with).
    assert cut.max() - clean.max() < 0.6 * gap / 4, (cut.max(), clean.max(), gap)


def test_winsorized_values_pull_one_outlying_stretch_to_the_others():
    rng = np.random.default_rng(3)
    values = 0.01 * rng.standard_normal((6, 50, 3))  # six demos agreeing within ~1 cm
    values[4, 20:30] += np.array([0.5, 0.0, 0.0])  # one 0.5 m off for a stretch
    robust = winsorized_values(values, clip=2.0)
    median = np.median(values, axis=0)
    scale = 1.4826 * np.median(np.linalg.norm(values - median, axis=2), axis=0)
    pulled = np.linalg.norm(robust[4, 20:30] - median[20:30], axis=1)
    assert np.all(pulled <= 2.0 * scale[20:30] + 1e-12)
    assert np.abs(robust.mean(axis=0)[20:30, 0] - median[20:30, 0]).max() < 0.02
    # Demos within the clip are untouched; fewer than three demos are returned as they are.
    inside = np.linalg.norm(values - median, axis=2) <= 2.0 * scale
    np.testing.assert_allclose(robust[inside], values[inside], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(winsorized_values(values[:2]), values[:2])


def test_a_short_low_rate_motion_gets_no_more_knots_than_it_has_samples():
    """A 1.2 s, 30 Hz loop set (36 samples): with more knots than samples the spline was free
    between the samples every demo shares, and with an unsmoothed time line it swung 1.4 m out
    on a 3 cm loop."""
    demos = generate_set("loop", 0).demos[1:]
    assert demos[0].sample_rate == pytest.approx(30.0) and max(d.duration for d in demos) < 2.0
    keypoints = [np.array([0, d.n_steps - 1]) for d in demos]
    stacked = np.concatenate([d.positions for d in demos])
    low, high = stacked.min(axis=0), stacked.max(axis=0)
    for smoothing in (0.1, 0.0):
        out = generalize(demos, keypoints, position_medoid(demos), time_smoothing_s=smoothing)
        assert np.all(out.positions >= low - 1e-3) and np.all(out.positions <= high + 1e-3)
        steps = np.linalg.norm(np.diff(out.positions, axis=0), axis=1)
        assert steps.max() < 2.0 * max(
            np.linalg.norm(np.diff(d.positions, axis=0), axis=1).max() for d in demos
        )
    assert knot_spacing(out.times) >= 1.5 * np.diff(out.times).mean() - 1e-12
