import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from skillcell.learning.synthetic import generate

PAPER_LENGTHS = {"painting": (14, 1393, 2073), "peening": (7, 2438, 2655)}


@pytest.mark.parametrize("task", ["painting", "peening"])
def test_default_seed_matches_paper_counts_and_lengths(task):
    n_demos, shortest, longest = PAPER_LENGTHS[task]
    synthetic = generate(task)
    assert synthetic.task == task
    assert len(synthetic.demos) == n_demos
    for demo in synthetic.demos:
        assert shortest <= demo.n_steps <= longest
        assert demo.times[0] == 0.0
        assert demo.sample_rate == pytest.approx(100.0)
        assert demo.orientations is not None
    assert synthetic.intended.orientations is not None


@pytest.mark.parametrize("task", ["painting", "peening"])
def test_deterministic_per_seed_and_different_across_seeds(task):
    a, b, c = (
        generate(task, n_demos=3),
        generate(task, n_demos=3),
        generate(task, n_demos=3, seed=1),
    )
    for da, db in zip(a.demos, b.demos, strict=True):
        np.testing.assert_array_equal(da.positions, db.positions)
        np.testing.assert_array_equal(da.orientations, db.orientations)
    assert a.demos[0].n_steps != c.demos[0].n_steps or not np.allclose(
        a.demos[0].positions, c.demos[0].positions
    )


@pytest.mark.parametrize("task", ["painting", "peening"])
def test_demos_deviate_a_few_millimetres_from_the_intended_path(task):
    synthetic = generate(task, n_demos=4)
    tree = cKDTree(synthetic.intended.positions)
    for demo in synthetic.demos:
        distance, _ = tree.query(demo.positions)
        rms_mm = 1000 * np.sqrt(np.mean(distance**2))
        assert 1.0 < rms_mm < 15.0


def test_painting_is_a_contour_then_raster_on_the_panel_plane():
    intended = generate("painting", n_demos=1).intended
    p = intended.positions
    assert np.ptp(p[:, 2]) < 1e-9  # planar, at the standoff
    assert p[:, 0].min() == pytest.approx(-0.28, abs=5e-3)
    assert p[:, 0].max() == pytest.approx(0.28, abs=5e-3)
    assert p[:, 1].min() == pytest.approx(-0.18, abs=5e-3)
    # The contour closes back at its start corner before the raster begins.
    returns = np.linalg.norm(p[:, :2] - p[0, :2], axis=1) < 0.01
    assert returns[len(p) // 4 :].any()
    # The tool axis (tool z) points into the panel (-z) throughout.
    axis = Rotation.from_quat(intended.orientations).apply([0.0, 0.0, 1.0])
    np.testing.assert_allclose(axis, np.tile([0.0, 0.0, -1.0], (len(p), 1)), atol=1e-9)


def test_peening_tool_stays_normal_to_the_cylinder():
    intended = generate("peening", n_demos=1).intended
    p = intended.positions
    radial = p[:, [0, 2]]
    np.testing.assert_allclose(np.linalg.norm(radial, axis=1), 0.65, atol=1e-9)
    inward = -np.column_stack([radial[:, 0], np.zeros(len(p)), radial[:, 1]]) / 0.65
    axis = Rotation.from_quat(intended.orientations).apply([0.0, 0.0, 1.0])
    np.testing.assert_allclose(np.einsum("ij,ij->i", axis, inward), 1.0, atol=1e-9)
    # Waving: the lateral coordinate changes direction many times.
    turns = np.sum(np.diff(np.sign(np.diff(p[:, 0]))) != 0)
    assert turns >= 15


def test_unknown_task_is_rejected():
    with pytest.raises(ValueError, match="unknown task"):
        generate("welding")
