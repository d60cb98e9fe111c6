"""Calibration poses: N reachable flange poses inside the tracker's working volume, well
conditioned for :func:`skillcell.robot.handeye.solve_handeye`.

Each candidate is a marker position drawn uniformly in the working volume (a sphere in the tracker
frame, mapped to the base with the prior ``base_T_tracker``: the hand-typed or last calibration,
good to centimetres) and an orientation tilted from the nominal marker orientation by up to
``max_tilt_deg`` about a random horizontal axis and turned by up to ``max_twist_deg`` about the
tool axis, so that the relative rotations have axes spread in 3-D (the marker still faces roughly
the same way, as an optical tracker needs). A candidate is kept when the IK (6-D, warm started from
the previous pose, then cold) reaches it inside the joint limits with a margin and its marker
position lies at least ``min_spacing`` from every kept one. The set is checked with
:func:`skillcell.robot.handeye.pose_set_conditioning` and ordered by a nearest-neighbour tour in
joint space from the start configuration (short, predictable moves between poses).

Errors are values: :func:`generate_calibration_poses` returns :class:`CalibrationPoses` or a
:class:`PoseGenerationError` saying why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pinocchio as pin

from skillcell.robot.handeye import pose_set_conditioning
from skillcell.robot.ik import IKOptions, IKSolver
from skillcell.robot.limits import JointLimits
from skillcell.robot.model import RobotModel

#: The TCP pointing down (base -z), the painting tasks' pose: the nominal marker orientation.
DOWN = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class WorkingVolume:
    """A sphere in the tracker frame where the tracker sees the marker well.

    Attributes
    ----------
    center : tuple of float, shape (3,)
        Metres, tracker frame.
    radius : float
        Metres.
    """

    center: tuple[float, float, float] = (0.0, 0.0, 0.35)
    radius: float = 0.15

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """A point uniform in the sphere, shape (3,)."""
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        return np.asarray(self.center) + direction * self.radius * rng.uniform() ** (1 / 3)


@dataclass(frozen=True)
class PoseOptions:
    """Settings of :func:`generate_calibration_poses`.

    Attributes
    ----------
    n_poses : int
        Poses wanted (≥ 12 recommended).
    max_tilt_deg, max_twist_deg : float
        Largest tilt of the tool axis and turn about it from the nominal orientation.
    min_spacing : float
        Smallest distance (m) between two marker positions.
    min_axis_spread : float
        Conditioning the set must reach (see :func:`skillcell.robot.handeye.pose_set_conditioning`).
    joint_margin : float
        Distance (rad) kept from every joint limit.
    max_candidates : int
        Candidates drawn before giving up.
    seed : int
    """

    n_poses: int = 12
    max_tilt_deg: float = 35.0
    max_twist_deg: float = 60.0
    min_spacing: float = 0.06
    min_axis_spread: float = 0.3
    joint_margin: float = 0.15
    max_candidates: int = 600
    seed: int = 0


@dataclass(frozen=True)
class PoseGenerationError:
    """Why no pose set was found (a value, not an exception)."""

    kind: str  # "invalid_request", "unreachable", "ill_conditioned"
    reason: str


@dataclass(frozen=True, eq=False)
class CalibrationPoses:
    """A pose set to drive the robot through.

    Attributes
    ----------
    q : array, shape (n_poses, n_joints)
        Joint configurations, in driving order.
    base_T_flange : list of pinocchio.SE3, length n_poses
        Their flange poses (forward kinematics).
    base_T_marker_expected : list of pinocchio.SE3
        Where the marker should be (with the prior ``flange_T_marker``).
    axis_spread : float
    max_rotation_deg : float
    candidates : int
        Candidates drawn.
    """

    q: np.ndarray
    base_T_flange: list[pin.SE3]
    base_T_marker_expected: list[pin.SE3]
    axis_spread: float
    max_rotation_deg: float
    candidates: int


def _orientation(rng: np.random.Generator, options: PoseOptions) -> np.ndarray:
    angle = math.radians(options.max_tilt_deg) * math.sqrt(rng.uniform())
    heading = rng.uniform(0.0, 2.0 * math.pi)
    tilt = pin.exp3(np.array([math.cos(heading), math.sin(heading), 0.0]) * angle)
    twist = pin.exp3(
        np.array([0.0, 0.0, 1.0]) * math.radians(options.max_twist_deg) * rng.uniform(-1, 1)
    )
    return tilt @ DOWN @ twist


def generate_calibration_poses(
    robot: RobotModel,
    base_T_tracker: pin.SE3,
    volume: WorkingVolume | None = None,
    options: PoseOptions | None = None,
    flange_T_marker: pin.SE3 | None = None,
    limits: JointLimits | None = None,
    q_start: np.ndarray | None = None,
) -> CalibrationPoses | PoseGenerationError:
    """Generate reachable, well-conditioned calibration poses (see the module docstring).

    Parameters
    ----------
    robot : RobotModel
        Its TCP is ignored: the flange is used.
    base_T_tracker : pinocchio.SE3
        The prior tracker frame in the base (cm are good enough).
    volume : WorkingVolume, optional
    options : PoseOptions, optional
    flange_T_marker : pinocchio.SE3, optional
        Prior marker mount (default: at the flange).
    limits : JointLimits, optional
        Default :meth:`JointLimits.for_robot`.
    q_start : array, shape (n_joints,), optional
        Where the robot is (default its home): the first IK start and the tour's origin.
    """
    volume = volume or WorkingVolume()
    options = options or PoseOptions()
    if options.n_poses < 3 or volume.radius <= 0 or options.min_spacing < 0:
        return PoseGenerationError(
            "invalid_request", "need n_poses >= 3, a positive radius, min_spacing >= 0"
        )
    marker_mount = flange_T_marker if flange_T_marker is not None else pin.SE3.Identity()
    arm = robot.with_tcp(marker_mount)
    flange = robot.with_tcp(pin.SE3.Identity())
    base_limits = limits if limits is not None else JointLimits.for_robot(arm)
    safe = replace(
        base_limits, position_margin=max(options.joint_margin, base_limits.position_margin)
    )
    solver = IKSolver(arm, safe, IKOptions(restarts=8), "6d")
    rng = np.random.default_rng(options.seed)
    q_prev = arm.home.copy() if q_start is None else np.asarray(q_start, dtype=float)
    origin = q_prev.copy()
    kept_q: list[np.ndarray] = []
    kept_marker: list[pin.SE3] = []
    candidates = 0
    while len(kept_q) < options.n_poses and candidates < options.max_candidates:
        candidates += 1
        point = base_T_tracker.act(volume.sample(rng))
        target = pin.SE3(_orientation(rng, options), point)
        if any(np.linalg.norm(point - m.translation) < options.min_spacing for m in kept_marker):
            continue
        result = solver.solve(target, q_prev)
        if not result.success:
            result = solver.solve_cold(target, origin, rng)
        if not result.success:
            continue
        kept_q.append(result.q.copy())
        kept_marker.append(target)
        q_prev = result.q
    if len(kept_q) < options.n_poses:
        return PoseGenerationError(
            "unreachable",
            f"only {len(kept_q)} of {options.n_poses} poses reachable inside the joint limits "
            f"and {options.min_spacing * 1e3:.0f} mm apart after {candidates} candidates: the "
            "working volume (tracker frame) may lie outside the robot's reach, or the prior "
            "base_T_tracker is wrong",
        )
    order = _tour(origin, kept_q)
    q = np.array([kept_q[i] for i in order])
    data = flange.new_data()
    base_T_flange = [flange.tcp_pose(qi, data) for qi in q]
    spread, largest = pose_set_conditioning(base_T_flange)
    if spread < options.min_axis_spread:
        return PoseGenerationError(
            "ill_conditioned",
            f"the reachable poses rotate about too few axes (spread {spread:.3f} < "
            f"{options.min_axis_spread:g}); allow more tilt or twist",
        )
    return CalibrationPoses(
        q, base_T_flange, [kept_marker[i] for i in order], spread, largest, candidates
    )


def _tour(origin: np.ndarray, configurations: list[np.ndarray]) -> list[int]:
    """Nearest-neighbour order in joint space (largest joint change) from ``origin``."""
    left = list(range(len(configurations)))
    order = []
    current = origin
    while left:
        best = min(left, key=lambda i: float(np.max(np.abs(configurations[i] - current))))
        order.append(best)
        left.remove(best)
        current = configurations[best]
    return order
