"""The human-like corpus (learning/corpus.py) and the peers of the corpus benchmark."""

import importlib.util
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d

from skillcell.learning import Demonstration, LearnConfig, dtw, learn_skill
from skillcell.learning.corpus import (
    DEMO_COUNT_RANGE,
    SAMPLE_RATES_HZ,
    SIZE_RANGE_M,
    CorpusSet,
    family_names,
    generate_corpus,
    generate_set,
)

FAMILIES = family_names()
PLANAR = {"curve", "loop", "corner", "zigzag", "letter"}


def _load_benchmark():
    path = Path(__file__).resolve().parents[2] / "benchmarks" / "generalization_corpus.py"
    spec = importlib.util.spec_from_file_location("generalization_corpus", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


bench = _load_benchmark()


@pytest.fixture(scope="module")
def corpus() -> list[CorpusSet]:
    return generate_corpus(sets_per_family=5, seed=0)


def _subsampled(demo: Demonstration, at_most: int = 250) -> np.ndarray:
    step = max(1, demo.n_steps // at_most)
    return demo.positions[::step]


def _smoothed_arc_length(demo: Demonstration) -> float:
    """Arc length with the tremor and tracker noise filtered out (Gaussian, σ = 40 ms)."""
    smooth = gaussian_filter1d(demo.positions, 0.04 * demo.sample_rate, axis=0, mode="nearest")
    return float(np.linalg.norm(np.diff(smooth, axis=0), axis=1).sum())


def test_families_cover_planar_and_3d_shapes():
    assert set(FAMILIES) == PLANAR | {"helix", "path3d"}


@pytest.mark.parametrize("family", ["letter", "helix"])
def test_deterministic_per_seed(family):
    a, b = generate_set(family, 1, seed=3), generate_set(family, 1, seed=3)
    c = generate_set(family, 1, seed=4)
    assert a.params == b.params and a.outlier == b.outlier
    for da, db in zip(a.demos, b.demos, strict=True):
        np.testing.assert_array_equal(da.times, db.times)
        np.testing.assert_array_equal(da.positions, db.positions)
    assert a.params != c.params or not np.array_equal(a.demos[0].positions, c.demos[0].positions)
    # The index changes the set too.
    d = generate_set(family, 2, seed=3)
    assert not np.array_equal(a.demos[0].positions, d.demos[0].positions)


def test_every_family_yields_valid_demonstrations(corpus):
    seen = set()
    for corpus_set in corpus:
        seen.add(corpus_set.family)
        assert len(corpus_set.demos) == corpus_set.params["n_demos"]
        assert len(corpus_set.variations) == len(corpus_set.demos)
        for demo in corpus_set.demos:
            assert isinstance(demo, Demonstration)
            assert np.all(np.diff(demo.times) > 0)
            assert np.isfinite(demo.positions).all()
            assert demo.n_steps >= 20
            if corpus_set.family in PLANAR:
                assert np.all(demo.positions[:, 2] == 0.0)
            else:
                assert np.ptp(demo.positions[:, 2]) > 0.05 * corpus_set.params["size_m"]
    assert seen == set(FAMILIES)


def test_sizes_rates_and_counts_in_the_stated_ranges(corpus):
    sizes, rates, counts = [], set(), []
    for corpus_set in corpus:
        size = corpus_set.params["size_m"]
        rate = corpus_set.params["sample_rate_hz"]
        assert SIZE_RANGE_M[0] <= size <= SIZE_RANGE_M[1]
        assert rate in SAMPLE_RATES_HZ
        assert DEMO_COUNT_RANGE[0] <= corpus_set.params["n_demos"] <= DEMO_COUNT_RANGE[1]
        sizes.append(size)
        rates.add(rate)
        counts.append(corpus_set.params["n_demos"])
        for demo, variation in zip(corpus_set.demos, corpus_set.variations, strict=True):
            assert demo.sample_rate == pytest.approx(rate)
            if variation.kind == "normal":
                # The size is the largest side of the template's own bounding box: the
                # diameter of the drawn shape is between that side and the box's diagonal.
                points = _subsampled(demo, 200)
                diameter = np.linalg.norm(points[:, None] - points[None], axis=2).max()
                assert 0.8 * size < diameter < 1.25 * np.sqrt(3.0) * size
        speeds = [v.speed_factor for v in corpus_set.variations]
        assert min(speeds) >= 2.0**-0.5 and max(speeds) <= 2.0**0.5
    # The corpus spans the ranges, not one corner of them.
    assert min(sizes) < 0.05 and max(sizes) > 0.3
    assert min(rates) <= 50 and max(rates) >= 200
    assert min(counts) <= 6 and max(counts) >= 12


def test_variants_follow_the_index(corpus):
    for corpus_set in corpus:
        variant = corpus_set.params["variant"]
        assert variant == ("stroke", "outlier", "none")[corpus_set.index % 3]
        assert (corpus_set.outlier is not None) == (variant == "outlier")
        assert (corpus_set.stroke_change is not None) == (variant == "stroke")
        kinds = [v.kind for v in corpus_set.variations]
        if corpus_set.outlier is None:
            assert set(kinds) == {"normal"}
        else:
            expected = "botched" if (corpus_set.index // 3) % 2 else "foreign"
            assert kinds[corpus_set.outlier] == expected
            assert kinds.count("normal") == len(kinds) - 1


@pytest.mark.parametrize("index", [1, 4], ids=["foreign", "botched"])
@pytest.mark.parametrize("family", FAMILIES)
def test_planted_outlier_is_further_from_the_others(family, index):
    corpus_set = generate_set(family, index)
    paths = [_subsampled(d) for d in corpus_set.demos]
    distance = bench.pairwise_dtw(paths)
    outlier = corpus_set.outlier
    normal = [i for i in range(len(paths)) if i != outlier]
    outlier_mean = distance[outlier, normal].mean()
    normal_means = [distance[i, [j for j in normal if j != i]].mean() for i in normal]
    assert outlier_mean > max(normal_means)


@pytest.mark.parametrize("family", FAMILIES)
def test_skipped_stroke_is_shorter_and_repeated_one_longer(family):
    for index, change in ((0, "skip"), (3, "repeat")):
        corpus_set = generate_set(family, index)
        special, kind = corpus_set.stroke_change
        assert kind == change
        assert corpus_set.variations[special].stroke_change.startswith(change)
        # The path the person meant to draw.
        meant = [v.path_length_m for v in corpus_set.variations]
        meant_others = np.median([v for i, v in enumerate(meant) if i != special])
        # What the tracker saw: at low rates small loops fall between samples, so only the
        # sets sampled at 100 Hz or more, and only clear cuts (10 % or more), are checked.
        seen = [_smoothed_arc_length(d) for d in corpus_set.demos]
        seen_others = np.median([v for i, v in enumerate(seen) if i != special])
        check_seen = corpus_set.params["sample_rate_hz"] >= 100
        if change == "skip":
            assert meant[special] < meant_others
            if check_seen and meant[special] < 0.9 * meant_others:
                assert seen[special] < seen_others
        else:
            assert meant[special] > 1.1 * meant_others
            if check_seen:
                assert seen[special] > seen_others


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="unknown family"):
        generate_set("spiral")
    with pytest.raises(ValueError, match="index"):
        generate_set("loop", -1)
    with pytest.raises(ValueError, match="sets_per_family"):
        generate_corpus(sets_per_family=0)


# ---------------------------------------------------------------------------------------------
# The benchmark's measures and peers on tiny inputs.


def _curve_demo(n: int = 300, noise: float = 0.0, seed: int = 0, name: str = "") -> Demonstration:
    """A smooth 3-D curve, 0.1 m across, 2 s at n samples."""
    t = np.linspace(0.0, 2.0, n)
    phase = 0.5 * (1.0 - np.cos(np.pi * t / 2.0))
    positions = 0.05 * np.column_stack(
        [np.cos(3.0 * phase), np.sin(2.0 * phase), phase - 0.5 * phase**2]
    )
    positions += noise * np.random.default_rng(seed).standard_normal(positions.shape)
    return Demonstration(t, positions, name=name)


def test_distances_of_a_path_to_itself_and_to_a_shifted_copy():
    path = _curve_demo().positions
    zero = bench.distances_mm(path, path, size=0.1)
    assert all(zero[q] == pytest.approx(0.0, abs=1e-9) for q in zero if q != "dtw_arc")
    # resampled evenly along itself, the path's samples move by less than one step
    step_mm = 1e3 * np.linalg.norm(np.diff(path, axis=0), axis=1).max()
    assert 0.0 < zero["dtw_arc"] < step_mm
    shifted = bench.distances_mm(path + np.array([1e-3, 0.0, 0.0]), path, size=0.1)
    assert shifted["start"] == pytest.approx(1.0) and shifted["end"] == pytest.approx(1.0)
    assert shifted["arc"] == pytest.approx(1.0, rel=1e-6)
    assert 0.0 < shifted["dtw"] <= 1.0 + 1e-9
    assert shifted["dtw_pct"] == pytest.approx(shifted["dtw"] / 1e3 / 0.1 * 100.0)


def test_a_candidate_is_measured_at_the_given_sample_count():
    """The DTW measure's cost per aligned pair falls with a candidate's density; measured at one
    count, a sparse and a dense sampling of the same curve score alike."""
    held_out = _curve_demo(200, noise=2e-4).positions
    sparse, dense = _curve_demo(40).positions, _curve_demo(400).positions
    own = [bench.distances_mm(c, held_out, size=0.1)["dtw"] for c in (sparse, dense)]
    assert own[1] < 0.8 * own[0]  # denser samples, a lower mean cost per aligned pair
    equal = [bench.distances_mm(c, held_out, size=0.1, n_points=200) for c in (sparse, dense)]
    assert equal[0]["dtw"] == pytest.approx(equal[1]["dtw"], rel=0.1)
    assert equal[0]["dtw_native"] == pytest.approx(own[0])  # the measure on its own samples
    line = np.column_stack([np.linspace(0.0, 1.0, 5), np.zeros(5), np.zeros(5)])
    np.testing.assert_allclose(bench.uniform_resample(line, 9)[:, 0], np.linspace(0.0, 1.0, 9))


def test_the_arc_dtw_measure_takes_the_candidates_timing_out():
    """One path on two timings: the DTW measure tells them apart, ``dtw_arc`` (the candidate
    resampled evenly along its path) does not."""
    held_out = _curve_demo(200, noise=2e-4).positions
    even = _curve_demo(300).positions
    index = np.linspace(0.0, 1.0, 300) ** 2.5 * 299  # the same path, lingering at its start
    lingering = np.stack([np.interp(index, np.arange(300), even[:, d]) for d in range(3)], 1)
    scores = [bench.distances_mm(c, held_out, size=0.1) for c in (even, lingering)]
    assert abs(scores[0]["dtw"] - scores[1]["dtw"]) > 0.05 * scores[0]["dtw"]
    assert scores[0]["dtw_arc"] == pytest.approx(scores[1]["dtw_arc"], rel=0.02)


def test_the_timing_measure_is_the_progress_along_the_path_at_each_instant():
    """The same path on the held-out demo's timing scores 0; lingering at the start, the
    progress lags: at a quarter of the duration it is where the held-out demo was at 3 %."""
    held_out = _curve_demo(300).positions
    index = np.linspace(0.0, 1.0, 300) ** 2.5 * 299
    lingering = np.stack([np.interp(index, np.arange(300), held_out[:, d]) for d in range(3)], 1)
    assert bench.distances_mm(held_out.copy(), held_out, size=0.1)["timing"] == pytest.approx(0.0)
    instants = np.linspace(0.0, 1.0, 201)
    expected = np.interp(0.25**2.5, instants, bench.progress(held_out, 201))
    assert bench.progress(lingering, 201)[50] == pytest.approx(expected, abs=2e-3)
    assert bench.distances_mm(lingering, held_out, size=0.1)["timing"] > 10.0  # % of the path


def test_dtw_aligned_mean_of_identical_demos_is_the_demo():
    path = _curve_demo().positions
    np.testing.assert_allclose(bench.dtw_aligned_mean([path, path.copy(), path.copy()]), path)


def test_dtw_aligned_mean_undoes_a_time_warp():
    demo = _curve_demo(400)
    index = np.linspace(0.0, 1.0, 300) ** 1.5 * 399  # the same path, slow start, fast end
    warped = np.stack([np.interp(index, np.arange(400), demo.positions[:, d]) for d in range(3)], 1)
    mean = bench.dtw_aligned_mean([demo.positions, warped, demo.positions.copy()])
    assert mean.shape == (400, 3)  # the medoid's samples
    assert bench.dtw_distance(mean, demo.positions) < 2e-4  # 0.2 mm on a 0.1 m path


def test_dtw_medoid_is_the_central_path():
    path = _curve_demo().positions
    paths = [path + 3e-3, path, path - 2e-3]
    assert bench.dtw_medoid(paths) == 1


@pytest.mark.parametrize("peer", ["gmr_mean", "promp_mean"])
def test_gmr_and_promp_reproduce_one_repeated_trajectory(peer):
    pytest.importorskip("gmr" if peer == "gmr_mean" else "movement_primitives")
    pytest.importorskip("threadpoolctl")  # the bench extra has all three
    demos = [_curve_demo(noise=1e-5, seed=s, name=f"d{s}") for s in range(5)]
    reproduced = getattr(bench, peer)(demos, 300)
    assert reproduced.shape == (300, 3)
    error = np.linalg.norm(reproduced - _curve_demo().positions, axis=1)
    assert error.mean() < 1e-3 and error.max() < 3e-3  # 1 % / 3 % of the 0.1 m path


@pytest.mark.parametrize("peer", ["gmr_mean", "promp_mean"])
def test_gmr_and_promp_keep_a_planar_set_planar(peer):
    pytest.importorskip("gmr" if peer == "gmr_mean" else "movement_primitives")
    pytest.importorskip("threadpoolctl")  # the bench extra has all three
    demos = []
    for s in range(4):
        d = _curve_demo(noise=1e-5, seed=s)
        flat = d.positions.copy()
        flat[:, 2] = 0.25
        demos.append(Demonstration(d.times, flat))
    reproduced = getattr(bench, peer)(demos, 200)
    assert np.all(reproduced[:, 2] == 0.25)
    assert np.isfinite(reproduced).all()


def test_named_outlier_reads_the_report_field_when_there_is_one():
    demos = [Demonstration(np.arange(3.0), np.zeros((3, 3)), name=f"d{i}") for i in range(5)]
    train = [0, 1, 3, 4]  # demo 2 held out; the planted outlier is demo 3
    assert bench.named_outlier(SimpleNamespace(), train, demos, 3) is None
    assert bench.named_outlier(SimpleNamespace(excluded_demos=(2,)), train, demos, 3) is True
    assert bench.named_outlier(SimpleNamespace(excluded_demos=(0,)), train, demos, 3) is False
    assert bench.named_outlier(SimpleNamespace(excluded_demos=("d3",)), train, demos, 3) is True
    # learn_skill's ExcludedDemo: an index into the training demos.
    excluded = SimpleNamespace(index=2, name="d3")
    assert bench.named_outlier(SimpleNamespace(excluded_demos=(excluded,)), train, demos, 3)


def test_exclusion_counts_tell_ordinary_demos_from_the_planted_ones():
    def fold(held_out, excluded=None):
        return {"held_out": held_out} | ({} if excluded is None else {"excluded": excluded})

    stroke_set = {
        "params": {"n_demos": 5},
        "outlier": None,
        "stroke_change": [4, "skip"],
        "folds": [fold(0, [4]), fold(1, [2, 4]), fold(4, []), fold(3)],  # fold 3: no field
    }
    outlier_set = {
        "params": {"n_demos": 4},
        "outlier": 1,
        "stroke_change": None,
        "folds": [fold(0, [1]), fold(2, [1, 3])],
    }
    counts = bench.exclusion_counts([stroke_set, outlier_set])
    # Ordinary demos trained on: 3 + 3 + 4 (stroke set), 2 + 2 (outlier set); left out: 2, 3.
    assert counts == {
        "normal_excluded": 2,
        "normal_trained": 14,
        "stroke_excluded": 2,
        "stroke_trained": 2,
    }


def test_a_saved_run_from_before_a_measure_existed_still_prints(capsys):
    old = {"dtw": 2.0, "arc": 3.0, "start": 1.0, "end": 1.0, "dtw_pct": 4.0}  # no later measures
    summary = {
        "sets": 1,
        "folds": 2,
        "refused_sets": 0,
        "refused_folds": 0,
        "crashed_folds": 0,
        "common_folds": 2,
        "means": {m: old for m in bench.METHODS},
        "peer_means_all_folds": {},
        "ratio": {q: 1.0 for q in old},
        "outlier_sets": 0,
    }
    bench.print_table({"letter": summary})
    rows = capsys.readouterr().out.splitlines()
    skillcell = next(r for r in rows if "skillcell" in r).split()
    expected = ["2.00", "3.00", "1.00", "1.00", "4.00", "—", "—", "—"]
    assert skillcell[-len(bench.MEASURES) :] == expected


def test_dtw_distance_is_the_mean_cost_per_pair():
    a = _curve_demo(120).positions
    b = _curve_demo(90).positions + 1e-3
    alignment = dtw(a, b)
    assert bench.dtw_distance(a, b) == pytest.approx(alignment.cost / alignment.path.shape[0])


@pytest.mark.parametrize(("family", "index"), [("letter", 0), ("zigzag", 1)])
def test_leave_one_out_skillcell_is_closer_than_the_dtw_aligned_mean(family, index):
    # The first three folds of two sets (seed 0), measured 0.87 and 0.82 of the DTW-aligned
    # mean; zigzag-01 has a planted outlier among the training demos, which skillcell leaves
    # out and the mean averages in.
    corpus_set = generate_set(family, index, seed=0)
    demos = corpus_set.demos
    ours, mean = [], []
    for k in range(3):
        others = [d for i, d in enumerate(demos) if i != k]
        skill = learn_skill(others, LearnConfig(run_hmm=False, n_jobs=1))
        held = demos[k].positions
        ours.append(bench.dtw_distance(skill.trajectory.positions, held))
        peer = bench.dtw_aligned_mean([d.positions for d in others])
        mean.append(bench.dtw_distance(peer, held))
    assert np.mean(ours) < 0.95 * np.mean(mean)
