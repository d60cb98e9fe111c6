"""The service's entry: plan a learned trajectory into a verified, time-parametrized joint motion.

``plan_motion`` runs the whole chain before anything moves — TCP targets from the calibration,
IK of every waypoint (limits, continuity, singularities), time parametrization within the
limits, an approach from the robot's current configuration — and returns either a
:class:`MotionPlan` (with :meth:`MotionPlan.stream` for the control loop) or a :class:`PlanError`
value saying why not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from ruckig import InputParameter, Result, Ruckig, RuckigError, Trajectory

from skillcell.learning.skill import GeneralizedTrajectory
from skillcell.robot.calibration import CellCalibration
from skillcell.robot.ik import IKOptions, IKSolver, Mode
from skillcell.robot.limits import JointLimits
from skillcell.robot.model import RobotModel
from skillcell.robot.otg import JointReference, SetpointStream, TimeScaleLimits
from skillcell.robot.path_ik import JointPath, PathIKFailure, PathIKOptions, PathIKSolver
from skillcell.robot.resample import densify
from skillcell.robot.stop import StopPlanner
from skillcell.robot.timing import Slowdown, TimedReference, TimingError, time_parametrize

MAX_SPEED_SCALE = 4.0
#: IK converged to ~machine precision along a path: the time parametrization differentiates the
#: joint path three times, and solver noise of 1e-7 rad at 10 ms spacing already reads as
#: 0.1 rad/s³ of jerk (one more Levenberg–Marquardt step per waypoint costs ~10 µs).
PATH_IK_OPTIONS = IKOptions(position_tolerance=1e-10, orientation_tolerance=1e-9)


@dataclass(frozen=True)
class PlanError:
    """Why a trajectory cannot be executed (a value, not an exception).

    Attributes
    ----------
    kind : str
        ``"invalid_trajectory"``, ``"invalid_start"``, ``"invalid_request"``, ``"unreachable"``,
        ``"discontinuity"``, ``"singular"``, ``"limits"`` or ``"timing"``.
    reason : str
        A sentence for people.
    index : int or None
        First failing waypoint (IK failures).
    position : tuple of float or None
        TCP target position there, robot base frame (m).
    quaternion : tuple of float or None
        TCP target orientation there (x, y, z, w), robot base frame.
    position_error, orientation_error : float or None
        What was left of the best IK attempt (m, rad).
    """

    kind: str
    reason: str
    index: int | None = None
    position: tuple[float, float, float] | None = None
    quaternion: tuple[float, float, float, float] | None = None
    position_error: float | None = None
    orientation_error: float | None = None


@dataclass(frozen=True, eq=False)
class MotionPlan:
    """A verified motion: approach + skill, ready to stream.

    Attributes
    ----------
    robot : RobotModel
        The robot with the calibration's TCP.
    limits : JointLimits
    calibration : CellCalibration
    rate_hz : float
        Control rate the reference is sampled at.
    q_start : array, shape (n_joints,)
        Where the approach starts.
    joint_path : JointPath
        IK solution per waypoint.
    timing : TimedReference
        The time-parametrized skill.
    reference : JointReference
        ``timing`` sampled at ``rate_hz`` (what the stream tracks).
    tcp_targets : array, shape (n_waypoints, 3)
        The taught TCP positions in the base frame, one per IK waypoint (the trajectory's samples
        plus any inserted by the densification).
    waypoint_times : array, shape (n_waypoints,)
        The waypoints' times on the trajectory's (demonstrated) time line.
    approach_duration : float
        Seconds of the approach (time-optimal at ``approach_fraction`` of the limits).
    approach_fraction : float
    speed_scale : float
    warnings : tuple of str
    """

    robot: RobotModel
    limits: JointLimits
    calibration: CellCalibration
    rate_hz: float
    q_start: np.ndarray
    joint_path: JointPath
    timing: TimedReference
    reference: JointReference
    tcp_targets: np.ndarray
    waypoint_times: np.ndarray
    approach_duration: float
    approach_fraction: float
    speed_scale: float
    warnings: tuple[str, ...] = field(default=())

    @property
    def skill_duration(self) -> float:
        return self.timing.duration

    @property
    def duration(self) -> float:
        """Planned seconds: approach + skill."""
        return self.approach_duration + self.timing.duration

    @property
    def nominal_duration(self) -> float:
        """The skill's seconds as demonstrated (at the speed scale), without slowdowns."""
        return self.timing.nominal_duration

    @property
    def slowdowns(self) -> tuple[Slowdown, ...]:
        return self.timing.slowdowns

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.robot.joint_names

    def stream(
        self,
        q_current: np.ndarray | None = None,
        qd_current: np.ndarray | None = None,
        time_scale_limits: TimeScaleLimits | None = None,
    ) -> SetpointStream:
        """A fresh setpoint stream; the approach starts at ``q_current`` (default ``q_start``)."""
        q0 = self.q_start if q_current is None else np.asarray(q_current, dtype=float)
        return SetpointStream(
            self.reference,
            self.limits,
            q0,
            qd_current,
            self.approach_fraction,
            time_scale_limits,
        )

    def summary(self) -> dict[str, object]:
        """Plain figures for events and replies."""
        return {
            "robot": self.robot.name,
            "waypoints": int(self.joint_path.q.shape[0]),
            "approach_s": round(self.approach_duration, 3),
            "skill_s": round(self.timing.duration, 3),
            "nominal_s": round(self.timing.nominal_duration, 3),
            "duration_s": round(self.duration, 3),
            "speed_scale": self.speed_scale,
            "max_ik_error_mm": round(float(self.joint_path.position_errors.max()) * 1e3, 6),
            "min_manipulability": round(float(self.joint_path.manipulability.min()), 5),
            "slowdowns": [
                {
                    "start_s": d.start,
                    "end_s": d.end,
                    "min_ratio": round(d.min_ratio, 3),
                    "limit": d.limit,
                }
                for d in self.timing.slowdowns
            ],
            "peak_fraction": {k: round(v, 3) for k, v in self.timing.peak_fraction.items()},
            "warnings": list(self.warnings),
        }


