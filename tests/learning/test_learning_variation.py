"""learn_skill on hand-made human-like variation: skipped strokes, a foreign demonstration,
motion sizes from 2 cm to 1 m, 30 and 500 Hz, planar and 1-D motion; bad input still refused.

The demonstrations are drawn here, independently of ``learning.synthetic``: a stroke path
through waypoints, each stroke a minimum-jerk move whose duration varies per stroke and per
demonstration (×0.8–1.25), waypoints jittered by 2 % of the motion's size, tracker-like noise of
0.3 % of it, a short rest at both ends.
"""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest

from skillcell.learning import Demonstration, LearnConfig, learn_skill
from skillcell.learning.demonstration import InvalidDemonstrationError
from skillcell.learning.dtw import aligned_rms, pairwise_mean_costs

ZIGZAG = np.array([[0, 0], [1, 0.5], [0, 1], [1, 1.5], [0, 2], [1, 2.5], [0, 3]], float) / 3
SQUARE_LOOP = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]], float)
LINE = np.array([[0.0], [1.0], [0.2], [0.8], [0.0]])
CONFIG = LearnConfig(run_hmm=False)


def min_jerk(n: int) -> np.ndarray:
    tau = np.linspace(0.0, 1.0, n)
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


def stroke_demo(
    waypoints: np.ndarray,
    *,
    scale: float,
    rate: float,
    rng: np.random.Generator,
    stroke_s: float = 0.6,
    skip: int | None = None,
    name: str = "",
) -> Demonstration:
    """One demonstration through ``waypoints`` (unit size, 1-3 columns) scaled to metres."""
    points = np.delete(waypoints, skip, axis=0) if skip is not None else waypoints.copy()
    points = points + rng.normal(0.0, 0.02, points.shape)
    pieces = [np.repeat(points[:1], int(0.3 * rate), axis=0)]
    for a, b in itertools.pairwise(points):
        n = max(3, int(stroke_s * rng.uniform(0.8, 1.25) * rate))
        pieces.append(a + min_jerk(n)[1:, None] * (b - a))
    pieces.append(np.repeat(points[-1:], int(0.3 * rate), axis=0))
    path = np.concatenate(pieces) * scale
    path = path + rng.normal(0.0, 0.003 * scale, path.shape)
    positions = np.zeros((path.shape[0], 3))
    positions[:, : path.shape[1]] = path
    positions[:, 2] += 0.5  # a constant height: planar (or 1-D) in the tracker frame
    return Demonstration(np.arange(path.shape[0]) / rate, positions, name=name)


def demo_set(waypoints, n=6, *, scale=0.2, rate=100.0, seed=0, **kwargs) -> list[Demonstration]:
    rng = np.random.default_rng(seed)
    return [
        stroke_demo(waypoints, scale=scale, rate=rate, rng=rng, name=f"d{i}", **kwargs)
        for i in range(n)
    ]


def intended(waypoints: np.ndarray, scale: float) -> np.ndarray:
    """The noise-free path through the waypoints, densely sampled, in the tracker frame."""
    dense = np.concatenate(
        [a + min_jerk(200)[:, None] * (b - a) for a, b in itertools.pairwise(waypoints)]
    )
    out = np.zeros((dense.shape[0], 3))
    out[:, : dense.shape[1]] = dense * scale
    out[:, 2] += 0.5
    return out


def assert_learned(skill, waypoints, scale, n_demos):
    report = skill.report
    assert report.n_demos == n_demos and report.n_keypoints >= 3
    assert np.isfinite(skill.trajectory.positions).all()
    rms = aligned_rms(skill.trajectory.positions, intended(waypoints, scale))
    spread = np.mean([aligned_rms(d.positions, intended(waypoints, scale)) for d in DEMOS_SEEN])
    # Closer to the intended path than a typical demonstration, and within 3 % of the size.
    assert rms < spread and rms < 0.03 * scale, (rms, spread, scale)


DEMOS_SEEN: list[Demonstration] = []


def learn(demos):
    DEMOS_SEEN[:] = demos
    return learn_skill(demos, CONFIG)


def skipper_set() -> list[Demonstration]:
    """Six zig-zags, one (``skipper``) cutting two of its six strokes short by one chord."""
    demos = demo_set(ZIGZAG, seed=1)
    demos[2] = stroke_demo(
        ZIGZAG, scale=0.2, rate=100.0, rng=np.random.default_rng(9), skip=3, name="skipper"
    )
    return demos


def test_a_skipped_stroke_in_one_demonstration_is_learned_with_placed_key_points():
    demos = skipper_set()
    DEMOS_SEEN[:] = demos
    skill = learn_skill(demos, replace(CONFIG, screen_outliers=False))
    report = skill.report
    assert report.excluded_demos == () and report.placed_keypoints >= 1
    assert any("missing in skipper were placed by DTW" in w for w in report.warnings)
    assert_learned(skill, ZIGZAG, 0.2, 6)


