import numpy as np
import pytest

from skillcell.learning.dtw import (
    anchored_dtw,
    dtw,
    pairwise_mean_costs,
    smooth_increments,
    smooth_warp,
)


def warped_pair(n_ref=400, n_query=300):
    t = np.linspace(0.0, 1.0, n_ref)
    reference = np.column_stack([np.sin(2 * np.pi * t), np.cos(3 * np.pi * t)])
    u = np.linspace(0.0, 1.0, n_query)
    warp = u + 0.15 * np.sin(np.pi * u)  # monotone, fixed ends
    query = np.column_stack([np.sin(2 * np.pi * warp), np.cos(3 * np.pi * warp)])
    return t, reference, u, warp, query


def test_recovers_a_known_warp():
    t, reference, u, warp, query = warped_pair()
    alignment = dtw(query, reference)
    mapped = alignment.reference_index(query.shape[0]) / (reference.shape[0] - 1)
    assert np.abs(mapped - warp).max() < 0.01
    # Mapping query times (here u) onto the reference time line gives the warp back.
    np.testing.assert_allclose(
        alignment.map_times(u, t, np.array([0.25, 0.5])), np.interp([0.25, 0.5], u, warp), atol=0.01
    )


def test_path_is_monotone_and_connected_from_start_to_end():
    _, reference, _, _, query = warped_pair()
    path = dtw(query, reference, band=0.1).path
    assert tuple(path[0]) == (0, 0)
    assert tuple(path[-1]) == (query.shape[0] - 1, reference.shape[0] - 1)
    steps = np.diff(path, axis=0)
    assert np.all((steps >= 0) & (steps <= 1)) and np.all(steps.sum(axis=1) >= 1)


def test_band_agrees_with_full_search_when_the_warp_is_inside_it():
    _, reference, _, _, query = warped_pair()
    full = dtw(query, reference)
    banded = dtw(query, reference, band=0.2)
    assert banded.cost == pytest.approx(full.cost)
    # A band too narrow for the warp can only cost more.
    assert dtw(query, reference, band=0.01).cost >= full.cost


def test_identical_sequences_align_on_the_diagonal_at_zero_cost():
    x = np.random.default_rng(0).standard_normal((50, 3))
    alignment = dtw(x, x, band=0.1)
    assert alignment.cost == 0.0
    np.testing.assert_array_equal(alignment.path, np.column_stack([np.arange(50)] * 2))


def test_cost_equals_a_plain_reference_implementation():
    rng = np.random.default_rng(1)
    a, b = rng.standard_normal((17, 2)), rng.standard_normal((23, 2))
    d = np.linalg.norm(a[:, None] - b[None], axis=2)
    acc = np.full((18, 24), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, 18):
        for j in range(1, 24):
            acc[i, j] = d[i - 1, j - 1] + min(acc[i - 1, j], acc[i, j - 1], acc[i - 1, j - 1])
    assert dtw(a, b).cost == pytest.approx(acc[-1, -1])


def test_bad_input():
    with pytest.raises(ValueError, match="dimension"):
        dtw(np.zeros((5, 2)), np.zeros((5, 3)))
    with pytest.raises(ValueError):
        dtw(np.zeros((0, 2)), np.zeros((5, 2)))


def test_aligned_rms_ignores_timing_and_measures_offset():
    from skillcell.learning.dtw import aligned_rms

    # Dense sequences, so the sampling adds little to the distance.
    _, reference, _, _, query = warped_pair(n_ref=2000, n_query=1500)
    assert aligned_rms(query, reference, band=None) < 0.002
    shifted = aligned_rms(query + np.array([0.003, 0.004]), reference, band=None)
    # A 5 mm offset: the part along the path is absorbed by the alignment, the rest stays.
    assert 0.003 < shifted <= 0.0051