def plan_motion(
    trajectory: GeneralizedTrajectory,
    robot: RobotModel | str = "ur5",
    calibration: CellCalibration | None = None,
    q_start: np.ndarray | None = None,
    speed_scale: float = 1.0,
    limits: JointLimits | None = None,
    rate_hz: float = 500.0,
    mode: Mode = "5d",
    approach_fraction: float = 0.5,
    ik_options: IKOptions | None = None,
    path_options: PathIKOptions | None = None,
    max_step: float = 0.005,
) -> MotionPlan | PlanError:
    """Plan the execution of a learned trajectory.

    Parameters
    ----------
    trajectory : GeneralizedTrajectory
        Tool poses in the tracker frame.
    robot : RobotModel or str
        A loaded robot or an example-robot-data name. Its TCP is replaced by the calibration's.
    calibration : CellCalibration, optional
        Default: :meth:`CellCalibration.default` for the robot.
    q_start : array, shape (n_joints,), optional
        The robot's current configuration (default: its home posture).
    speed_scale : float
        (0, 4]: 1 = as demonstrated, 0.5 = half speed. Slower still where the limits demand.
    limits : JointLimits, optional
        Default :meth:`JointLimits.for_robot`.
    rate_hz : float
        Control rate of the stream (e.g. 500 or 1000).
    mode : {"5d", "6d"}
        ``"5d"`` leaves the rotation about the tool axis free (painting, peening).
    approach_fraction : float
        Share of the limits the approach motion uses.
    max_step : float
        Largest Cartesian distance (m) between consecutive IK waypoints: where the taught samples
        are further apart, points are inserted along a cubic spline (see
        :mod:`skillcell.robot.resample`). IK failures name the original sample index.
    """
    if isinstance(robot, str):
        try:
            base = RobotModel.load(robot)
        except ValueError as error:
            return PlanError("invalid_request", str(error))
    else:
        base = robot
    calibration = calibration if calibration is not None else CellCalibration.default(base.name)
    arm = base.with_tcp(calibration.flange_T_tcp.to_se3())
    limits = limits if limits is not None else JointLimits.for_robot(arm)
    problem = _check_request(
        trajectory, arm, limits, q_start, speed_scale, rate_hz, mode, approach_fraction
    )
    if problem is not None:
        return problem
    q0 = arm.home.copy() if q_start is None else np.asarray(q_start, dtype=float)
    solver = IKSolver(arm, limits, ik_options or PATH_IK_OPTIONS, mode)
    dense = densify(trajectory.times, trajectory.positions, trajectory.orientations, max_step)
    targets = calibration.tcp_targets(dense.positions, dense.orientations)
    path = PathIKSolver(solver, path_options).solve(targets, q0, mode)
    if isinstance(path, PathIKFailure):
        return _path_error(path, dense.source_index)
    try:
        timing = time_parametrize(path.q, dense.times, limits, speed_scale, arm.joint_names)
    except TimingError as error:
        return PlanError("timing", str(error))
    _, q_ref, qd_ref, qdd_ref = timing.sample(rate_hz)
    reference = JointReference(q_ref, qd_ref, qdd_ref, rate_hz)
    bad = _reference_violation(reference, limits) or _stop_violation(reference, limits)
    if bad:
        return PlanError("limits", bad)
    approach = _approach(q0, q_ref[0], limits, approach_fraction, rate_hz)
    if isinstance(approach, PlanError):
        return approach
    return MotionPlan(
        arm,
        limits,
        calibration,
        float(rate_hz),
        q0,
        path,
        timing,
        reference,
        np.array([t.translation for t in targets]),
        dense.times,
        approach,
        approach_fraction,
        float(speed_scale),
        _slowdown_warnings(timing),
    )