def test_a_demonstration_whose_path_leaves_out_strokes_is_named_and_left_out():
    """Its path is not the task's over a third of its length: screened out (by its path, its
    ends are where the others' are), and the learned path has every stroke."""
    skill = learn(skipper_set())
    report = skill.report
    assert [e.name for e in report.excluded_demos] == ["skipper"]
    assert "path's DTW distance to the medoid" in report.excluded_demos[0].reason
    assert report.used_demos == (0, 1, 3, 4, 5)
    DEMOS_SEEN[:] = [d for d in skipper_set() if d.name != "skipper"]
    assert_learned(skill, ZIGZAG, 0.2, 5)


def test_a_foreign_demonstration_is_named_and_left_out():
    demos = demo_set(ZIGZAG, n=7, seed=2)
    demos[4] = stroke_demo(
        SQUARE_LOOP, scale=0.2, rate=100.0, rng=np.random.default_rng(3), name="square"
    )
    skill = learn(demos)
    report = skill.report
    assert [e.name for e in report.excluded_demos] == ["square"]
    assert report.excluded_demos[0].index == 4 and "medoid" in report.excluded_demos[0].reason
    assert report.used_demos == (0, 1, 2, 3, 5, 6)
    assert any("excluded square" in w for w in report.warnings)
    DEMOS_SEEN[:] = [demos[i] for i in report.used_demos]
    assert_learned(skill, ZIGZAG, 0.2, 6)


def test_a_demonstration_stopped_early_is_named_by_its_end_and_left_out():
    demos = demo_set(ZIGZAG, n=7, seed=12)
    rng = np.random.default_rng(13)
    demos[3] = stroke_demo(ZIGZAG[:4], scale=0.2, rate=100.0, rng=rng, name="stopped")  # 3 of 6
    skill = learn(demos)
    report = skill.report
    assert [e.name for e in report.excluded_demos] == ["stopped"]
    assert "ends 0." in report.excluded_demos[0].reason  # its end, in units of the set's size
    assert report.used_demos == (0, 1, 2, 4, 5, 6)
    DEMOS_SEEN[:] = [demos[i] for i in report.used_demos]
    assert_learned(skill, ZIGZAG, 0.2, 6)


def test_end_gaps_see_a_truncated_path_and_not_a_skipped_stroke():
    from skillcell.learning.outliers import END_GAP, end_gaps

    rng = np.random.default_rng(14)
    demos = demo_set(ZIGZAG, n=5, seed=15)
    demos.append(stroke_demo(ZIGZAG, scale=0.2, rate=100.0, rng=rng, skip=3))
    demos.append(stroke_demo(ZIGZAG[:4], scale=0.2, rate=100.0, rng=rng))
    gaps = end_gaps([d.positions for d in demos])
    # A truncated zig-zag ends half its height (0.5 of the set's size) away; the others,
    # skipped stroke included, within the waypoints' 2 % jitter.
    assert gaps[-1] > 0.4 and gaps[-1] > END_GAP
    assert np.all(gaps[:-1] < 0.1)


def test_a_consistent_set_loses_no_demonstration():
    skill = learn(demo_set(ZIGZAG, n=8, seed=4))
    assert skill.report.excluded_demos == () and skill.report.used_demos == tuple(range(8))


@pytest.mark.parametrize(
    ("scale", "rate"),
    [(0.02, 100.0), (1.0, 100.0), (0.2, 30.0), (0.2, 500.0)],
    ids=["2cm", "1m", "30Hz", "500Hz"],
)
def test_planar_sets_of_any_size_and_rate_learn(scale, rate):
    demos = demo_set(ZIGZAG, scale=scale, rate=rate, seed=5)
    skill = learn(demos)
    assert skill.report.excluded_demos == ()
    assert_learned(skill, ZIGZAG, scale, 6)
    # Nothing depends on the size: the same motion 2.5 times larger learns the same, 2.5 times
    # larger.
    if scale == 0.02:
        big = learn_skill([scaled(d, 2.5) for d in demos], CONFIG)
        assert big.report.n_keypoints == skill.report.n_keypoints
        np.testing.assert_allclose(
            big.trajectory.positions / 2.5,
            skill.trajectory.positions,
            atol=1e-3 * scale,
        )


def scaled(demo: Demonstration, factor: float) -> Demonstration:
    return Demonstration(demo.times, demo.positions * factor, name=demo.name)


def test_a_one_dimensional_motion_learns():
    skill = learn(demo_set(LINE, scale=0.3, seed=6))
    assert_learned(skill, LINE, 0.3, 6)
    assert any("y is (nearly) constant" in w for w in skill.report.warnings)


