"""IK along a whole path: warm-started waypoint to waypoint, continuity verified, a good start.

Nothing moves before the whole path is solved and checked. A path that fails anywhere is
returned as a :class:`PathIKFailure` value naming the first failing waypoint, its pose and the
error; a good path is a :class:`JointPath`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import pinocchio as pin

from skillcell.robot.ik import IKSolver, Mode


@dataclass(frozen=True)
class PathIKOptions:
    """Settings of the path solve.

    Attributes
    ----------
    max_joint_step : float
        Largest allowed change of any joint between consecutive waypoints (rad); a bigger jump is
        a discontinuity (a branch switch of the IK), rejected.
    min_manipulability : float
        Yoshikawa manipulability below which a waypoint counts as singular (rejected).
    n_seeds : int
        Random candidate starts (besides the robot's home posture) for the first waypoint.
    n_candidates : int
        How many of the best-scored start configurations get the whole path solved; the path
        with the best score (manipulability and distance to the limits along it) wins. A start
        is scored by manipulability × tanh(limit distance / 0.3 rad) / (1 + travel / π), travel
        being the largest joint distance from ``q_start`` (or home).
    seed : int
        Seed of the random candidates (plans are deterministic).
    """

    max_joint_step: float = 0.1
    min_manipulability: float = 1e-3
    n_seeds: int = 24
    n_candidates: int = 2
    seed: int = 0


@dataclass(frozen=True, eq=False)
class JointPath:
    """A verified joint path, one configuration per waypoint.

    Attributes
    ----------
    q : array, shape (n_waypoints, n_joints)
    position_errors : array, shape (n_waypoints,)
        TCP position error per waypoint (m).
    orientation_errors : array, shape (n_waypoints,)
        Orientation error per waypoint (rad; tool-axis angle in 5-D mode).
    manipulability : array, shape (n_waypoints,)
    limit_distance : float
        Smallest distance of any joint to its position limit along the path (rad).
    max_joint_step : float
        Largest joint change between consecutive waypoints (rad).
    mode : str
    """

    q: np.ndarray
    position_errors: np.ndarray
    orientation_errors: np.ndarray
    manipulability: np.ndarray
    limit_distance: float
    max_joint_step: float
    mode: str

    @property
    def score(self) -> float:
        """Higher is better: worst manipulability times a saturating limit-distance factor."""
        return float(np.min(self.manipulability)) * math.tanh(self.limit_distance / 0.3)


@dataclass(frozen=True)
class PathIKFailure:
    """Why a path cannot be executed.

    Attributes
    ----------
    kind : str
        ``"unreachable"``, ``"discontinuity"`` or ``"singular"``.
    index : int
        First failing waypoint.
    position : tuple of float
        The TCP target position there, robot base frame (m).
    quaternion : tuple of float
        The TCP target orientation there (x, y, z, w), robot base frame.
    position_error : float
        Remaining position error of the best attempt (m).
    orientation_error : float
        Remaining orientation error (rad).
    reason : str
        A sentence for people.
    """

    kind: str
    index: int
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    position_error: float
    orientation_error: float
    reason: str


class PathIKSolver:
    """Solves the IK of a list of TCP targets.

    Parameters
    ----------
    solver : IKSolver
        Single-pose solver (its robot, limits and mode are used).
    options : PathIKOptions, optional
    """

    def __init__(self, solver: IKSolver, options: PathIKOptions | None = None) -> None:
        self.solver = solver
        self.options = options if options is not None else PathIKOptions()
        self._data = solver.robot.new_data()

    def solve(
        self,
        targets: list[pin.SE3],
        q_start: np.ndarray | None = None,
        mode: Mode | None = None,
    ) -> JointPath | PathIKFailure:
        """Solve the whole path; starts from the best of several candidate configurations.

        ``q_start`` (e.g. the robot's current configuration) is one of the candidates; ties go
        to it, so a robot already in a good posture is not sent to another branch.
        """
        mode = mode or self.solver.mode
        if not targets:
            raise ValueError("a path needs at least one target")
        candidates = self.start_candidates(targets[0], q_start, mode)
        if not candidates:
            first = self.solver.solve_cold(
                targets[0], q_start, np.random.default_rng(self.options.seed), mode
            )
            return _failure(
                "unreachable",
                0,
                targets[0],
                first.position_error,
                first.orientation_error,
                f"waypoint 0 is out of reach: {first.reason}",
            )
        reference = q_start if q_start is not None else self.solver.robot.home
        best: JointPath | None = None
        best_score = -math.inf
        first_failure: PathIKFailure | None = None
        for q0 in candidates[: self.options.n_candidates]:
            result = self.solve_from(targets, q0, mode)
            if isinstance(result, PathIKFailure):
                if first_failure is None or result.index > first_failure.index:
                    first_failure = result  # the furthest-reaching attempt explains best
                continue
            travel = float(np.max(np.abs(result.q[0] - reference)))
            score = result.score / (1.0 + travel / math.pi)
            if score > best_score:
                best, best_score = result, score
        if best is not None:
            return best
        assert first_failure is not None
        return first_failure

    def solve_from(
        self, targets: list[pin.SE3], q0: np.ndarray, mode: Mode | None = None
    ) -> JointPath | PathIKFailure:
        """Warm-started solve from configuration ``q0`` (a solution of the first target)."""
        mode = mode or self.solver.mode
        solver, opts = self.solver, self.options
        n = len(targets)
        qs = np.empty((n, solver.robot.n_joints))
        pos_err = np.empty(n)
        rot_err = np.empty(n)
        q = np.asarray(q0, dtype=float)
        for i, target in enumerate(targets):
            result = solver.solve(target, q, mode)
            if not result.success:
                return _failure(
                    "unreachable",
                    i,
                    target,
                    result.position_error,
                    result.orientation_error,
                    f"waypoint {i} is out of reach from the previous one: "
                    f"{result.position_error * 1e3:.2f} mm, "
                    f"{math.degrees(result.orientation_error):.2f}° left",
                )
            if i > 0:
                jump = float(np.max(np.abs(result.q - q)))
                if jump > opts.max_joint_step:
                    joint = int(np.argmax(np.abs(result.q - q)))
                    return _failure(
                        "discontinuity",
                        i,
                        target,
                        result.position_error,
                        result.orientation_error,
                        f"waypoint {i}: joint {solver.robot.joint_names[joint]} jumps "
                        f"{jump:.3f} rad (bound {opts.max_joint_step} rad): a configuration flip",
                    )
            q = result.q
            qs[i] = q
            pos_err[i] = result.position_error
            rot_err[i] = result.orientation_error
        manip = self.manipulability(qs)
        singular = np.flatnonzero(manip < opts.min_manipulability)
        if singular.size:
            i = int(singular[0])
            return _failure(
                "singular",
                i,
                targets[i],
                pos_err[i],
                rot_err[i],
                f"waypoint {i} passes a singularity (manipulability {manip[i]:.2e} < "
                f"{opts.min_manipulability:.0e})",
            )
        lower, upper = solver.limits.lower, solver.limits.upper
        limit_distance = float(np.min(np.minimum(qs - lower, upper - qs)))
        steps = np.abs(np.diff(qs, axis=0))
        return JointPath(
            qs,
            pos_err,
            rot_err,
            manip,
            limit_distance,
            float(steps.max()) if steps.size else 0.0,
            mode,
        )

    def start_candidates(
        self, target: pin.SE3, q_start: np.ndarray | None, mode: Mode
    ) -> list[np.ndarray]:
        """Distinct solutions of ``target`` from several seeds, best score first."""
        robot, solver = self.solver.robot, self.solver
        rng = np.random.default_rng(self.options.seed)
        seeds = [robot.home]
        if q_start is not None:
            seeds.insert(0, np.asarray(q_start, dtype=float))
        seeds += [
            robot.random_configuration(rng, solver.limits.position_margin)
            for _ in range(self.options.n_seeds)
        ]
        reference = seeds[0]  # q_start, else home: prefer solutions close to it (short approach)
        found: list[tuple[float, int, np.ndarray]] = []
        for order, seed in enumerate(seeds):
            result = solver.solve(target, seed, mode)
            if not result.success:
                continue
            if any(np.max(np.abs(result.q - q)) < 1e-3 for _, _, q in found):
                continue
            manip = float(self.manipulability(result.q[None])[0])
            distance = float(
                np.min(np.minimum(result.q - solver.limits.lower, solver.limits.upper - result.q))
            )
            travel = float(np.max(np.abs(result.q - reference)))
            score = manip * math.tanh(distance / 0.3) / (1.0 + travel / math.pi)
            found.append((score, order, result.q))
        found.sort(key=lambda item: (-round(item[0], 6), item[1]))
        return [q for _, _, q in found]

    def manipulability(self, qs: np.ndarray) -> np.ndarray:
        """Yoshikawa manipulability sqrt(det(J Jᵀ)) of the TCP, per configuration."""
        model, data, frame = self.solver.robot.model, self._data, self.solver.robot.tcp_frame_id
        out = np.empty(len(qs))
        for i, q in enumerate(qs):
            out[i] = _yoshikawa(pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL))
        return out


@numba.njit(cache=True)
def _yoshikawa(jac: np.ndarray) -> float:
    """sqrt(det(J Jᵀ)) by Cholesky (0 when singular); np.linalg.det costs ~15 µs per call."""
    m, n = jac.shape
    g = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1):
            acc = 0.0
            for k in range(n):
                acc += jac[i, k] * jac[j, k]
            g[i, j] = acc
    det_sqrt = 1.0
    for j in range(m):
        acc = g[j, j]
        for k in range(j):
            acc -= g[j, k] * g[j, k]
        if acc <= 0.0:
            return 0.0
        diag = math.sqrt(acc)
        det_sqrt *= diag
        g[j, j] = diag
        for i in range(j + 1, m):
            acc = g[i, j]
            for k in range(j):
                acc -= g[i, k] * g[j, k]
            g[i, j] = acc / diag
    return det_sqrt


def _failure(
    kind: str, index: int, target: pin.SE3, pos_err: float, rot_err: float, reason: str
) -> PathIKFailure:
    quat = pin.Quaternion(target.rotation).coeffs()
    return PathIKFailure(
        kind,
        index,
        tuple(float(v) for v in target.translation),
        tuple(float(v) for v in quat),
        float(pos_err),
        float(rot_err),
        reason,
    )
