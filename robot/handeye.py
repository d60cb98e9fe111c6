"""Robot-world / hand-eye calibration: solve ``A_i X = Y B_i`` for both unknowns.

A marker the tracker follows is mounted on the flange. At pose i the robot's forward kinematics
give ``A_i = base_T_flange`` and the tracker measures ``B_i = tracker_T_marker``; both unknowns are
rigid and constant:

* ``X = flange_T_marker`` — where the marker sits on the flange;
* ``Y = base_T_tracker`` — where the tracker sits in the robot base frame;

so that ``base_T_marker = A_i X = Y B_i`` for every pose.

Method:

1. **Closed-form start** (Li, Wang and Wu 2010, "Simultaneous robot-world and hand-eye
   calibration using dual-quaternions and Kronecker product"): ``R_Ai R_X = R_Y R_Bi`` is linear
   in ``vec(R_X), vec(R_Y)``: ``[I ⊗ R_Ai, -(R_Biᵀ ⊗ I)] [vec R_X; vec R_Y] = 0``. The right
   singular vector of the stacked (9N × 18) matrix with the smallest singular value, scaled to a
   positive determinant and projected onto SO(3), gives both rotations; the translations then
   solve ``R_Ai t_X - t_Y = R_Y t_Bi - t_Ai`` by linear least squares (3N × 6).
2. **Refinement on SE(3)**, both frames jointly: ``X = X0 exp6(ξ_X)``, ``Y = Y0 exp6(ξ_Y)``,
   with ``scipy.optimize.least_squares`` (analytic Jacobian, iterated to convergence) on the
   residuals ``log6((Y B_i)⁻¹ A_i X)`` (Pinocchio's ``log6``), the translation part divided by
   ``translation_scale`` and the rotation part by ``rotation_scale``, the tracker's noise σ
   (0.1 mm, 0.05°): the maximum-likelihood estimate under that noise (:func:`refine`). An
   optional robust loss (``soft_l1``, ``huber``, ...) limits the pull of one bad pose.
3. **Checks**: the residual of every pose (mm, deg) and the worst one; a leave-one-pose-out
   check (solve without pose i, predict ``B_i = Y⁻¹ A_i X``, compare with the measurement); the
   pose set must rotate about at least two distinct axes by a usable angle.
4. **A pose that stands out is left out** (a marker half occluded, a reflection). For each pose
   k: solve without it, take its error against that solution and the median residual of the
   other poses under the same solution, in position and in rotation; the score is the larger
   ratio, times ``√((1-q)/(1+q))`` with ``q = 12 / (6(m-1))`` (the 12 unknowns shrink the
   others' residuals and grow a prediction; the factor makes 8 poses score like 20). The pose
   with the highest score above ``outlier_ratio`` (6) is left out, named with its figures in
   :attr:`HandEyeResult.left_out_reasons`, and the rest is screened again: a second pose above
   the ratio refuses the set (``"outliers"``, both named: at most ``max_left_out`` = 1 pose is
   left out, since a second one means the set is in doubt rather than a pose). The set is also
   refused when the rest alone is too small or degenerate (the usual kinds, the reason naming
   the pose). The thresholds on the residuals then apply to the poses used; when they fail
   and the one pose over them is also the top scorer (a pose 1 mm or 0.6° off can stay under
   the ratio and still break 1 mm / 0.5°), it is left out if the rest then passes the
   thresholds with no pose above the ratio, else the set is refused. Sets of fewer than
   ``screen_min_poses`` (8) are judged whole. :attr:`HandEyeResult.suspect_pose` is the pose a
   client procedure may measure once more before accepting that it is left out.

   Why this rule: the error against a solution that did not use the pose is not pulled toward
   it (a least-squares residual is), and the others' residuals under that same solution are
   clean of it, so the ratio is stable; a MAD z-score over 12 leave-one-out errors was not
   (over 6 seeds, clean sets reached 5.6 while a 5 mm pose among 12 scored 6.4). Measured
   by ``benchmarks/calibration_screen.py`` (0.1 mm / 0.05° noise, σ per axis, one sample per
   pose, the pose sets of tests/harness/handeye_sets.py): 400 ordinary sets of 8-20 poses,
   tilts of 12° and 35°, lost no pose and none was refused; the highest score was 4.06 (10
   poses, 12° tilt), 3.71 with 12 poses or more. Among 15 poses (20 sets each, none refused) a
   pose off by 1.5 mm, or 1°, was left out in 20 of 20; 0.6° in 19, 1 mm in 12, 0.4° in 5,
   0.5 mm and 0.2° in none: those not left out stay under the residual thresholds and pull the
   solution by a fraction of their error. ``benchmarks/calibration_opencv.py``: on the UR5's
   generated poses one pose 5 mm and 2° off among 15 was named in 100 of 100 seeds, the rest
   calibrated to 0.30 mm / 0.047° (worst ``Y``), while OpenCV's Shah and Li solvers, which
   keep it, were up to 5.0 and 17.3 mm off.

Errors are values, as in :mod:`skillcell.robot.plan`: :func:`solve_handeye` returns a
:class:`HandEyeResult` or a :class:`HandEyeError` with the reason (too few poses, too little
rotation, all rotations about one axis, more poses standing out than may be left out, residuals
above the threshold, bad input).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin
from scipy.optimize import least_squares

MIN_POSES = 3


@dataclass(frozen=True)
class HandEyeOptions:
    """Solver settings and the acceptance thresholds.

    Attributes
    ----------
    min_poses : int
        Fewer poses are refused (3 is the mathematical minimum; a procedure should use ≥ 12).
    min_rotation_deg : float
        The largest rotation between two poses must exceed this (deg).
    min_axis_spread : float
        Second singular value (0..1/√2) of the unit rotation axes of the relative rotations
        (those above ``min_rotation_deg / 2``), normalized by √k: about 0 when every relative
        rotation is about one axis. Below this the set is degenerate.
    max_position_residual_mm : float
        A pose whose residual exceeds this (mm) makes the solution refused.
    max_rotation_residual_deg : float
        Likewise for the rotation residual (deg).
    translation_scale : float
        Residual translation divided by this (m) in the refinement: the tracker's position
        noise σ per axis (0.1 mm for the optical trackers the cell is built for; the sim
        tracker's default).
    rotation_scale : float
        Residual rotation divided by this (rad): the tracker's rotation noise σ per axis
        (0.05°). With both at the noise σ the refinement is the maximum-likelihood estimate.
    loss : str
        ``scipy.optimize.least_squares`` loss: ``"linear"`` (least squares), ``"soft_l1"``,
        ``"huber"``, ``"cauchy"``.
    leave_one_out : bool
        Compute the leave-one-pose-out prediction check, and with it the bad-pose screen.
    max_left_out : int
        Poses the screen may leave out (0: none, the set is judged whole as before). One by
        default: a second pose standing out means the set, not a pose, is in doubt (the marker
        moved on the flange, the robot model is off), and each pose left out weakens the check
        of the others.
    outlier_ratio : float
        A pose is left out when its error against the solution from the other poses exceeds
        this many times the others' median residual under that solution, in position or in
        rotation (see the module docstring for how 6 was chosen).
    screen_min_poses : int
        Fewer poses are not screened: their residuals have too few degrees of freedom left
        (12 unknowns) to tell a bad pose from an influential one.
    """

    min_poses: int = MIN_POSES
    min_rotation_deg: float = 10.0
    min_axis_spread: float = 0.15
    max_position_residual_mm: float = 1.0
    max_rotation_residual_deg: float = 0.5
    translation_scale: float = 1e-4
    rotation_scale: float = math.radians(0.05)
    loss: str = "linear"
    leave_one_out: bool = True
    max_left_out: int = 1
    outlier_ratio: float = 6.0
    screen_min_poses: int = 8


@dataclass(frozen=True)
class HandEyeError:
    """Why a pose set gives no calibration (a value, not an exception).

    Attributes
    ----------
    kind : str
        ``"invalid_input"``, ``"too_few_poses"``, ``"too_little_rotation"``, ``"degenerate"``,
        ``"residual"`` (above the threshold), ``"outliers"`` (more poses stand out than
        :attr:`HandEyeOptions.max_left_out`) or ``"solver"``. ``"too_few_poses"``,
        ``"too_little_rotation"`` and ``"degenerate"`` also say that a pose stood out but the
        others alone do not determine the calibration (``poses`` names it).
    reason : str
        A sentence for people.
    pose : int or None
        The offending pose (worst residual, or the first pose that stood out), where there is one.
    result : HandEyeResult or None
        For ``"residual"`` and ``"outliers"``: the solution that was refused, with its figures.
    poses : tuple of int
        Every pose that stood out from the rest (to measure again), in the order found.
    """

    kind: str
    reason: str
    pose: int | None = None
    result: HandEyeResult | None = None
    poses: tuple[int, ...] = ()


@dataclass(frozen=True, eq=False)
class HandEyeResult:
    """A solved calibration and its figures.

    Attributes
    ----------
    base_T_tracker : pinocchio.SE3
        ``Y``: the tracker frame in the robot base frame.
    flange_T_marker : pinocchio.SE3
        ``X``: the marker frame on the flange.
    position_residuals_mm : array, shape (n_poses,)
        ``|t(A_i X) - t(Y B_i)|`` per pose (mm), every pose given, those left out too (for
        them: the error against a solution that did not use them).
    rotation_residuals_deg : array, shape (n_poses,)
        Angle of ``R(A_i X)ᵀ R(Y B_i)`` per pose (deg).
    loo_position_mm, loo_rotation_deg : array, shape (n_poses,) or empty
        Leave-one-pose-out prediction error of each pose (solved without it, and without the
        poses left out).
    initial_base_T_tracker, initial_flange_T_marker : pinocchio.SE3
        The closed-form start.
    axis_spread : float
        The conditioning figure of the pose set (see :attr:`HandEyeOptions.min_axis_spread`).
    max_rotation_deg : float
        The largest rotation between two poses (deg).
    iterations : int
        Residual evaluations of the refinement.
    warnings : tuple of str
        Sentences for people (a pose left out, a check that could not run).
    left_out : tuple of int
        Poses that stood out from the rest and are not in the solution.
    left_out_reasons : tuple of str
        Why, one sentence per pose left out: its error against the solution from the others,
        against their median residual.
    outlier_scores : array, shape (n_poses,) or empty
        The screen's score of each pose in the first round (all poses): its error against the
        solution from the others divided by their median residual, the larger of position and
        rotation; a pose is left out above :attr:`HandEyeOptions.outlier_ratio`. Empty when
        the screen did not run.
    """

    base_T_tracker: pin.SE3
    flange_T_marker: pin.SE3
    position_residuals_mm: np.ndarray
    rotation_residuals_deg: np.ndarray
    loo_position_mm: np.ndarray
    loo_rotation_deg: np.ndarray
    initial_base_T_tracker: pin.SE3
    initial_flange_T_marker: pin.SE3
    axis_spread: float
    max_rotation_deg: float
    iterations: int
    warnings: tuple[str, ...] = field(default=())
    left_out: tuple[int, ...] = field(default=())
    left_out_reasons: tuple[str, ...] = field(default=())
    outlier_scores: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def n_poses(self) -> int:
        """Poses given, those left out included."""
        return int(self.position_residuals_mm.shape[0])

    @property
    def used(self) -> np.ndarray:
        """Mask of the poses in the solution, shape (n_poses,)."""
        mask = np.ones(self.n_poses, dtype=bool)
        mask[list(self.left_out)] = False
        return mask

    @property
    def suspect_pose(self) -> int | None:
        """The pose to measure again before accepting that it is left out (None: none is).

        A client procedure can drive the robot to it again, replace its measurement and
        solve once more: a pose that now agrees was a passing occlusion or reflection.
        """
        return self.left_out[0] if self.left_out else None

    @property
    def worst_pose(self) -> int:
        """The pose in the solution with the largest residual: position and rotation each in
        units of a typical optical tracker's noise (0.1 mm, 0.05°), the larger of the two."""
        scaled = np.maximum(self.position_residuals_mm / 0.1, self.rotation_residuals_deg / 0.05)
        return int(np.argmax(np.where(self.used, scaled, -np.inf)))

    def summary(self) -> dict[str, object]:
        """Plain figures for replies and reports (residual figures over the poses used)."""
        loo = self.loo_position_mm.size > 0
        used = self.used
        positions, rotations = self.position_residuals_mm[used], self.rotation_residuals_deg[used]
        return {
            "poses": self.n_poses,
            "rms_position_mm": round(float(np.sqrt(np.mean(positions**2))), 4),
            "max_position_mm": round(float(positions.max()), 4),
            "max_rotation_deg": round(float(rotations.max()), 4),
            "worst_pose": self.worst_pose,
            "loo_max_position_mm": (
                round(float(self.loo_position_mm[used].max()), 4) if loo else None
            ),
            "loo_max_rotation_deg": (
                round(float(self.loo_rotation_deg[used].max()), 4) if loo else None
            ),
            "axis_spread": round(self.axis_spread, 4),
            "pose_set_rotation_deg": round(self.max_rotation_deg, 2),
            "left_out": list(self.left_out),
            "left_out_reasons": list(self.left_out_reasons),
        }


# ------------------------------------------------------------------------------------ input


def _as_se3_list(poses: Sequence[pin.SE3] | np.ndarray, name: str) -> list[pin.SE3] | str:
    """SE3 objects or (n, 4, 4) homogeneous matrices → list of SE3, or the reason why not."""
    out = []
    for i, pose in enumerate(poses):
        matrix = pose.homogeneous if isinstance(pose, pin.SE3) else np.asarray(pose, dtype=float)
        if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
            return f"{name}[{i}] is not a finite 4×4 transform"
        rotation = matrix[:3, :3]
        if np.abs(rotation.T @ rotation - np.eye(3)).max() > 1e-6 or np.linalg.det(rotation) < 0:
            return f"{name}[{i}] has no rotation matrix (not orthonormal)"
        out.append(pin.SE3(rotation.copy(), matrix[:3, 3].copy()))
    return out


def _rotation_angle(rotation: np.ndarray) -> float:
    return float(np.linalg.norm(pin.log3(rotation)))


def pose_set_conditioning(base_T_flange: Sequence[pin.SE3]) -> tuple[float, float]:
    """How well a set of flange poses determines the calibration.

    Parameters
    ----------
    base_T_flange : sequence of pinocchio.SE3, length n

    Returns
    -------
    axis_spread : float
        Second singular value of the unit axes of the relative rotations
        ``R_iᵀ R_j`` (i < j, angle above 5°), divided by √k: 0 when all rotations share one axis,
        up to 1/√3 for axes spread evenly in 3-D.
    max_rotation_deg : float
        The largest relative rotation (deg).
    """
    axes = []
    largest = 0.0
    for i in range(len(base_T_flange)):
        for j in range(i + 1, len(base_T_flange)):
            relative = base_T_flange[i].rotation.T @ base_T_flange[j].rotation
            vector = pin.log3(relative)
            angle = float(np.linalg.norm(vector))
            largest = max(largest, angle)
            if angle > math.radians(5.0):
                axes.append(vector / angle)
    if len(axes) < 2:
        return 0.0, math.degrees(largest)
    values = np.linalg.svd(np.array(axes) / math.sqrt(len(axes)), compute_uv=False)
    return float(values[1]), math.degrees(largest)


# ------------------------------------------------------------------------------------ solving


def _project_rotation(matrix: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(matrix)
    rotation = u @ vt
    if np.linalg.det(rotation) < 0:
        rotation = u @ np.diag([1.0, 1.0, -1.0]) @ vt
    return rotation


def closed_form(
    base_T_flange: Sequence[pin.SE3], tracker_T_marker: Sequence[pin.SE3]
) -> tuple[pin.SE3, pin.SE3]:
    """Li et al. (2010) Kronecker-product rotations, then least-squares translations.

    Parameters
    ----------
    base_T_flange, tracker_T_marker : sequence of pinocchio.SE3, length n ≥ 3
        ``A_i`` and ``B_i``.

    Returns
    -------
    flange_T_marker, base_T_tracker : pinocchio.SE3
        ``X`` and ``Y``.
    """
    n = len(base_T_flange)
    eye = np.eye(3)
    rows = np.zeros((9 * n, 18))
    for i, (a, b) in enumerate(zip(base_T_flange, tracker_T_marker, strict=True)):
        # vec() stacks columns: vec(R_A R_X) = (I ⊗ R_A) vec(R_X),
        # vec(R_Y R_B) = (R_Bᵀ ⊗ I) vec(R_Y)
        rows[9 * i : 9 * i + 9, :9] = np.kron(eye, a.rotation)
        rows[9 * i : 9 * i + 9, 9:] = -np.kron(b.rotation.T, eye)
    _, _, vt = np.linalg.svd(rows, full_matrices=False)
    vector = vt[-1]
    rx = vector[:9].reshape(3, 3, order="F")
    ry = vector[9:].reshape(3, 3, order="F")
    scale = np.cbrt(np.linalg.det(rx))
    if abs(scale) < 1e-12:
        scale = np.cbrt(np.linalg.det(ry)) or 1.0
    rx, ry = _project_rotation(rx / scale), _project_rotation(ry / scale)
    lhs = np.zeros((3 * n, 6))
    rhs = np.zeros(3 * n)
    for i, (a, b) in enumerate(zip(base_T_flange, tracker_T_marker, strict=True)):
        lhs[3 * i : 3 * i + 3, :3] = a.rotation
        lhs[3 * i : 3 * i + 3, 3:] = -eye
        rhs[3 * i : 3 * i + 3] = ry @ b.translation - a.translation
    solution, *_ = np.linalg.lstsq(lhs, rhs, rcond=None)
    return pin.SE3(rx, solution[:3]), pin.SE3(ry, solution[3:])


def _residuals(
    a_list: Sequence[pin.SE3], b_list: Sequence[pin.SE3], x: pin.SE3, y: pin.SE3
) -> tuple[np.ndarray, np.ndarray]:
    """Per-pose (position m, rotation rad) distance of ``A_i X`` from ``Y B_i``."""
    positions, rotations = [], []
    for a, b in zip(a_list, b_list, strict=True):
        via_robot, via_tracker = a * x, y * b
        positions.append(np.linalg.norm(via_robot.translation - via_tracker.translation))
        rotations.append(_rotation_angle(via_robot.rotation.T @ via_tracker.rotation))
    return np.array(positions), np.array(rotations)


def refine(
    base_T_flange: Sequence[pin.SE3],
    tracker_T_marker: Sequence[pin.SE3],
    flange_T_marker: pin.SE3,
    base_T_tracker: pin.SE3,
    options: HandEyeOptions | None = None,
) -> tuple[pin.SE3, pin.SE3, int]:
    """Weighted nonlinear least squares over both frames jointly on SE(3), from a start.

    The residual of pose i is ``r_i = W log6(E_i)``, ``E_i = B_i⁻¹ Y⁻¹ A_i X``: at the truth
    ``E_i`` is the measurement's own error in the marker frame (its translation the tracker's
    position noise turned by ``R_Biᵀ``, isotropic; its rotation the rotation noise), so with
    ``W = diag(1/translation_scale ×3, 1/rotation_scale ×3)`` set to the noise σ this is the
    maximum-likelihood estimate (``log6``'s translation differs from ``E_i``'s by a factor
    within 1 ± |ω|/2 of 1, ω ≈ 1e-3 rad). The Jacobian is analytic: with ``X = X0 exp6(ξ_X)``,
    ``Y = Y0 exp6(ξ_Y)``, ``∂r_i/∂ξ_X = W Jlog6(E_i) Jexp6(ξ_X)`` and ``∂r_i/∂ξ_Y =
    -W Jlog6(E_i) Ad((Y⁻¹ A_i X)⁻¹) Jexp6(ξ_Y)``; iterated until the step, the cost and the
    gradient change by less than 1e-12 (relative).

    Parameters
    ----------
    base_T_flange, tracker_T_marker : sequence of pinocchio.SE3, length n
        ``A_i`` and ``B_i``.
    flange_T_marker, base_T_tracker : pinocchio.SE3
        The start ``X0``, ``Y0`` (the closed form).
    options : HandEyeOptions, optional
        The weights (``translation_scale``, ``rotation_scale``) and the loss.

    Returns
    -------
    flange_T_marker, base_T_tracker : pinocchio.SE3
    evaluations : int
        Residual evaluations.
    """
    options = options or HandEyeOptions()
    weights = np.array([1.0 / options.translation_scale] * 3 + [1.0 / options.rotation_scale] * 3)
    x0, y0 = flange_T_marker, base_T_tracker
    pairs = list(zip(base_T_flange, tracker_T_marker, strict=True))

    def frames(params: np.ndarray) -> tuple[pin.SE3, pin.SE3]:
        return x0 * pin.exp6(params[:6]), y0 * pin.exp6(params[6:])

    def residual(params: np.ndarray) -> np.ndarray:
        x, y = frames(params)
        tracker_T_base = y.inverse()
        out = np.empty(6 * len(pairs))
        for i, (a, b) in enumerate(pairs):
            out[6 * i : 6 * i + 6] = pin.log6(b.actInv(tracker_T_base * a * x)).vector * weights
        return out

    def jacobian(params: np.ndarray) -> np.ndarray:
        x, y = frames(params)
        tracker_T_base = y.inverse()
        jx, jy = pin.Jexp6(pin.Motion(params[:6])), pin.Jexp6(pin.Motion(params[6:]))
        out = np.empty((6 * len(pairs), 12))
        for i, (a, b) in enumerate(pairs):
            tracker_T_marker_i = tracker_T_base * a * x  # Y⁻¹ A_i X
            jlog = pin.Jlog6(b.actInv(tracker_T_marker_i))
            out[6 * i : 6 * i + 6, :6] = jlog @ jx
            out[6 * i : 6 * i + 6, 6:] = -jlog @ tracker_T_marker_i.inverse().action @ jy
        return out * np.tile(weights, len(pairs))[:, None]

    fit = least_squares(
        residual,
        np.zeros(12),
        jac=jacobian,
        loss=options.loss,
        x_scale="jac",
        method="trf",
        ftol=1e-12,
        xtol=1e-12,
        gtol=1e-12,
    )
    x, y = frames(fit.x)
    return x, y, int(fit.nfev)


#: The screen's denominators are at least this fraction of the noise scales
#: (``translation_scale``, ``rotation_scale``): on noise-free data the others' residuals are
#: rounding errors, and a ratio to them would single out a pose for nothing.
SCORE_FLOOR = 0.1


@dataclass(frozen=True, eq=False)
class _Fit:
    """One solve: the refined ``X``, ``Y``, the closed-form start, residual evaluations."""

    x: pin.SE3
    y: pin.SE3
    x0: pin.SE3
    y0: pin.SE3
    evaluations: int


def _fit(a_list: Sequence[pin.SE3], b_list: Sequence[pin.SE3], options: HandEyeOptions) -> _Fit:
    x0, y0 = closed_form(a_list, b_list)
    x, y, evaluations = refine(a_list, b_list, x0, y0, options)
    return _Fit(x, y, x0, y0, evaluations)


@dataclass(frozen=True, eq=False)
class _Screen:
    """Each pose of a set against the solution from the others (leave one out).

    Attributes
    ----------
    fits : list of _Fit, length m
        The solution without pose k.
    position, rotation : array, shape (m,)
        Error of pose k against ``fits[k]`` (m, rad): its leave-one-out prediction error.
    others_position, others_rotation : array, shape (m,)
        Median residual of the other poses under ``fits[k]`` (m, rad).
    score : array, shape (m,)
        ``position / others_position`` or ``rotation / others_rotation``, the larger (the
        denominators floored at :data:`SCORE_FLOOR` times the noise scales), times
        ``√((1-q)/(1+q))``, ``q = 12 / (6(m-1))``.
    """

    fits: list[_Fit]
    position: np.ndarray
    rotation: np.ndarray
    others_position: np.ndarray
    others_rotation: np.ndarray
    score: np.ndarray

    def sentence(self, k: int, pose: int) -> str:
        """Why pose ``pose`` (index ``k`` here) stands out, for people."""
        return (
            f"pose {pose} is {self.position[k] * 1e3:.2f} mm, "
            f"{math.degrees(self.rotation[k]):.3f}° from the solution of the other "
            f"{len(self.fits) - 1} poses, {self.score[k]:.1f}× their median residual "
            f"({self.others_position[k] * 1e3:.3f} mm, "
            f"{math.degrees(self.others_rotation[k]):.4f}°)"
        )


def _screen(
    a_list: Sequence[pin.SE3], b_list: Sequence[pin.SE3], options: HandEyeOptions
) -> _Screen:
    """Solve without each pose in turn; its error against that solution and the others'."""
    fits, rows = [], []
    for k in range(len(a_list)):
        fit = _fit(a_list[:k] + a_list[k + 1 :], b_list[:k] + b_list[k + 1 :], options)
        positions, rotations = _residuals(a_list, b_list, fit.x, fit.y)
        others = np.ones(len(a_list), dtype=bool)
        others[k] = False
        fits.append(fit)
        rows.append(
            (
                positions[k],
                rotations[k],
                np.median(positions[others]),
                np.median(rotations[others]),
            )
        )
    position, rotation, others_p, others_r = np.array(rows).T
    # In units of what noise alone gives: the 12 unknowns use up a share q of the others' 6(m-1)
    # residual coordinates, shrinking them by √(1-q) and growing a prediction by √(1+q) (the
    # mean leverage), so that small sets score like large ones.
    used_up = 12.0 / (6.0 * (len(a_list) - 1))
    dof = math.sqrt((1.0 - used_up) / (1.0 + used_up))
    score = dof * np.maximum(
        position / np.maximum(others_p, SCORE_FLOOR * options.translation_scale),
        rotation / np.maximum(others_r, SCORE_FLOOR * options.rotation_scale),
    )
    return _Screen(fits, position, rotation, others_p, others_r, score)


def _check_set(
    a_list: Sequence[pin.SE3], options: HandEyeOptions, prefix: str = ""
) -> HandEyeError | tuple[float, float]:
    """The pose set's conditioning ``(axis_spread, max_rotation_deg)``, or why it is refused
    (too few poses, too little rotation, one axis); ``prefix`` opens the reason."""
    needed = max(MIN_POSES, options.min_poses)
    if len(a_list) < needed:
        return HandEyeError(
            "too_few_poses", f"{prefix}{len(a_list)} poses, at least {needed} needed"
        )
    spread, largest = pose_set_conditioning(a_list)
    if largest < options.min_rotation_deg:
        return HandEyeError(
            "too_little_rotation",
            f"{prefix}the poses rotate by at most {largest:.2f}° between each other, at least "
            f"{options.min_rotation_deg:g}° needed",
        )
    if spread < options.min_axis_spread:
        return HandEyeError(
            "degenerate",
            f"{prefix}all relative rotations are about (nearly) one axis (axis spread "
            f"{spread:.3f} < {options.min_axis_spread:g}): the calibration is not determined; "
            "rotate the flange about at least two different axes",
        )
    return spread, largest


def solve_handeye(
    base_T_flange: Sequence[pin.SE3] | np.ndarray,
    tracker_T_marker: Sequence[pin.SE3] | np.ndarray,
    options: HandEyeOptions | None = None,
) -> HandEyeResult | HandEyeError:
    """Solve ``A_i X = Y B_i`` for ``X = flange_T_marker`` and ``Y = base_T_tracker``.

    Parameters
    ----------
    base_T_flange : sequence of pinocchio.SE3 or array, shape (n, 4, 4)
        ``A_i``, the flange pose in the base frame from forward kinematics.
    tracker_T_marker : sequence of pinocchio.SE3 or array, shape (n, 4, 4)
        ``B_i``, the marker pose measured by the tracker, in the tracker frame.
    options : HandEyeOptions, optional

    Returns
    -------
    HandEyeResult or HandEyeError
        The calibration with residuals per pose, the leave-one-out check and the pose left out
        (if one stood out), or why not (a degenerate or too small pose set, more poses standing
        out than may be left out, residuals above the thresholds, bad input).
    """
    options = options or HandEyeOptions()
    a_list = _as_se3_list(base_T_flange, "base_T_flange")
    if isinstance(a_list, str):
        return HandEyeError("invalid_input", a_list)
    b_list = _as_se3_list(tracker_T_marker, "tracker_T_marker")
    if isinstance(b_list, str):
        return HandEyeError("invalid_input", b_list)
    if len(a_list) != len(b_list):
        return HandEyeError(
            "invalid_input", f"{len(a_list)} robot poses but {len(b_list)} tracker measurements"
        )
    conditioning = _check_set(a_list, options)
    if isinstance(conditioning, HandEyeError):
        return conditioning
    try:
        return _solve_and_screen(a_list, b_list, conditioning, options)
    except (np.linalg.LinAlgError, ValueError) as error:
        return HandEyeError("solver", f"the solver failed: {error}")


def _solve_and_screen(
    a_list: list[pin.SE3],
    b_list: list[pin.SE3],
    conditioning: tuple[float, float],
    options: HandEyeOptions,
) -> HandEyeResult | HandEyeError:
    """Solve on every pose, leave out up to ``max_left_out`` poses that stand out (each time
    re-screening the rest), then apply the residual thresholds to the poses used."""
    n = len(a_list)
    kept = list(range(n))
    left_out: list[int] = []
    reasons: list[str] = []
    warnings: list[str] = []
    fit = _fit(a_list, b_list, options)
    screen, first_scores = None, np.zeros(0)
    if options.leave_one_out and n - 1 < MIN_POSES:
        warnings.append("too few poses for the leave-one-pose-out check")
    elif options.leave_one_out:
        screen = _screen(a_list, b_list, options)
        first_scores = screen.score
    screening = options.max_left_out > 0 and n >= max(options.screen_min_poses, MIN_POSES + 2)

    def result() -> HandEyeResult:
        return _result(
            a_list, b_list, fit, kept, screen, conditioning, warnings, reasons, first_scores
        )

    while screening and screen is not None:
        top = int(np.argmax(screen.score))
        if screen.score[top] <= options.outlier_ratio:
            break
        pose, sentence = kept[top], screen.sentence(top, kept[top])
        if len(left_out) == options.max_left_out:
            return HandEyeError(
                "outliers",
                f"{sentence}, after pose(s) {', '.join(map(str, left_out))} were left out: at "
                f"most {options.max_left_out} may be; the poses do not agree (a marker moved "
                "on the flange, the robot model is off) or several were measured badly; "
                "measure them again",
                pose=left_out[0],
                result=result(),
                poses=(*left_out, pose),
            )
        remainder = kept[:top] + kept[top + 1 :]
        checked = _check_set([a_list[i] for i in remainder], options, f"{sentence}; without it: ")
        if isinstance(checked, HandEyeError):
            return replace(checked, pose=pose, poses=(*left_out, pose))
        left_out.append(pose)
        reasons.append(sentence)
        warnings.append(f"left out: {sentence}")
        kept, fit, conditioning = remainder, screen.fits[top], checked
        screen = _screen([a_list[i] for i in kept], [b_list[i] for i in kept], options)
    solved = result()
    if screening and screen is not None and len(left_out) < options.max_left_out:
        rescued = _without_the_worst(a_list, b_list, solved, kept, screen, options)
        if rescued is not None:
            return rescued
    if _over_thresholds(solved, options):
        used = solved.used
        positions = solved.position_residuals_mm[used]
        rotations = solved.rotation_residuals_deg[used]
        worst = solved.worst_pose
        p_mm, r_deg = solved.position_residuals_mm[worst], solved.rotation_residuals_deg[worst]
        dropped = f"; pose(s) {', '.join(map(str, left_out))} left out" if left_out else ""
        return HandEyeError(
            "residual",
            f"residuals above the threshold ({options.max_position_residual_mm:g} mm, "
            f"{options.max_rotation_residual_deg:g}°): worst pose {worst} at {p_mm:.3f} mm, "
            f"{r_deg:.3f}° (largest {positions.max():.3f} mm, {rotations.max():.3f}°{dropped}); "
            "a marker slipped, a pose was measured while moving, or the robot model is off",
            pose=worst,
            result=solved,
            poses=tuple(left_out),
        )
    return solved


def _over_thresholds(result: HandEyeResult, options: HandEyeOptions) -> bool:
    """Whether a pose used exceeds ``max_position_residual_mm`` or ``..._rotation_...``."""
    used = result.used
    return bool(
        result.position_residuals_mm[used].max() > options.max_position_residual_mm
        or result.rotation_residuals_deg[used].max() > options.max_rotation_residual_deg
    )


def _without_the_worst(
    a_list: list[pin.SE3],
    b_list: list[pin.SE3],
    solved: HandEyeResult,
    kept: list[int],
    screen: _Screen,
    options: HandEyeOptions,
) -> HandEyeResult | None:
    """A set over the residual thresholds whose one pose over them is also the one that
    disagrees most (its score below the ratio: a pose 1 mm or 0.6° off among 15 may score
    below 6): solved
    without it, if the rest then passes the thresholds, is well conditioned, and has no pose
    standing out. None otherwise (the set is refused as it is)."""
    top = int(np.argmax(screen.score))
    pose = kept[top]
    if not _over_thresholds(solved, options) or pose != solved.worst_pose:
        return None
    remainder = kept[:top] + kept[top + 1 :]
    conditioning = _check_set([a_list[i] for i in remainder], options)
    if isinstance(conditioning, HandEyeError):
        return None
    rest = _screen([a_list[i] for i in remainder], [b_list[i] for i in remainder], options)
    sentence = (
        f"{screen.sentence(top, pose)}; with it the poses exceed the residual thresholds, "
        "without it they do not"
    )
    trial = _result(
        a_list,
        b_list,
        screen.fits[top],
        remainder,
        rest,
        conditioning,
        [*solved.warnings, f"left out: {sentence}"],
        [*solved.left_out_reasons, sentence],
        solved.outlier_scores,
    )
    if _over_thresholds(trial, options) or rest.score.max() > options.outlier_ratio:
        return None
    return trial


def _result(
    a_list: list[pin.SE3],
    b_list: list[pin.SE3],
    fit: _Fit,
    kept: list[int],
    screen: _Screen | None,
    conditioning: tuple[float, float],
    warnings: list[str],
    reasons: list[str],
    first_scores: np.ndarray,
) -> HandEyeResult:
    """The result over every pose given: residuals under ``fit``; leave-one-out errors from
    ``screen`` (over ``kept``) and, for a pose left out, its error against ``fit``."""
    positions, rotations = _residuals(a_list, b_list, fit.x, fit.y)
    loo_p, loo_r = np.zeros(0), np.zeros(0)
    if screen is not None:
        loo_p, loo_r = positions.copy(), rotations.copy()
        loo_p[kept], loo_r[kept] = screen.position, screen.rotation
    kept_set = set(kept)
    return HandEyeResult(
        base_T_tracker=fit.y,
        flange_T_marker=fit.x,
        position_residuals_mm=positions * 1e3,
        rotation_residuals_deg=np.degrees(rotations),
        loo_position_mm=loo_p * 1e3,
        loo_rotation_deg=np.degrees(loo_r),
        initial_base_T_tracker=fit.y0,
        initial_flange_T_marker=fit.x0,
        axis_spread=conditioning[0],
        max_rotation_deg=conditioning[1],
        iterations=fit.evaluations,
        warnings=tuple(warnings),
        left_out=tuple(i for i in range(len(a_list)) if i not in kept_set),
        left_out_reasons=tuple(reasons),
        outlier_scores=first_scores,
    )


def se3_distance(a: pin.SE3, b: pin.SE3) -> tuple[float, float]:
    """(translation distance m, rotation angle rad) between two poses."""
    return (
        float(np.linalg.norm(a.translation - b.translation)),
        _rotation_angle(a.rotation.T @ b.rotation),
    )