def test_non_finite_values_are_rejected():
    x = np.zeros((5, 2))
    y = np.zeros((5, 2))
    y[2, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        dtw(x, y)


def test_smooth_warp_is_strictly_increasing_with_pinned_ends():
    # A staircase warp, as DTW gives: runs on one reference sample and jumps over several.
    staircase = np.repeat(np.arange(0, 150, 5), 6).astype(float)  # 180 samples
    staircase[-1] = 149.0
    warp = smooth_warp(staircase, 150, sigma=10.0)
    assert warp[0] == 0.0 and warp[-1] == pytest.approx(149.0)
    assert np.all(np.diff(warp) > 0)
    # Smooth: the staircase's jumps (5 samples in one step) is spread out.
    assert np.abs(np.diff(warp)).max() < 0.25 * np.abs(np.diff(staircase)).max()
    # Still the same warp at large: within a few samples of the staircase away from the ends.
    assert np.abs(warp[20:-20] - staircase[20:-20]).max() < 6.0


def test_anchored_dtw_goes_through_every_anchor_and_never_maps_a_key_point_across_another():
    rng = np.random.default_rng(4)
    for _ in range(20):
        n, m = rng.integers(30, 120, size=2)
        a, b = rng.standard_normal((n, 2)), rng.standard_normal((m, 2))
        k = int(rng.integers(1, 6))
        qa = np.r_[0, np.sort(rng.choice(np.arange(1, n - 1), k, replace=False)), n - 1]
        ra = np.r_[0, np.sort(rng.choice(np.arange(1, m - 1), k, replace=False)), m - 1]
        path = anchored_dtw(a, b, qa, ra, band=0.3).path
        pairs = {tuple(p) for p in path}
        assert all((i, j) in pairs for i, j in zip(qa, ra, strict=True))
        # Every match lies in the same key-point segment on both sides.
        seg_q = np.searchsorted(qa, path[:, 0], side="right")
        seg_r = np.searchsorted(ra, path[:, 1], side="right")
        on_anchor = np.isin(path[:, 0], qa) | np.isin(path[:, 1], ra)
        assert np.all((seg_q == seg_r) | on_anchor)
        steps = np.diff(path, axis=0)
        assert np.all((steps >= 0) & (steps <= 1)) and np.all(steps.sum(axis=1) >= 1)


def test_anchored_dtw_without_inner_anchors_is_plain_dtw_and_drops_unordered_anchors():
    rng = np.random.default_rng(5)
    a, b = rng.standard_normal((40, 3)), rng.standard_normal((55, 3))
    plain = dtw(a, b, band=None)
    anchored = anchored_dtw(a, b, [0, 39], [0, 54], band=None)
    assert anchored.cost == pytest.approx(plain.cost)
    # A skipped state puts two key points on one sample: that pair is dropped, not an error.
    path = anchored_dtw(a, b, [0, 10, 10, 39], [0, 20, 30, 54]).path
    assert (10, 20) in {tuple(p) for p in path}
    with pytest.raises(ValueError, match="anchor"):
        anchored_dtw(a, b, [0, 10], [0])
    with pytest.raises(ValueError, match="anchor"):
        anchored_dtw(a, b, [0, 99], [0, 1])


def test_smooth_increments_keep_a_ramp_and_monotony():
    ramp = np.arange(50) * 0.01
    np.testing.assert_allclose(smooth_increments(ramp, 5.0), ramp, atol=1e-12)
    rng = np.random.default_rng(0)
    stairs = np.cumsum(rng.integers(0, 3, size=(3, 80)), axis=1).astype(float)
    smooth = smooth_increments(stairs, 4.0, axis=1)
    assert np.all(np.diff(smooth, axis=1) >= 0)
    np.testing.assert_allclose(smooth[:, 0], stairs[:, 0])
    # Within a step or two of the staircase, not bent towards the edge values at the ends.
    assert np.abs(smooth - stairs).max() < 4.0


def test_pairwise_mean_costs_are_each_pairs_dtw_cost_per_aligned_pair():
    rng = np.random.default_rng(3)
    sequences = [rng.normal(size=(n, 2)) for n in (12, 30, 30, 7)]
    for band in (None, 0.2):
        costs = pairwise_mean_costs(sequences, band=band)
        for i, j in [(0, 1), (1, 2), (2, 3), (0, 3)]:
            alignment = dtw(sequences[i], sequences[j], band=band)
            expected = alignment.cost / alignment.path.shape[0]
            assert costs[i, j] == costs[j, i] == pytest.approx(expected, rel=1e-12)
        assert np.all(np.diag(costs) == 0.0)
    with pytest.raises(ValueError, match="finite"):
        pairwise_mean_costs([sequences[0], np.full((5, 2), np.nan)])