def _path_error(failure: PathIKFailure, source_index: np.ndarray) -> PlanError:
    """An IK failure along the densified path, named by the taught sample it came from."""
    sample = int(source_index[failure.index])
    return PlanError(
        failure.kind,
        failure.reason.replace(f"waypoint {failure.index}", f"waypoint {sample}"),
        sample,
        failure.position,
        failure.quaternion,
        failure.position_error,
        failure.orientation_error,
    )


def _slowdown_warnings(timing: TimedReference) -> tuple[str, ...]:
    """One warning when stretches of the path run slower than demonstrated (limits)."""
    if not timing.slowdowns:
        return ()
    worst = min(timing.slowdowns, key=lambda d: d.min_ratio)
    return (
        f"{len(timing.slowdowns)} stretch(es) run slower than demonstrated; slowest "
        f"{worst.min_ratio:.0%} of demonstrated speed at {worst.start:.2f}–{worst.end:.2f} s "
        f"({worst.limit})",
    )


def _check_request(
    trajectory: GeneralizedTrajectory,
    robot: RobotModel,
    limits: JointLimits,
    q_start: np.ndarray | None,
    speed_scale: float,
    rate_hz: float,
    mode: str,
    approach_fraction: float,
) -> PlanError | None:
    times = np.asarray(trajectory.times, dtype=float)
    positions = np.asarray(trajectory.positions, dtype=float)
    n = times.shape[0] if times.ndim == 1 else -1
    if n < 6 or positions.shape != (n, 3):
        return PlanError(
            "invalid_trajectory",
            f"need times (n,) and positions (n, 3) with n ≥ 6, got "
            f"{times.shape} and {positions.shape}",
        )
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(positions))):
        return PlanError("invalid_trajectory", "the trajectory has non-finite values")
    if np.any(np.diff(times) <= 0):
        first = int(np.argmax(np.diff(times) <= 0)) + 1
        return PlanError(
            "invalid_trajectory", f"times must increase strictly (sample {first})", index=first
        )
    if trajectory.orientations is not None:
        quats = np.asarray(trajectory.orientations, dtype=float)
        if quats.shape != (n, 4) or not np.all(np.isfinite(quats)):
            return PlanError(
                "invalid_trajectory", f"orientations must be finite (n, 4), got {quats.shape}"
            )
        if np.any(np.linalg.norm(quats, axis=1) < 1e-6):
            return PlanError("invalid_trajectory", "an orientation is a zero quaternion")
    if limits.n_joints != robot.n_joints:
        return PlanError(
            "invalid_request", f"limits for {limits.n_joints} joints, robot has {robot.n_joints}"
        )
    if not (
        isinstance(speed_scale, int | float)
        and math.isfinite(speed_scale)
        and 0.0 < speed_scale <= MAX_SPEED_SCALE
    ):
        return PlanError(
            "invalid_request", f"speed_scale must be in (0, {MAX_SPEED_SCALE}], got {speed_scale!r}"
        )
    if not (math.isfinite(rate_hz) and 50.0 <= rate_hz <= 10000.0):
        return PlanError("invalid_request", f"rate_hz must be in [50, 10000], got {rate_hz!r}")
    if mode not in ("5d", "6d"):
        return PlanError("invalid_request", f"mode must be '5d' or '6d', got {mode!r}")
    if not 0.0 < approach_fraction <= 1.0:
        return PlanError(
            "invalid_request", f"approach_fraction must be in (0, 1], got {approach_fraction!r}"
        )
    if q_start is not None:
        q = np.asarray(q_start, dtype=float)
        if q.shape != (robot.n_joints,) or not np.all(np.isfinite(q)):
            return PlanError(
                "invalid_start",
                f"q_start must be {robot.n_joints} finite values, got shape {q.shape}",
            )
        if np.any(q < limits.lower - 1e-6) or np.any(q > limits.upper + 1e-6):
            return PlanError("invalid_start", "q_start is outside the joint position limits")
    return None


