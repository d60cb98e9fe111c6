"""The generalized trajectory: every demo's samples averaged, then a smoothing spline.

The paper (section 4) maps each demo's CRF key points onto the highest-CR demo's time line by
DTW and fits a spline weighted by inverse cross-demo variance through those points only
(:func:`generalize_keypoints`, kept as ``LearnConfig(generalization="paper")``). Between key
points that loses shape, and a plain DTW-aligned mean of the demos beat it on the corpus of
:mod:`skillcell.learning.corpus` (benchmarks/README.md).

Ours (:func:`generalize`, the default), each step with what it measured on the corpus (one set
per family, three folds, DTW distance to the held-out demo relative to the DTW-aligned mean):

1. Reference = the demos' DTW medoid on positions (:func:`position_medoid`), not the highest-CR
   demo: the average starts least biased.
2. Every sample of every demo is averaged by DTW barycenter averaging
   (:mod:`skillcell.learning.barycenter`, 2 rounds) on positions scaled by one scalar
   (normalized position and velocity: 1.058 of the mean; positions alone 0.957 — a ×2 speed
   change doubles the velocity features), every demo alike.
   Anchoring the alignments on the CRF key points (``anchor_keypoints``) is available but
   off: the CRF key points of human-like demos are not exact enough, and forcing DTW through
   them cost up to 36 % on the zig-zags.
3. The time line is the demos' median time step (:func:`~skillcell.learning.barycenter.
   median_timeline`): a pause or hesitation in one demo does not appear, the speed profile
   stays human, the duration is the demos' median.
4. Each demo's matched samples are pulled to within 2 robust standard deviations of the
   per-sample median of the demos (:func:`~skillcell.learning.barycenter.winsorized_values`):
   a skipped or repeated stroke in one demo no longer bends the average towards its chord
   (1.022-1.152 of the mean on those sets before, 0.970-1.027 after; clean sets within 0.5 %).
5. One smoothing cubic spline per coordinate through all the matched samples, its smoothing
   chosen by leave-one-demo-out cross-validation (:func:`replicate_smoothing_spline`: the
   smoothing that best predicts a demo from the others; GCV, which takes every residual for
   independent noise, left the peening demos' averaged tremor in, jerk p99 4.7× against
   1.8×), sampled uniformly at the demos' rate, at rest at the ends where the demos are. The
   points weigh alike: the paper's inverse-variance weights made the fit follow the
   low-variance stretches and raised the jerk p99 25× on the rest-to-rest test demos.

Orientation is averaged on the same alignment and splined in a tangent space: each quaternion
q becomes log(q̄⁻¹ ⊗ q), a rotation vector relative to the Markley mean q̄ of all of them, and
back by the exponential. That is sound while the orientations stay well within a half-turn of
their mean (a hand-held tool's do); raw quaternion components are never averaged or splined.

The tool's process signal (on/off and level), where the demos carry one, rides on the same
alignment and becomes consensus switching points (:mod:`skillcell.learning.process`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy import sparse
from scipy.interpolate import BSpline
from scipy.linalg import eigh
from scipy.optimize import minimize_scalar

from skillcell.learning.barycenter import (
    N_ROUNDS,
    Barycenter,
    anchored_barycenter,
    winsorized_values,
)
from skillcell.learning.demonstration import Demonstration
from skillcell.learning.dtw import pairwise_mean_costs
from skillcell.learning.features import velocities
from skillcell.learning.orientation import (
    align_signs,
    mean_quaternion,
    quaternion_multiply,
    relative_rotvec,
    rotvec_to_quaternion,
)
from skillcell.learning.process import ProcessSignalGeneralizer
from skillcell.learning.skill import GeneralizedTrajectory

MEDOID_SAMPLES = 400  # per demo, for the DTW medoid (position_medoid)

# Smallest variance a group is credited with: the tracker's noise (0.5 mm, ~0.1°), or for a
# motion smaller than 10 cm across, 0.5 % of its extent (a 2 cm motion's demos agree to a few
# tenths of a millimetre, and a 0.5 mm floor would flatten their weights). Without it a group
# where demos agree to the micrometre would pin the spline with an unbounded weight.
POSITION_NOISE = 0.5e-3
POSITION_NOISE_FRACTION = 0.005
ANGLE_VARIANCE_FLOOR = np.deg2rad(0.1) ** 2
# Mirrored span at each end for starting and ending at rest: several times the smoothing
# length GCV picks on tracker-rate demos (a few tenths of a second), so the mirror decides the
# end slope and nothing else; at most a quarter of a short motion.
REST_WINDOW_S = 1.0
REST_WINDOW_FRACTION = 0.25
# A demo is at rest at an end when its speed there is below 10 % of its own typical moving
# speed (the 90th percentile of its speed), whatever the motion's size: a painting stroke cut
# mid-way moves at ~0.4 m/s against a few cm/s for a tool coming to rest. The end speed comes
# from a quadratic fit over 0.3 s of samples (a window in time, so in samples it follows the
# rate; shorter windows let tracker noise pass for speed).
REST_FRACTION = 0.1
REST_PROBE_S = 0.3
# 10 knots a second: finer than the demonstrated motion (strokes of ~1 s, corners of ~0.25 s;
# 0.05 s gave the same errors within 0.01 mm) while GCV, not the knots, decides the smoothness.
# A motion shorter than 5 s still gets 50 knot intervals.
KNOT_SPACING_S = 0.1
MIN_KNOT_INTERVALS = 50
# But a knot interval spans at least 1.5 sample steps: a short motion at a low rate (a 1.2 s
# loop at 30 Hz, 36 samples) had more knots than samples, and since every demo's curve lies on
# the same sample times, the leave-one-demo-out smoothing cannot see what the spline does
# between them: with the time line unsmoothed it swung 1.4 m out on a 3 cm loop. Capped, the
# 30 Hz corpus loops went from 1.075 to 1.027 of the DTW-aligned mean; faster sets unchanged.
MIN_SAMPLES_PER_KNOT = 1.5
# Third differences of the coefficients (~ the integral of f'''^2): the roughness that matters
# to the robot's time parametrization is jerk; against second differences (~ f''^2) it cut the
# jerk p99 by 5-15 % at the same error to the intended path (benchmarks/generalization.py).
PENALTY_ORDER = 3


def anchor_points(keypoints: np.ndarray, points_per_segment: int) -> np.ndarray:
    """Fractional sample indices of the pooled points of one demo.

    Parameters
    ----------
    keypoints : array of int, shape (n_keypoints,)
    points_per_segment : int

    Returns
    -------
    array, shape ((n_keypoints - 1) · (points_per_segment + 1) + 1,)
        Key point k sits at entry k · (points_per_segment + 1); between them the segment's
        points at fractions 1/(M+1) .. M/(M+1).
    """
    keypoints = np.asarray(keypoints, dtype=float)
    fractions = np.arange(points_per_segment + 1) / (points_per_segment + 1)
    inner = keypoints[:-1, None] + fractions[None, :] * np.diff(keypoints)[:, None]
    return np.concatenate([inner.ravel(), keypoints[-1:]])


def weighted_smoothing_spline(
    times: np.ndarray,
    values: np.ndarray,
    weights: np.ndarray,
    *,
    rest_at: tuple[bool, bool] = (False, False),
    knot_spacing: float = KNOT_SPACING_S,
) -> list[BSpline]:
    """One weighted smoothing cubic spline per column, its smoothing chosen by GCV.

    Each column's cubic spline f (B-splines on knots ``knot_spacing`` apart, far finer than
    anything a hand-held tool does) minimizes Σ wᵢ (yᵢ - f(tᵢ))² + λ·‖D₃c‖², the third
    differences of the coefficients standing in for ∫ f'''² (a P-spline, Eilers & Marx 1996).
    λ minimizes the generalized cross-validation score n·RSS / (n - tr H)², searched in log λ
    through the Demmler–Reinsch basis (one generalized eigenproblem per column, then every λ
    costs O(n_coefficients)). GCV only uses the weights' ratios: a point with a tenth of the
    variance pulls ten times as hard, and the noise level is estimated from the data.

    Why not FITPACK's ``UnivariateSpline(s=n)``: its condition Σ w·r² ≤ n is met
    by adding knots where the residual budget is exceeded; where pooled points disagree more than
    their weights admit (demos warped a little apart where the tool is fast) it crowded knots and
    chased them — the 2 cm jump near the painting path's end. Nor scipy's
    ``make_smoothing_spline``: its GCV search is a bounded scalar search on a linear λ scale that
    ends at a local optimum; on the peening strokes it smoothed them away to a straight line.

    Parameters
    ----------
    times : array, shape (n_points,)
    values : array, shape (n_points, n_dims)
    weights : array, shape (n_points, n_dims)
        Weights of the squared residuals (inverse variances).
    rest_at : (bool, bool)
        Start / end at rest: the points within ``REST_WINDOW_S`` (at most a quarter of the
        time span) of that end are mirrored about
        it (t → 2·t_end - t), so the fitted spline is (nearly) symmetric there and its slope at
        the end ~0, as for a demonstration that starts or ends with the tool still. False leaves
        that end free.
    knot_spacing : float
        Seconds between knots.

    Returns
    -------
    list of scipy.interpolate.BSpline, one per column
        Each maps times, shape (k,), to values, shape (k,); defined on the points' time span.
    """
    times = np.asarray(times, dtype=float)
    values = np.asarray(values, dtype=float)
    weights = np.asarray(weights, dtype=float)
    if any(rest_at):
        window = min(REST_WINDOW_S, REST_WINDOW_FRACTION * float(np.ptp(times)))
        times, values, weights = _mirror_ends(times, values, weights, window, rest_at)
    knots, basis, penalty = _penalized_basis(times, knot_spacing)
    return [
        BSpline(knots, _gcv_coefficients(basis, values[:, d], weights[:, d], penalty), 3)
        for d in range(values.shape[1])
    ]


def replicate_smoothing_spline(
    times: np.ndarray,
    curves: np.ndarray,
    *,
    rest_at: tuple[bool, bool] = (False, False),
    knot_spacing: float = KNOT_SPACING_S,
) -> list[BSpline]:
    """One smoothing cubic spline per column through the mean of replicated curves, its
    smoothing chosen by leave-one-curve-out cross-validation.

    The spline is the P-spline of :func:`weighted_smoothing_spline` through every curve's
    points (weighed alike), but λ minimizes how far the fit to all curves but one lies from
    the one left out, summed over the curves (Rice & Silverman 1991): the error of predicting
    a new curve, which is what a generalized demonstration is for. GCV treats every point's
    residual as independent noise; a demo's deviation from the others is smooth along the
    path (a wider loop, a later corner, tremor of its own), so GCV mistook the averaged
    deviations for shape on some curves and shape for noise on others. With every curve on
    the same time points the fit to any subset is the fit to the subset's mean, so one
    generalized eigenproblem serves every fold, column and λ.

    Parameters
    ----------
    times : array, shape (n_points,)
    curves : array, shape (n_curves, n_points, n_dims)
        Every curve's values at ``times``; at least two curves.
    rest_at : (bool, bool)
        As for :func:`weighted_smoothing_spline`.
    knot_spacing : float
        Seconds between knots.

    Returns
    -------
    list of scipy.interpolate.BSpline, one per column
    """
    times = np.asarray(times, dtype=float)
    curves = np.asarray(curves, dtype=float)
    n_curves, _, n_dims = curves.shape
    if n_curves < 2:
        raise ValueError("leave-one-curve-out needs at least two curves")
    if any(rest_at):
        window = min(REST_WINDOW_S, REST_WINDOW_FRACTION * float(np.ptp(times)))
        times, index = _mirror(times, window, rest_at)
        curves = curves[:, index]
    knots, basis, penalty = _penalized_basis(times, knot_spacing)
    gram = (basis.T @ basis).toarray()
    gram[np.diag_indices_from(gram)] += 1e-9 * np.trace(gram) / gram.shape[0]
    eigenvalues, vectors = eigh(penalty, gram)
    eigenvalues = np.clip(eigenvalues, 0.0, None)
    # u[k, :, d]: curve k's column d in the Demmler–Reinsch basis (Vᵀ Bᵀ y). A fit
    # c = V (I + λS)⁻¹ z leaves ‖Bc - y‖² = yᵀy - 2 Σ shrink·z·u + Σ shrink²·z², as VᵀBᵀBV = I.
    projected = np.stack([vectors.T @ (basis.T @ curves[k]) for k in range(n_curves)])
    others = (projected.sum(axis=0) - projected) / (n_curves - 1)  # each fold's mean
    splines = []
    for d in range(n_dims):
        z, u = others[:, :, d], projected[:, :, d]
        square, cross = np.sum(z * z, axis=0), np.sum(z * u, axis=0)

        def score(log_lam: float, square=square, cross=cross) -> float:
            shrink = 1.0 / (1.0 + np.exp(log_lam) * eigenvalues)
            return float(np.sum(shrink * shrink * square) - 2.0 * np.sum(shrink * cross))

        shrink = 1.0 / (1.0 + np.exp(_best_log_lambda(score, eigenvalues)) * eigenvalues)
        splines.append(BSpline(knots, vectors @ (shrink * projected[:, :, d].mean(axis=0)), 3))
    return splines


def _penalized_basis(
    times: np.ndarray, knot_spacing: float
) -> tuple[np.ndarray, sparse.csr_array, np.ndarray]:
    """Knots, the cubic B-spline design matrix at ``times`` (sparse, (n_points,
    n_coefficients)) and the third-difference penalty matrix of the coefficients."""
    start, end = float(times.min()), float(times.max())
    # No more knot intervals than distinct times: between sparse points finer knots only let
    # the spline wander where no data holds it.
    n_distinct = np.unique(np.round(times, 6)).shape[0]
    n_inner = max(1, min(int(np.ceil((end - start) / knot_spacing)), n_distinct - 1))
    inner = np.linspace(start, end, n_inner + 1)
    knots = np.concatenate([[start] * 3, inner, [end] * 3])
    basis = BSpline.design_matrix(times, knots, 3).tocsr()
    difference = np.diff(np.eye(basis.shape[1]), n=PENALTY_ORDER, axis=0)
    return knots, basis, difference.T @ difference


def _best_log_lambda(score: Callable[[float], float], eigenvalues: np.ndarray) -> float:
    """The log λ minimizing ``score``: a grid over 50 e-folds around the penalty's typical
    eigenvalue, then a bounded search between the best grid point's neighbours."""
    positive = eigenvalues[eigenvalues > 1e-12 * eigenvalues.max()]
    centre = -np.log(np.median(positive))
    grid = centre + np.linspace(-25.0, 25.0, 101)
    best = int(np.argmin([score(g) for g in grid]))
    low, high = grid[max(best - 1, 0)], grid[min(best + 1, grid.shape[0] - 1)]
    return float(minimize_scalar(score, bounds=(low, high), method="bounded").x)


def _gcv_coefficients(
    basis: sparse.csr_array, y: np.ndarray, w: np.ndarray, penalty: np.ndarray
) -> np.ndarray:
    """Coefficients of the penalized weighted least squares fit at the GCV-optimal λ."""
    w = w / w.mean()
    gram = (basis.T @ sparse.diags_array(w) @ basis).toarray()
    # A knot interval without points leaves the Gram matrix singular; the ridge is far below
    # any penalty GCV picks.
    gram[np.diag_indices_from(gram)] += 1e-9 * np.trace(gram) / gram.shape[0]
    rhs = basis.T @ (w * y)
    # Demmler–Reinsch: penalty·v = s·gram·v with Vᵀ gram V = I, so for every λ the fit is
    # c = V (I + λS)⁻¹ Vᵀ rhs, tr H = Σ 1/(1 + λs), RSS = yᵀWy - Σ z²·(2/(1+λs) - 1/(1+λs)²).
    eigenvalues, vectors = eigh(penalty, gram)
    eigenvalues = np.clip(eigenvalues, 0.0, None)
    z = vectors.T @ rhs
    total = float(np.sum(w * y * y))
    n = y.shape[0]

    def gcv(log_lam: float) -> float:
        shrink = 1.0 / (1.0 + np.exp(log_lam) * eigenvalues)
        rss = max(total - float(np.sum(z * z * (2 * shrink - shrink * shrink))), 0.0)
        dof = float(np.sum(shrink))
        return n * rss / max(n - dof, 1.0) ** 2

    shrink = 1.0 / (1.0 + np.exp(_best_log_lambda(gcv, eigenvalues)) * eigenvalues)
    return vectors @ (shrink * z)


def _mirror_ends(
    times: np.ndarray,
    values: np.ndarray,
    weights: np.ndarray,
    window: float,
    ends: tuple[bool, bool],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The points plus their mirror images about the chosen ends (those within ``window``)."""
    mirrored, index = _mirror(times, window, ends)
    return mirrored, values[index], weights[index]


def _mirror(
    times: np.ndarray, window: float, ends: tuple[bool, bool]
) -> tuple[np.ndarray, np.ndarray]:
    """``times`` with their mirror images about the chosen ends (those within ``window``),
    and the index into ``times`` of each, for taking the values that go with them."""
    start, end = times.min(), times.max()
    window = min(window, 0.5 * (end - start))
    head = (times > start) & (times <= start + window) & ends[0]
    tail = (times < end) & (times >= end - window) & ends[1]
    everything = np.arange(times.shape[0])
    index = np.concatenate([everything[head], everything, everything[tail]])
    mirrored = np.concatenate([2 * start - times[head], times, 2 * end - times[tail]])
    return mirrored, index


def at_rest(demos: Sequence[Demonstration]) -> tuple[bool, bool]:
    """Whether the demos start / end with the tool still (median over the demos).

    The end velocity is the slope at that end of a least-squares quadratic through the first /
    last ``REST_PROBE_S`` of positions: robust to the tracker's per-sample noise (which makes a
    finite-difference speed of a still tool read ~0.1 m/s), and zero for a tool that starts from
    rest however fast it then accelerates.
    """
    speeds = []
    for demo in demos:
        span = max(3, min(demo.n_steps, round(REST_PROBE_S * demo.sample_rate)))
        typical = np.percentile(np.linalg.norm(velocities(demo.times, demo.positions), axis=1), 90)
        ends = []
        for index in (np.arange(span), np.arange(demo.n_steps - span, demo.n_steps)[::-1]):
            dt = demo.times[index] - demo.times[index[0]]
            slope = np.polynomial.polynomial.polyfit(dt, demo.positions[index], 2)[1]
            ends.append(np.linalg.norm(slope) / max(typical, 1e-300))
        speeds.append(ends)
    head, tail = np.median(np.asarray(speeds), axis=0) < REST_FRACTION
    return bool(head), bool(tail)


def knot_spacing(out_times: np.ndarray) -> float:
    """Seconds between spline knots: ``KNOT_SPACING_S``, finer for a motion under 5 s, never
    under ``MIN_SAMPLES_PER_KNOT`` sample steps of ``out_times``."""
    span = float(out_times[-1] - out_times[0])
    spacing = min(KNOT_SPACING_S, span / MIN_KNOT_INTERVALS)
    return max(spacing, MIN_SAMPLES_PER_KNOT * span / max(1, out_times.shape[0] - 1))


def position_variance_floor(demos: Sequence[Demonstration]) -> float:
    """The smallest position variance a pooled group is credited with (m²): the tracker's
    noise, or 0.5 % of the motion's extent for a motion under 10 cm across."""
    stacked = np.concatenate([d.positions for d in demos])
    extent = float(np.max(np.ptp(stacked, axis=0)))
    return min(POSITION_NOISE, POSITION_NOISE_FRACTION * extent) ** 2 or POSITION_NOISE**2


def _evaluate(splines: Sequence[BSpline], at: np.ndarray) -> np.ndarray:
    return np.column_stack([spline(at) for spline in splines])


def generalize_keypoints(
    demos: Sequence[Demonstration],
    keypoints: Sequence[np.ndarray],
    reference_times: Sequence[np.ndarray],
    reference: int,
    *,
    points_per_segment: int = 8,
    rest_at_ends: bool = True,
) -> GeneralizedTrajectory:
    """The paper's generalization: a spline through the warped key points, on the reference
    demo's time line.

    Parameters
    ----------
    demos : sequence of Demonstration
    keypoints : sequence of array of int, shape (n_keypoints,)
        Key points' sample indices per demo; the same count in every demo (first and last
        sample included).
    reference_times : sequence of array, shape (n_steps,)
        Per demo, the reference-time (s from the reference's start) of each of its samples,
        from DTW; the identity for the reference itself.
    reference : int
        Index of the reference demo.
    points_per_segment : int
        Pooled points between consecutive key points (0 = key points only).
    rest_at_ends : bool
        Start / end at rest (zero velocity) where the demonstrations do (:func:`at_rest`); see
        ``rest_at`` of :func:`weighted_smoothing_spline`. False leaves both ends free.

    Returns
    -------
    GeneralizedTrajectory
    """
    counts = {len(k) for k in keypoints}
    if len(counts) != 1:
        raise ValueError(f"every demo needs the same number of key points, got {sorted(counts)}")
    n_keypoints = counts.pop()
    if n_keypoints < 2:
        raise ValueError("generalization needs at least 2 key points per demo")
    stride = points_per_segment + 1
    anchors = [anchor_points(k, points_per_segment) for k in keypoints]
    samples = [np.arange(d.n_steps) for d in demos]
    times = np.stack(
        [np.interp(a, s, r) for a, s, r in zip(anchors, samples, reference_times, strict=True)]
    )
    positions = np.stack(
        [
            np.column_stack([np.interp(a, s, d.positions[:, c]) for c in range(3)])
            for a, s, d in zip(anchors, samples, demos, strict=True)
        ]
    )  # (n_demos, n_groups, 3)
    ref = demos[reference]
    out_times = ref.times - ref.times[0]
    variance = _variance_at_same_time(
        [d.positions for d in demos], reference_times, out_times, position_variance_floor(demos)
    )
    weights = 1.0 / _interp_rows(times, out_times, variance)
    rest_at = at_rest(demos) if rest_at_ends else (False, False)
    splines = weighted_smoothing_spline(
        times.ravel(),
        positions.reshape(-1, 3),
        weights.reshape(-1, 3),
        rest_at=rest_at,
        knot_spacing=knot_spacing(out_times),
    )
    out_positions = _evaluate(splines, out_times)
    out_orientations = None
    if all(d.orientations is not None for d in demos):
        out_orientations = _generalize_orientation(
            demos, anchors, times, reference_times, out_times, rest_at
        )
    keypoint_times = times[:, ::stride].mean(axis=0)
    keypoint_positions = _evaluate(splines, keypoint_times)
    return GeneralizedTrajectory(
        times=out_times,
        positions=out_positions,
        orientations=out_orientations,
        keypoint_times=keypoint_times,
        keypoint_positions=keypoint_positions,
    )


def generalize(
    demos: Sequence[Demonstration],
    keypoints: Sequence[np.ndarray],
    reference: int,
    *,
    anchor_keypoints: bool = False,
    n_rounds: int = N_ROUNDS,
    time_smoothing_s: float = 0.1,
    rest_at_ends: bool = True,
) -> GeneralizedTrajectory:
    """Generalize demonstrations into one trajectory: DBA of every sample, then the spline.

    Parameters
    ----------
    demos : sequence of Demonstration
    keypoints : sequence of array of int, shape (n_keypoints,)
        Corresponding key points' sample indices per demo (the CRF's), the same count in every
        demo.
    reference : int
        The demo the average starts from (:func:`position_medoid`).
    anchor_keypoints : bool
        Force the alignments through the corresponding key points
        (:func:`skillcell.learning.dtw.anchored_dtw`); off by default (module docstring: the
        CRF key points of the corpus are not exact enough, and anchoring on them cost up to
        36 % on the zig-zags).
    n_rounds : int
        DBA rounds.
    time_smoothing_s : float
        Gaussian smoothing (s) of the average time line.
    rest_at_ends : bool
        Start / end at rest where the demonstrations do (:func:`at_rest`).

    Returns
    -------
    GeneralizedTrajectory
        Sampled uniformly at the demos' median rate over the median duration; key points at
        the reference's key points on the average time line.
    """
    if len({len(k) for k in keypoints}) != 1:
        raise ValueError("every demo needs the same number of key points")
    rate = float(np.median([d.sample_rate for d in demos]))
    with_orientation = all(d.orientations is not None for d in demos)
    values = [d.positions for d in demos]
    if with_orientation:
        signed = [align_signs(d.orientations) for d in demos]
        mean = mean_quaternion(np.concatenate(signed))
        values = [
            np.hstack([p, relative_rotvec(q, mean)]) for p, q in zip(values, signed, strict=True)
        ]
    with_process = any(d.has_process for d in demos)
    if with_process:  # carried along by the same alignment, behind the spline's columns
        values = [np.hstack([v, process_columns(d)]) for v, d in zip(values, demos, strict=True)]
    anchors = keypoints if anchor_keypoints else [np.array([0, d.n_steps - 1]) for d in demos]
    barycenter = anchored_barycenter(
        scaled_positions(demos),
        values,
        [d.times - d.times[0] for d in demos],
        anchors,
        reference,
        band=None,
        n_rounds=n_rounds,
        time_smoothing=time_smoothing_s * rate,
    )
    # Uniform samples at the demos' rate: the robot's planner interpolates between samples,
    # and the average's own, uneven samples made that interpolation jerky.
    duration = float(barycenter.times[-1])
    out_times = np.linspace(0.0, duration, max(2, round(duration * rate) + 1))
    rest_at = at_rest(demos) if rest_at_ends else (False, False)
    splines = [
        _barycenter_spline(barycenter, slice(3 * g, 3 * g + 3), rest_at, out_times)
        for g in range(1 + with_orientation)
    ]
    out_orientations = None
    if with_orientation:
        q = quaternion_multiply(mean, rotvec_to_quaternion(_evaluate(splines[1], out_times)))
        out_orientations = q / np.linalg.norm(q, axis=1, keepdims=True)
    keypoint_times = barycenter.times[np.asarray(keypoints[reference])]
    out_positions = _evaluate(splines[0], out_times)
    process = None
    if with_process:
        steps = np.linalg.norm(np.diff(out_positions, axis=0), axis=1)
        path = np.interp(barycenter.times, out_times, np.concatenate([[0.0], np.cumsum(steps)]))
        matched = barycenter.values[:, :, -2:]  # (n_demos, m, [on, level])
        process = (
            ProcessSignalGeneralizer()
            .fit(matched[:, :, 0], barycenter.times, path, matched[:, :, 1])
            .profile(out_times)
        )
    return GeneralizedTrajectory(
        times=out_times,
        positions=out_positions,
        orientations=out_orientations,
        keypoint_times=keypoint_times,
        keypoint_positions=_evaluate(splines[0], keypoint_times),
        process=process,
    )


def process_columns(demo: Demonstration) -> np.ndarray:
    """The demo's process signal as columns [on, level], shape (n_steps, 2): NaN where not
    recorded (a level absent with the state recorded reads as 1 while on)."""
    if demo.process_on is None:
        return np.full((demo.n_steps, 2), np.nan)
    level = demo.process_on if demo.process_level is None else demo.process_level
    return np.column_stack([demo.process_on, level])


def position_medoid(demos: Sequence[Demonstration]) -> int:
    """The demo with the least summed DTW distance (cost per aligned pair, on
    :func:`scaled_positions`, each demo decimated to at most ``MEDOID_SAMPLES`` samples: the
    cost per aligned pair barely moves with the rate) to the others."""
    short = [p[:: max(1, -(-p.shape[0] // MEDOID_SAMPLES))] for p in scaled_positions(demos)]
    return int(np.argmin(pairwise_mean_costs(short, band=None).sum(axis=1)))


def scaled_positions(demos: Sequence[Demonstration]) -> list[np.ndarray]:
    """Positions centred on their common mean and divided by one scalar, their RMS distance
    to it: what the averaging aligns, with the geometry kept (per-axis normalization would
    stretch a flat shape's thin axis).

    Returns
    -------
    list of array, shape (n_steps, 3)
    """
    stacked = np.concatenate([d.positions for d in demos])
    centre = stacked.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((stacked - centre) ** 2, axis=1)))) or 1.0
    return [(d.positions - centre) / scale for d in demos]


def _barycenter_spline(
    barycenter: Barycenter,
    columns: slice,
    rest_at: tuple[bool, bool],
    out_times: np.ndarray,
) -> list[BSpline]:
    """The smoothing spline through every demo's matched values of ``columns``, its smoothing
    chosen by leave-one-demo-out cross-validation (:func:`replicate_smoothing_spline`), each
    demo weighed alike. GCV through the same points (:func:`weighted_smoothing_spline`) left
    the peening demos' averaged tremor in: jerk p99 4.7× the intended path's against 2.1×,
    at 3.95 against 4.05 mm RMS; on painting CV was closer (1.45 against 1.59 mm RMS) at a
    jerk p99 of 1.37× against 1.18× (benchmarks/generalization.py). The paper's inverse-
    variance point weights (and the demos' consistency weights) made the fit follow the
    low-variance stretches closely: jerk p99 25× (demo weights alone 6×) on the rest-to-rest
    test demos."""
    values = winsorized_values(barycenter.values[:, :, columns])  # (n_demos, m, 3)
    if values.shape[0] < 2:
        return weighted_smoothing_spline(
            barycenter.times,
            values[0],
            np.ones(values.shape[1:]),
            rest_at=rest_at,
            knot_spacing=knot_spacing(out_times),
        )
    return replicate_smoothing_spline(
        barycenter.times, values, rest_at=rest_at, knot_spacing=knot_spacing(out_times)
    )


def _generalize_orientation(
    demos: Sequence[Demonstration],
    anchors: Sequence[np.ndarray],
    times: np.ndarray,
    reference_times: Sequence[np.ndarray],
    out_times: np.ndarray,
    rest_at: tuple[bool, bool],
) -> np.ndarray:
    signed = [align_signs(d.orientations) for d in demos]
    mean = mean_quaternion(np.concatenate(signed))
    tangents = [relative_rotvec(q, mean) for q in signed]  # (n_steps, 3) per demo
    pooled = np.stack(
        [
            np.column_stack([np.interp(a, np.arange(t.shape[0]), t[:, c]) for c in range(3)])
            for a, t in zip(anchors, tangents, strict=True)
        ]
    )  # (n_demos, n_groups, 3)
    variance = _variance_at_same_time(tangents, reference_times, out_times, ANGLE_VARIANCE_FLOOR)
    weights = 1.0 / _interp_rows(times, out_times, variance)
    splines = weighted_smoothing_spline(
        times.ravel(),
        pooled.reshape(-1, 3),
        weights.reshape(-1, 3),
        rest_at=rest_at,
        knot_spacing=knot_spacing(out_times),
    )
    q = quaternion_multiply(mean, rotvec_to_quaternion(_evaluate(splines, out_times)))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _variance_at_same_time(
    values: Sequence[np.ndarray],
    reference_times: Sequence[np.ndarray],
    out_times: np.ndarray,
    floor: float,
) -> np.ndarray:
    """Variance across demos of their values warped onto the reference time line.

    This is the paper's "variance relative to the other trajectories with the same time stamps":
    every demo is evaluated at each reference time, so a demo that is merely faster or slower
    somewhere does not count as variability. Returns shape (n_out, n_dims), at least ``floor``.
    """
    warped = np.stack(
        [
            np.column_stack([np.interp(out_times, r, v[:, c]) for c in range(v.shape[1])])
            for v, r in zip(values, reference_times, strict=True)
        ]
    )
    return warped.var(axis=0) + floor


def _interp_rows(times: np.ndarray, grid: np.ndarray, table: np.ndarray) -> np.ndarray:
    """``table`` (n_grid, n_dims) interpolated at ``times`` (any shape) → (*times.shape, n_dims)."""
    flat = times.ravel()
    out = np.column_stack([np.interp(flat, grid, table[:, c]) for c in range(table.shape[1])])
    return out.reshape(*times.shape, table.shape[1])
