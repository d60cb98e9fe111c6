"""Closed-loop inverse kinematics on the TCP frame (Levenberg–Marquardt, local frame, log6).

The solver keeps its own Pinocchio data and preallocated buffers, so one :class:`IKSolver` serves
one thread. Joint limits are respected by projecting every iterate into the limits (shrunk by the
position margin). ``mode="5d"`` ignores the rotation about the tool (TCP z) axis: position plus
the direction of the tool axis, which is all painting and peening ask for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numba
import numpy as np
import pinocchio as pin

from skillcell.robot.limits import JointLimits
from skillcell.robot.model import RobotModel

Mode = Literal["6d", "5d"]


@dataclass(frozen=True)
class IKOptions:
    """Solver settings.

    Attributes
    ----------
    position_tolerance : float
        Converged when the TCP position error is below this (m).
    orientation_tolerance : float
        ... and the orientation error (rad) below this.
    accept_position, accept_orientation : float
        When the iterations run out, the result still counts as a solution within these errors
        (m, rad): near singular poses convergence is linear, not quadratic.
    max_iterations : int
        Per attempt.
    damping : float
        Floor of the Levenberg–Marquardt damping.
    damping_gain : float
        The damping grows with ``damping_gain`` times the squared error (Sugihara's rule), so far
        targets take short safe steps and near ones converge quadratically.
    max_step : float
        Largest joint change per iteration (rad), a trust region.
    restarts : int
        Extra random starts tried by :meth:`IKSolver.solve_cold` after a failed attempt.
    """

    position_tolerance: float = 1e-6
    orientation_tolerance: float = 1e-5
    accept_position: float = 1e-5
    accept_orientation: float = 1e-4
    max_iterations: int = 20
    damping: float = 1e-6
    damping_gain: float = 0.003
    max_step: float = 1.0
    restarts: int = 50


@dataclass(frozen=True, eq=False)
class IKResult:
    """Outcome of one solve (a value, never an exception).

    Attributes
    ----------
    q : array, shape (n_joints,)
        The last iterate (the solution when ``success``).
    success : bool
    position_error : float
        TCP position error at ``q`` (m).
    orientation_error : float
        Orientation error at ``q`` (rad; tool-axis angle in 5-D mode).
    iterations : int
        Iterations used, over all attempts.
    reason : str
        Empty on success, else why it failed.
    """

    q: np.ndarray
    success: bool
    position_error: float
    orientation_error: float
    iterations: int
    reason: str = ""


class IKSolver:
    """Levenberg–Marquardt IK for a robot's TCP frame.

    Parameters
    ----------
    robot : RobotModel
    limits : JointLimits, optional
        Position limits and margin to respect (default: the model's, margin 0.02 rad).
    options : IKOptions, optional
    mode : {"6d", "5d"}
        Default task: full pose, or position + tool axis.
    """

    def __init__(
        self,
        robot: RobotModel,
        limits: JointLimits | None = None,
        options: IKOptions | None = None,
        mode: Mode = "6d",
    ) -> None:
        self.robot = robot
        self.limits = limits if limits is not None else JointLimits.for_robot(robot)
        self.options = options if options is not None else IKOptions()
        self.mode: Mode = mode
        self._model = robot.model
        self._data = robot.new_data()
        self._frame = robot.tcp_frame_id
        self._lower = np.array(self.limits.safe_lower)
        self._upper = np.array(self.limits.safe_upper)
        self._errors = np.zeros(2)  # (position, orientation) error of the last iterate

    # --- single pose -----------------------------------------------------------------------

    def solve(self, target: pin.SE3, q0: np.ndarray, mode: Mode | None = None) -> IKResult:
        """Solve from ``q0`` (warm start); one attempt, no restarts."""
        return self._attempt(
            target,
            np.minimum(np.maximum(np.asarray(q0, dtype=float), self._lower), self._upper),
            mode or self.mode,
            0,
        )

    def solve_cold(
        self,
        target: pin.SE3,
        q0: np.ndarray | None = None,
        rng: np.random.Generator | None = None,
        mode: Mode | None = None,
    ) -> IKResult:
        """Solve from ``q0`` (or a random start), then from random starts until one converges."""
        rng = rng if rng is not None else np.random.default_rng()
        mode = mode or self.mode
        start = self._random() if q0 is None else np.clip(q0, self._lower, self._upper)
        result = self._attempt(target, start, mode, 0)
        used = result.iterations
        best = result
        for _ in range(self.options.restarts):
            if result.success:
                break
            result = self._attempt(target, rng.uniform(self._lower, self._upper), mode, used)
            used = result.iterations
            if result.position_error < best.position_error:
                best = result
        if result.success:
            return result
        return IKResult(
            best.q,
            False,
            best.position_error,
            best.orientation_error,
            used,
            f"no solution after {self.options.restarts + 1} starts: "
            f"{best.position_error * 1e3:.3f} mm, "
            f"{math.degrees(best.orientation_error):.3f}° left",
        )

    def _random(self) -> np.ndarray:
        return np.random.default_rng().uniform(self._lower, self._upper)

    # --- the iteration ----------------------------------------------------------------------

    def _attempt(self, target: pin.SE3, q: np.ndarray, mode: Mode, used: int) -> IKResult:
        model, data, frame = self._model, self._data, self._frame
        opts = self.options
        five = mode == "5d"
        errors = self._errors
        q = q.copy()
        # The groups go to the compiled step as exact tuples: numba types those in C, but a
        # NamedTuple in Python on every call, which took a warm iteration from 9 to 17 µs CPU.
        target_placement = tuple(
            _Placement(
                np.ascontiguousarray(target.rotation), np.ascontiguousarray(target.translation)
            )
        )
        joints = tuple(_Joints(q, self._lower, self._upper))
        settings = tuple(
            _StepSettings(
                five,
                opts.damping,
                opts.damping_gain,
                opts.max_step,
                opts.position_tolerance,
                opts.orientation_tolerance,
            )
        )
        for iteration in range(1, opts.max_iterations + 1):
            pin.computeJointJacobians(model, data, q)  # also the forward kinematics
            current = pin.updateFramePlacement(model, data, frame)
            jac = pin.getFrameJacobian(model, data, frame, pin.LOCAL)
            converged = _lm_step(
                (current.rotation, current.translation),  # a _Placement's fields
                target_placement,
                jac,
                joints,
                settings,
                errors,
            )
            if converged:
                return IKResult(q, True, float(errors[0]), float(errors[1]), used + iteration - 1)
        err_p, err_r = self.pose_error(q, target, mode)
        success = err_p < opts.accept_position and err_r < opts.accept_orientation
        return IKResult(
            q,
            success,
            err_p,
            err_r,
            used + opts.max_iterations,
            "" if success else "did not converge (limits or out of reach)",
        )

    def pose_error(
        self, q: np.ndarray, target: pin.SE3, mode: Mode | None = None
    ) -> tuple[float, float]:
        """(position error m, orientation error rad) of configuration ``q`` for ``target``."""
        current = self.robot.tcp_pose(q, self._data)
        return (
            float(np.linalg.norm(target.translation - current.translation)),
            tcp_orientation_error(current, target, mode or self.mode),
        )


# The argument groups of _lm_step, by field; it takes each as a plain tuple in this order.


class _Placement(NamedTuple):
    """A frame placement (pin.SE3's two parts)."""

    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)


class _Joints(NamedTuple):
    """The iterate, changed in place by the step, and the limits it is projected into."""

    q: np.ndarray  # (n_joints,)
    lower: np.ndarray  # (n_joints,)
    upper: np.ndarray  # (n_joints,)


class _StepSettings(NamedTuple):
    """One attempt's task and :class:`IKOptions` numbers."""

    five: bool  # 5-D task: no twist about the tool axis
    damping_floor: float
    damping_gain: float
    max_step: float  # rad
    tol_p: float  # m
    tol_r: float  # rad


@numba.njit(cache=True, fastmath=False)
def _lm_step(
    current: tuple[np.ndarray, np.ndarray],
    target: tuple[np.ndarray, np.ndarray],
    jac: np.ndarray,
    joints: tuple[np.ndarray, np.ndarray, np.ndarray],
    settings: tuple[bool, float, float, float, float, float],
    errors: np.ndarray,
) -> bool:
    """One damped least-squares step in the TCP frame, in place on ``joints.q``; True if converged.

    Error: position ``R^T (p_t - p)`` and the rotation vector of ``R^T R_t`` (6-D), or of the
    swing taking the TCP z axis onto the target's (5-D, no twist about the tool axis). The
    position rows of the Jacobian carry the term from the frame's own rotation, so the model of
    the error is exact to first order. Small fixed-size linear algebra: numba, no allocations
    in NumPy's per-call machinery (``np.linalg.solve`` on 6×6 costs ~20 µs from Python). The
    arguments come in groups, each a tuple of the fields of :class:`_Placement` (``current``
    TCP frame, ``target``), :class:`_Joints` or :class:`_StepSettings`; ``errors`` (2,)
    receives the position (m) and orientation (rad) error before the step.

    Longer than the ~80 lines we hold functions to, on purpose: it is one compiled kernel, a
    single pass (error, Jacobian in the TCP frame, damped 6×6 solve, clamp to the limits) whose
    fixed-size arithmetic is written out so numba keeps every array on the stack.
    """
    rotation, position = current
    target_rotation, target_position = target
    q, lower, upper = joints
    five, damping_floor, damping_gain, max_step, tol_p, tol_r = settings
    n = q.shape[0]
    dp = target_position - position
    e = np.zeros(6)
    for i in range(3):
        e[i] = rotation[0, i] * dp[0] + rotation[1, i] * dp[1] + rotation[2, i] * dp[2]
    err_p = math.sqrt(dp[0] ** 2 + dp[1] ** 2 + dp[2] ** 2)
    # Relative rotation Rr = R^T R_t.
    rr = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            rr[i, j] = (
                rotation[0, i] * target_rotation[0, j]
                + rotation[1, i] * target_rotation[1, j]
                + rotation[2, i] * target_rotation[2, j]
            )
    if five:
        ax, ay, az = rr[0, 2], rr[1, 2], rr[2, 2]  # target tool axis in the TCP frame
        sin = math.hypot(ax, ay)
        angle = math.atan2(sin, az)
        scale = angle / sin if sin > 1e-12 else 1.0
        e[3] = -ay * scale
        e[4] = ax * scale
        e[5] = 0.0
        err_r = abs(angle)
        m = 5
    else:
        cos = min(1.0, max(-1.0, 0.5 * (rr[0, 0] + rr[1, 1] + rr[2, 2] - 1.0)))
        angle = math.acos(cos)
        wx, wy, wz = rr[2, 1] - rr[1, 2], rr[0, 2] - rr[2, 0], rr[1, 0] - rr[0, 1]
        sin = math.sin(angle)
        if sin > 1e-6:
            scale = angle / (2.0 * sin)
        elif cos > 0.0:
            scale = 0.5  # small angle: log ≈ vee(Rr - Rr^T) / 2
        else:
            # Near π: axis from the diagonal; any sign works for a descent direction.
            scale = 0.0
            d0 = math.sqrt(max(0.0, 0.5 * (rr[0, 0] + 1.0)))
            d1 = math.sqrt(max(0.0, 0.5 * (rr[1, 1] + 1.0)))
            d2 = math.sqrt(max(0.0, 0.5 * (rr[2, 2] + 1.0)))
            wx, wy, wz = d0 * angle, d1 * angle, d2 * angle
            scale = 1.0
        e[3], e[4], e[5] = wx * scale, wy * scale, wz * scale
        err_r = angle
        m = 6
    errors[0] = err_p
    errors[1] = err_r
    if err_p < tol_p and err_r < tol_r:
        return True
    # Jacobian of the error model: linear rows J_v - [e_p]x J_w, angular rows J_w.
    a = np.zeros((6, n))
    for k in range(n):
        wx, wy, wz = jac[3, k], jac[4, k], jac[5, k]
        a[0, k] = jac[0, k] - (e[1] * wz - e[2] * wy)
        a[1, k] = jac[1, k] - (e[2] * wx - e[0] * wz)
        a[2, k] = jac[2, k] - (e[0] * wy - e[1] * wx)
        a[3, k] = wx
        a[4, k] = wy
        a[5, k] = wz
    damping = 0.0
    for i in range(m):
        damping += e[i] * e[i]
    damping = damping_floor + damping_gain * damping
    # Normal matrix A A^T + λI (m×m, SPD) and its Cholesky factor.
    g = np.zeros((6, 6))
    for i in range(m):
        for j in range(i + 1):
            acc = 0.0
            for k in range(n):
                acc += a[i, k] * a[j, k]
            g[i, j] = acc
        g[i, i] += damping
    for j in range(m):
        acc = g[j, j]
        for k in range(j):
            acc -= g[j, k] * g[j, k]
        g[j, j] = math.sqrt(acc)
        for i in range(j + 1, m):
            acc = g[i, j]
            for k in range(j):
                acc -= g[i, k] * g[j, k]
            g[i, j] = acc / g[j, j]
    y = np.zeros(6)
    for i in range(m):
        acc = e[i]
        for k in range(i):
            acc -= g[i, k] * y[k]
        y[i] = acc / g[i, i]
    for i in range(m - 1, -1, -1):
        acc = y[i]
        for k in range(i + 1, m):
            acc -= g[k, i] * y[k]
        y[i] = acc / g[i, i]
    largest = 0.0
    step = np.zeros(n)
    for k in range(n):
        acc = 0.0
        for i in range(m):
            acc += a[i, k] * y[i]
        step[k] = acc
        largest = max(largest, abs(acc))
    shrink = max_step / largest if largest > max_step else 1.0
    for k in range(n):
        value = q[k] + step[k] * shrink
        q[k] = min(upper[k], max(lower[k], value))
    return False


def tcp_orientation_error(current: pin.SE3, target: pin.SE3, mode: Mode) -> float:
    """Angle (rad) between orientations, or between tool axes in 5-D mode."""
    if mode == "5d":
        cos = float(np.clip(current.rotation[:, 2] @ target.rotation[:, 2], -1.0, 1.0))
        return math.acos(cos)
    return float(np.linalg.norm(pin.log3(current.rotation.T @ target.rotation)))