def _reference_violation(reference: JointReference, limits: JointLimits) -> str:
    """Check the sampled reference: positions inside the margin, derivatives inside limits."""
    q, qd, qdd = reference.q, reference.qd, reference.qdd
    tol = 1e-9
    if np.any(q < limits.safe_lower - tol) or np.any(q > limits.safe_upper + tol):
        k, j = np.argwhere((q < limits.safe_lower - tol) | (q > limits.safe_upper + tol))[0]
        return (
            f"the reference leaves the position limits (with margin) at t = "
            f"{k / reference.rate_hz:.3f} s, joint {j}"
        )
    for name, values, bound in (
        ("velocity", qd, limits.velocity),
        ("acceleration", qdd, limits.acceleration),
    ):
        if np.any(np.abs(values) > bound):
            k, j = np.argwhere(np.abs(values) > bound)[0]
            return (
                f"the reference exceeds the {name} limit at t = {k / reference.rate_hz:.3f} s, "
                f"joint {j}"
            )
    return ""


def _stop_violation(reference: JointReference, limits: JointLimits, every_s: float = 0.1) -> str:
    """Would a controlled stop, started anywhere along the reference, leave the position limits?

    Checked with the same ruckig velocity-to-zero stop the stream performs, every ``every_s``
    seconds of the reference (the braking distance changes slowly along a feasible reference).
    """
    n = limits.n_joints
    stop = StopPlanner(limits)
    step = max(1, round(every_s * reference.rate_hz))
    for k in range(0, reference.q.shape[0], step):
        if np.max(np.abs(reference.qd[k])) < 1e-9 and np.max(np.abs(reference.qdd[k])) < 1e-9:
            continue  # at rest: nothing to stop (ruckig leaves the extrema unset then)
        try:
            result = stop.plan(reference.q[k], reference.qd[k], reference.qdd[k])
        except RuckigError as error:
            return f"a stop at t = {k / reference.rate_hz:.3f} s cannot be planned: {error}"
        if result not in (Result.Working, Result.Finished):
            return f"a stop at t = {k / reference.rate_hz:.3f} s cannot be planned ({result.name})"
        low, high = _sampled_range(stop.trajectory)
        for j in range(n):
            if low[j] < limits.lower[j] or high[j] > limits.upper[j]:
                return (
                    f"a stop at t = {k / reference.rate_hz:.3f} s would carry joint {j} past "
                    f"its position limit"
                )
    return ""


def _sampled_range(trajectory: Trajectory, samples: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint min and max position of a ruckig trajectory, sampled in time.

    ``Trajectory.position_extrema`` of this ruckig version returns a spurious 0 for some
    velocity-interface trajectories; sampling is cheap and sure.
    """
    times = np.linspace(0.0, trajectory.duration, samples)
    positions = np.array([trajectory.at_time(float(t))[0] for t in times])
    return positions.min(axis=0), positions.max(axis=0)


def _approach(
    q0: np.ndarray, q1: np.ndarray, limits: JointLimits, fraction: float, rate_hz: float
) -> float | PlanError:
    """Duration of the time-optimal approach at rest → path start at rest, within the limits."""
    n = limits.n_joints
    if float(np.max(np.abs(q1 - q0))) < 1e-9:
        return 0.0
    otg = Ruckig(n, 1.0 / rate_hz)
    inp = InputParameter(n)
    inp.current_position, inp.current_velocity, inp.current_acceleration = (
        q0.tolist(),
        [0.0] * n,
        [0.0] * n,
    )
    inp.target_position, inp.target_velocity, inp.target_acceleration = (
        q1.tolist(),
        [0.0] * n,
        [0.0] * n,
    )
    inp.max_velocity = (limits.velocity * fraction).tolist()
    inp.max_acceleration = (limits.acceleration * fraction).tolist()
    inp.max_jerk = (limits.jerk * fraction).tolist()
    trajectory = Trajectory(n)
    try:
        result = otg.calculate(inp, trajectory)
    except RuckigError as error:
        return PlanError("limits", f"approach: ruckig rejected the input: {str(error).strip()}")
    if result not in (Result.Working, Result.Finished):
        return PlanError("limits", f"approach: ruckig failed ({result.name})")
    low, high = _sampled_range(trajectory)
    for j in range(n):
        if low[j] < limits.lower[j] or high[j] > limits.upper[j]:
            return PlanError("limits", f"the approach would leave the limits of joint {j}")
    return float(trajectory.duration)
