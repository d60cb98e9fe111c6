import numpy as np
import pytest

from skillcell.learning.quantization import FeatureQuantizer, LBGQuantizer


def test_lbg_is_deterministic():
    rng = np.random.default_rng(0)
    X = rng.standard_normal((2000, 3))
    a = LBGQuantizer(16).fit(X)
    b = LBGQuantizer(16).fit(X.copy())
    np.testing.assert_array_equal(a.cluster_centers_, b.cluster_centers_)
    np.testing.assert_array_equal(a.predict(X), b.predict(X))


def test_lbg_finds_well_separated_clusters():
    rng = np.random.default_rng(1)
    truth = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 5.0], [5.0, 5.0]])
    X = np.concatenate([c + 0.1 * rng.standard_normal((300, 2)) for c in truth])
    q = LBGQuantizer(4).fit(X)
    c = q.cluster_centers_
    found = c[np.lexsort((c[:, 1], c[:, 0]))]  # by x, then y, like truth
    np.testing.assert_allclose(found, truth[np.lexsort((truth[:, 1], truth[:, 0]))], atol=0.05)
    assert q.distortion_ == pytest.approx(2 * 0.1**2, rel=0.2)


def test_lbg_one_dimensional_codebook_is_sorted_and_near_uniform_quantiles():
    rng = np.random.default_rng(2)
    x = rng.uniform(0.0, 1.0, 20000)
    q = LBGQuantizer(8).fit(x)
    centers = q.cluster_centers_[:, 0]
    assert np.all(np.diff(centers) > 0)
    # Optimal 8-level quantizer of U(0,1): centroids at (2k+1)/16.
    np.testing.assert_allclose(centers, (2 * np.arange(8) + 1) / 16, atol=0.02)
    # Non-power-of-two sizes are reached too.
    assert LBGQuantizer(5).fit(x).n_symbols_ == 5


def test_nearest_centroid_assignment():
    rng = np.random.default_rng(3)
    X = rng.standard_normal((500, 2))
    q = LBGQuantizer(6).fit(X)
    d = np.linalg.norm(X[:, None, :] - q.cluster_centers_[None], axis=2)
    np.testing.assert_array_equal(q.predict(X), np.argmin(d, axis=1))


def test_fewer_distinct_values_than_symbols():
    q = LBGQuantizer(8).fit(np.repeat([1.0, 2.0, 3.0], 10))
    assert q.n_symbols_ == 3
    np.testing.assert_allclose(q.cluster_centers_[:, 0], [1.0, 2.0, 3.0])
    assert LBGQuantizer(4).fit(np.ones(7)).n_symbols_ == 1


def test_bad_input():
    with pytest.raises(ValueError):
        LBGQuantizer(4).fit(np.array([1.0, np.nan]))
    with pytest.raises(ValueError):
        LBGQuantizer(0)


def test_feature_quantizer_quantizes_each_column_separately():
    rng = np.random.default_rng(4)
    a = np.column_stack([rng.standard_normal(300), 10 + rng.standard_normal(300)])
    fq = FeatureQuantizer(4).fit([a[:100], a[100:]])
    out = fq.transform([a])[0]
    assert out.shape == (300, 2) and out.dtype.kind == "i"
    assert fq.n_symbols_ == [4, 4]
    # Column 1's symbols order its values like column 0's do (1-D codebooks are sorted).
    for f in range(2):
        means = [a[out[:, f] == s, f].mean() for s in range(4)]
        assert np.all(np.diff(means) > 0)
