import numpy as np

from skillcell.learning.keypoints import (
    InitialKeyPoints,
    TransitionEvents,
    common_events,
    debounce,
    keypoints_from_labels,
    labels_from_keypoints,
)

LEVELS = np.array([0.0, 10.0, 20.0, 30.0])


def plateau_demo(labels, lengths, rng, flicker_at=None):
    """1-D feature: a plateau per segment at LEVELS[label], small noise, optional flicker."""
    values = np.concatenate([np.full(n, LEVELS[a]) for a, n in zip(labels, lengths, strict=True)])
    values = values + 0.01 * rng.standard_normal(values.size)
    if flicker_at is not None:
        values[flicker_at : flicker_at + 6 : 2] = LEVELS[3]  # a 1-sample blip, three times
    return values[:, None]


def test_common_transitions_of_a_constructed_example():
    rng = np.random.default_rng(0)
    # Common to all, in order: 0→1, 1→2, 2→0 (first pass), then 0→2 only in A and C,
    # 2→3 in all, 3→1 only in B. The debounced flicker in B must not create events.
    a = plateau_demo([0, 1, 2, 0, 2, 3], [40, 40, 40, 40, 40, 40], rng)
    b = plateau_demo([0, 1, 2, 0, 1, 2, 3, 1], [50, 30, 30, 40, 40, 40, 30, 30], rng, flicker_at=60)
    c = plateau_demo([0, 1, 2, 0, 2, 3], [30, 50, 40, 30, 50, 40], rng)
    detector = InitialKeyPoints(4, min_dwell=5, time_band=0.3, max_missing=0).fit([a, b, c])
    q = detector.quantizer_.cluster_centers_[:, 0]
    assert np.allclose(q, LEVELS, atol=0.1)  # clusters = plateaus
    tokens = [(int(t) // 4, int(t) % 4) for t in detector.common_tokens_]
    # 0→1, 1→2, 2→0, then B's 0→1→2 vs A/C's 0→2: no common 0→x; 2→3 is common.
    assert tokens == [(0, 1), (1, 2), (2, 0), (2, 3)]
    assert detector.n_keypoints == 6 and detector.n_states == 5
    np.testing.assert_array_equal(detector.keypoint_indices_[0], [0, 40, 80, 120, 200, 239])
    np.testing.assert_array_equal(detector.keypoint_indices_[1], [0, 50, 80, 110, 230, 289])
    labels = detector.labels_[0]
    assert labels[0] == 0 and labels[-1] == 4 and np.all(np.diff(labels) >= 0)
    assert labels[39] == 0 and labels[40] == 1
    # Consensus over most demos (here 2 of 3): A's and C's 0→2 is kept, and placed in B by DTW
    # where B leaves 0 (B goes 0→1→2 there instead).
    majority = InitialKeyPoints(4, min_dwell=5, time_band=0.3).fit([a, b, c])
    tokens = [(int(t) // 4, int(t) % 4) for t in majority.common_tokens_]
    assert tokens == [(0, 1), (1, 2), (2, 0), (0, 2), (2, 3)]
    np.testing.assert_array_equal(majority.placed_[1], [False, False, False, True, False])
    assert not majority.placed_[[0, 2]].any()
    np.testing.assert_array_equal(majority.keypoint_indices_[1], [0, 50, 80, 110, 150, 230, 289])
    np.testing.assert_array_equal(majority.keypoint_indices_[2], [0, 30, 80, 120, 150, 200, 239])


def test_cluster_count_from_the_data_and_the_fallback_without_transitions():
    rng = np.random.default_rng(2)
    demos = [
        plateau_demo([0, 1, 2, 3, 1], [40 + int(rng.integers(-5, 6)) for _ in range(5)], rng)
        for _ in range(4)
    ]
    detector = InitialKeyPoints(None, min_dwell=5).fit(demos)
    assert detector.n_clusters_ in (4, 8, 16, 32)
    tokens = [
        (int(t) // detector.n_clusters_, int(t) % detector.n_clusters_)
        for t in detector.common_tokens_
    ]
    assert len(tokens) >= 4 and not detector.fallback_
    # A motion with no recurring transition: equal-arc-length cuts, carried by DTW.
    ramps = [np.linspace(0, 1, n)[:, None] ** 2 for n in (90, 100, 110)]
    smooth = InitialKeyPoints(2, min_dwell=200, fallback_segments=4).fit(ramps)
    assert smooth.fallback_ and smooth.n_keypoints == 5
    for kp, r in zip(smooth.keypoint_indices_, ramps, strict=True):
        assert np.all(np.diff(kp) > 0)
        np.testing.assert_allclose(r[kp[1:-1], 0], [0.25, 0.5, 0.75], atol=0.03)


def test_time_band_forbids_matching_distant_events():
    early = TransitionEvents(np.array([7, 9]), np.array([10, 20]), np.array([0.1, 0.2]))
    late = TransitionEvents(np.array([9, 7]), np.array([80, 90]), np.array([0.8, 0.9]))
    # Without the band the token 7 (or 9) could be matched across the whole task.
    assert common_events([early, late], time_band=1.0).shape == (2, 1)
    assert common_events([early, late], time_band=0.2).shape == (2, 0)


def test_progressive_alignment_gives_a_subsequence_of_every_sequence():
    rng = np.random.default_rng(1)
    base = rng.integers(0, 5, 40)
    sequences = []
    for _ in range(5):
        keep = rng.random(40) > 0.2
        extra = rng.integers(0, 5, 40)
        tokens = np.where(keep, base, extra)
        times = np.linspace(0, 1, 40)
        sequences.append(TransitionEvents(tokens, np.arange(40), times))
    members = common_events(sequences, time_band=0.2)
    common = sequences[0].tokens[members[0]]
    assert common.size >= 15  # ~0.8^5 of 40 survive for sure, and chance matches add
    for seq, row in zip(sequences, members, strict=True):
        assert np.all(np.diff(row) > 0)
        np.testing.assert_array_equal(seq.tokens[row], common)


def test_debounce_absorbs_short_runs_into_the_previous_label():
    labels = np.array([0] * 10 + [1, 0, 1] + [0] * 5 + [2] * 10 + [3] * 2 + [4] * 10)
    out = debounce(labels, 4)
    assert np.array_equal(out[:18], np.zeros(18))
    assert np.array_equal(out[18:28], np.full(10, 2))
    assert np.array_equal(out[28:30], [2, 2])  # the 2-sample run of 3 disappears
    assert np.array_equal(out[30:], np.full(10, 4))


def test_labels_and_keypoints_round_trip_with_a_skipped_state():
    keypoints = np.array([0, 5, 9, 15, 19])
    labels = labels_from_keypoints(keypoints, 20)
    assert labels.tolist() == [0] * 5 + [1] * 4 + [2] * 6 + [3] * 5
    np.testing.assert_array_equal(keypoints_from_labels(labels, 4), keypoints)
    skipped = np.array([0] * 5 + [2] * 10 + [3] * 5)  # state 1 skipped
    np.testing.assert_array_equal(keypoints_from_labels(skipped, 4), [0, 5, 5, 15, 19])
    unreached = np.array([0] * 10 + [1] * 10)
    np.testing.assert_array_equal(keypoints_from_labels(unreached, 4), [0, 10, 19, 19, 19])