def test_bad_input_is_still_refused_clearly():
    demos = demo_set(ZIGZAG, n=3, seed=7)
    with pytest.raises(ValueError, match="at least 3 demonstrations"):
        learn_skill(demos[:2], CONFIG)
    positions = demos[0].positions.copy()
    positions[10, 1] = np.nan
    with pytest.raises(InvalidDemonstrationError, match="non-finite value at sample 10"):
        Demonstration(demos[0].times, positions)
    times = demos[0].times.copy()
    times[20] = times[19]
    with pytest.raises(InvalidDemonstrationError, match="strictly increasing"):
        Demonstration(times, demos[0].positions)
    still = [Demonstration(d.times, np.zeros_like(d.positions) + 0.3) for d in demos]
    with pytest.raises(ValueError, match="constant"):
        learn_skill(still, CONFIG)


def test_a_repeated_stroke_and_a_slow_hesitant_demonstration_are_learned_from():
    demos = demo_set(ZIGZAG, n=6, seed=8)
    rng = np.random.default_rng(10)
    repeated = np.insert(ZIGZAG, 3, ZIGZAG[[2, 3]], axis=0)  # strokes 2→3 drawn twice
    demos[1] = stroke_demo(repeated, scale=0.2, rate=100.0, rng=rng, name="repeater")
    slow = stroke_demo(ZIGZAG, scale=0.2, rate=100.0, rng=rng, stroke_s=1.2, name="slow")
    pause = len(slow.times) // 2  # a 0.5 s hesitation half-way
    positions = np.insert(
        slow.positions, pause, np.repeat(slow.positions[pause : pause + 1], 50, 0), 0
    )
    demos[4] = Demonstration(np.arange(len(positions)) / 100.0, positions, name="slow")
    skill = learn(demos)
    assert skill.report.excluded_demos == ()  # human variation, not another task
    DEMOS_SEEN[:] = [d for i, d in enumerate(demos) if i != 1]
    assert_learned(skill, ZIGZAG, 0.2, 6)


def test_outlier_screening_needs_four_demos_and_keeps_most_of_them():
    from skillcell.learning.outliers import screen_demos

    rng = np.random.default_rng(11)
    ramp = np.linspace(0, 1, 50)
    good = [rng.normal(0, 0.01, (50, 2)) + np.column_stack([ramp, ramp]) for _ in range(6)]
    odd = [np.column_stack([np.sin(9 * ramp), -ramp]) for _ in range(3)]

    def screen(paths, names):
        return screen_demos([np.arange(50) / 10.0] * len(paths), paths, names)

    three = screen(good[:2] + odd[:1], ["a", "b", "c"])
    assert three.excluded == () and three.kept == (0, 1, 2)  # no robust median of 2 distances
    screening = screen(good + odd, [f"g{i}" for i in range(6)] + ["o0", "o1", "o2"])
    assert [e.name for e in screening.excluded] == ["o0", "o1", "o2"]  # a third at most
    assert screening.kept == tuple(range(6)) and screening.medoid < 6
    crowd = screen(good[:3] + odd, ["g0", "g1", "g2", "o0", "o1", "o2"])
    assert len(crowd.excluded) <= 2 and len(crowd.kept) >= 4  # never a majority


def test_the_path_screen_ignores_timing_and_sees_direction():
    """One path on two timings (one slow with a long pause), or drawn smaller elsewhere, is one
    path; a zig-zag threaded through a row of loops, inside their band, is not a loop."""
    from skillcell.learning.outliers import path_shape

    tau = np.linspace(0.0, 1.0, 400)
    loops = np.column_stack([tau - 0.08 * np.sin(8 * np.pi * tau), 0.1 * np.cos(8 * np.pi * tau)])
    slow = np.insert(tau**2, 200, np.full(150, tau[200] ** 2))  # slow, then fast, and a pause
    loops_slow = np.column_stack([np.interp(slow, tau, c) for c in loops.T])
    zigzag = np.column_stack([tau, 0.1 * (2 * np.abs((8 * tau) % 2 - 1) - 1)])
    smaller = 0.7 * loops + [0.2, -0.1]
    paths = (loops, loops_slow, zigzag, smaller)
    shapes = [path_shape(np.arange(len(p)) / 100.0, p) for p in paths]
    assert shapes[0].shape == (200, 4)
    distance = pairwise_mean_costs(shapes, band=0.2)
    assert distance[0, 1] < 0.01  # 1 % of the size: the timing is out
    assert distance[0, 3] < 1e-9  # and the place and size
    assert distance[0, 2] > 20 * distance[0, 1]
    # By place alone the zig-zag is less than half as far: the direction tells it apart.
    places = pairwise_mean_costs([shape[:, :2] for shape in shapes], band=0.2)
    assert places[0, 2] < 0.5 * distance[0, 2]
