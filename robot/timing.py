"""Time parametrization of a joint path: as demonstrated where feasible, slower where not.

The demonstrated timing is kept wherever the robot can follow it with ``planning_fraction`` of
its velocity, acceleration and jerk limits; elsewhere the path speed ``ṡ`` (path time per real
time) drops below 1, smoothly, and the slowdown is reported (where, by how much, which limit).
The path starts and ends at rest. The result is a C⁴ quintic spline of the joints over time,
sampled at the control rate for the streaming generator — a smooth, feasible reference ruckig
tracks almost exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline
from scipy.ndimage import minimum_filter1d, uniform_filter1d

from skillcell.robot.limits import JointLimits


@dataclass(frozen=True)
class Slowdown:
    """A stretch of the path run slower than demonstrated.

    Attributes
    ----------
    start, end : float
        Path time (s, on the demonstrated time line at the requested speed scale).
    min_ratio : float
        Smallest path speed the limits allow there (1 = as demonstrated at the requested speed
        scale, 0.5 = half that); the executed speed is at most this.
    limit : str
        What forced it, e.g. ``"acceleration of shoulder_lift_joint"``.
    """

    start: float
    end: float
    min_ratio: float
    limit: str


@dataclass(frozen=True, eq=False)
class TimedReference:
    """A time-parametrized joint reference.

    Attributes
    ----------
    spline : scipy.interpolate.BSpline
        Joints over time, ``spline(t, nu)`` for the ``nu``-th derivative, t in [0, duration].
    path_time : scipy.interpolate.BSpline
        Path time (demonstrated time line, scaled) as a function of real time.
    waypoint_times : array, shape (n_waypoints,)
        Real time at which each waypoint is reached.
    duration : float
        Real duration (s).
    nominal_duration : float
        Duration as demonstrated, at the requested speed scale (s).
    slowdowns : tuple of Slowdown
    peak_fraction : dict of str to float
        Largest |derivative| / limit over the reference for "velocity", "acceleration", "jerk".
    """

    spline: BSpline
    path_time: BSpline
    waypoint_times: np.ndarray
    duration: float
    nominal_duration: float
    slowdowns: tuple[Slowdown, ...]
    peak_fraction: dict[str, float]

    def sample(self, rate_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(t, q, qd, qdd) at ``rate_hz``, the last sample exactly at the end (at rest)."""
        n = max(2, math.ceil(self.duration * rate_hz) + 1)
        t = np.minimum(np.arange(n) / rate_hz, self.duration)
        return t, self.spline(t), self.spline(t, 1), self.spline(t, 2)


class TimingError(ValueError):
    """The path cannot be time-parametrized (too few waypoints, degenerate times)."""


# Share of the acceleration and jerk budgets left to the speed profile's own changes.
_ACC_SHARE_PATH = 0.7
_JERK_SHARE_PATH = 0.5
_SMOOTHING_S = 0.3  # width (path seconds) of the speed-profile smoothing
_MAX_ITERATIONS = 12
_MAX_PATH_ACCELERATION = 20.0  # 1/s: from rest to demonstrated speed in no less than 50 ms


def time_parametrize(
    q: np.ndarray,
    times: np.ndarray,
    limits: JointLimits,
    speed_scale: float = 1.0,
    joint_names: tuple[str, ...] | None = None,
) -> TimedReference:
    """Time-parametrize a joint path.

    Parameters
    ----------
    q : array, shape (n_waypoints, n_joints)
        The joint path (one configuration per demonstrated sample).
    times : array, shape (n_waypoints,)
        Demonstrated times of the waypoints (s), strictly increasing.
    limits : JointLimits
        The reference uses ``limits.planning_fraction`` of velocity, acceleration and jerk.
    speed_scale : float
        1 = as demonstrated; 0.5 = everything twice as slow (before any further slowdown).
    joint_names : tuple of str, optional
        For the slowdown reasons.
    """
    q = np.asarray(q, dtype=float)
    times = np.asarray(times, dtype=float)
    if q.ndim != 2 or q.shape[0] != times.shape[0] or q.shape[0] < 6:
        raise TimingError(f"need at least 6 waypoints with matching times, got {q.shape}")
    if not np.all(np.diff(times) > 0):
        raise TimingError("waypoint times must be strictly increasing")
    if not speed_scale > 0:
        raise TimingError(f"speed_scale must be positive, got {speed_scale}")
    names = joint_names or tuple(f"joint {j}" for j in range(q.shape[1]))
    s = (times - times[0]) / speed_scale  # path time at the requested speed
    path = make_interp_spline(s, q, k=5)
    d1, d2, d3 = path(s, 1), path(s, 2), path(s, 3)
    frac = limits.planning_fraction
    v_max = frac * limits.velocity
    a_max = frac * limits.acceleration
    j_max = frac * limits.jerk
    tiny = 1e-12
    # Speed ratios each limit allows on its own (per waypoint, per joint).
    ratio_v = v_max / np.maximum(np.abs(d1), tiny)
    ratio_a = np.sqrt(_ACC_SHARE_PATH * a_max / np.maximum(np.abs(d2), tiny))
    ratio_j = np.cbrt(_JERK_SHARE_PATH * j_max / np.maximum(np.abs(d3), tiny))
    stacked = np.stack([ratio_v, ratio_a, ratio_j])  # (3, n, joints)
    allowed = np.minimum(1.0, stacked.min(axis=(0, 2)))
    which = np.unravel_index(
        np.argmin(stacked.transpose(1, 0, 2).reshape(len(s), -1), axis=1), (3, q.shape[1])
    )
    step = float(np.median(np.diff(s)))
    window = max(3, round(_SMOOTHING_S / step) | 1)
    # The speed profile's own changes cost acceleration Q' s̈: bound s̈ by the share of the budget
    # left by the path's curvature term; where the demonstration itself is slow (Q' ≈ 0, at its
    # start and end) the speed may change quickly.
    accel_s = np.min((1.0 - _ACC_SHARE_PATH) * a_max / np.maximum(np.abs(d1), tiny), axis=1)
    accel_s = np.minimum(accel_s, _MAX_PATH_ACCELERATION)
    correction = np.ones_like(allowed)
    for _ in range(_MAX_ITERATIONS):
        speed = _speed_profile(allowed * correction, s, window, accel_s)
        t_way = _real_times(s, speed)
        spline = make_interp_spline(
            t_way, q, k=5, bc_type=([(1, np.zeros(q.shape[1])), (2, np.zeros(q.shape[1]))],) * 2
        )
        peaks, excess = _check(spline, t_way, v_max, a_max, j_max)
        if excess.max() <= 1.0:
            break
        # Slow down around the waypoints whose neighbourhood exceeds a limit.
        correction = correction * np.minimum(1.0, 0.97 / np.sqrt(excess))
        correction = minimum_filter1d(correction, window, mode="nearest")
    duration = float(t_way[-1])
    path_time = make_interp_spline(t_way, s, k=5, bc_type=([(1, 0.0), (2, 0.0)],) * 2)
    slowdowns = _slowdowns(s, speed, allowed * correction, which, names)
    peak = {
        "velocity": float(np.max(peaks[0] / limits.velocity)),
        "acceleration": float(np.max(peaks[1] / limits.acceleration)),
        "jerk": float(np.max(peaks[2] / limits.jerk)),
    }
    return TimedReference(spline, path_time, t_way, duration, float(s[-1]), slowdowns, peak)


def _speed_profile(
    allowed: np.ndarray, s: np.ndarray, window: int, accel_s: np.ndarray
) -> np.ndarray:
    """Smooth path speed ṡ(s) ≤ allowed, from rest to rest, |s̈| ≤ accel_s (per waypoint)."""
    # Erode then average: the result stays below ``allowed`` and changes gradually.
    speed = uniform_filter1d(
        minimum_filter1d(allowed, window, mode="nearest"), window, mode="nearest"
    )
    speed = np.minimum(speed, allowed)
    # Forward/backward passes on u = ṡ²: du/ds = 2 s̈; start and end at rest.
    u = speed**2
    u[0] = u[-1] = 0.0
    ds = np.diff(s)
    for i in range(1, len(u)):
        u[i] = min(u[i], u[i - 1] + 2.0 * accel_s[i - 1] * ds[i - 1])
    for i in range(len(u) - 2, -1, -1):
        u[i] = min(u[i], u[i + 1] + 2.0 * accel_s[i + 1] * ds[i])
    speed = np.sqrt(u)
    # A short second smoothing rounds the kinks the passes leave (acceleration steps).
    short = max(3, (window // 3) | 1)
    smooth = uniform_filter1d(minimum_filter1d(speed, short, mode="nearest"), short, mode="nearest")
    smooth[0] = smooth[-1] = 0.0
    return np.maximum(smooth, 0.0)


def _real_times(s: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Real time at each waypoint for path speed ``speed`` (constant s̈ between waypoints)."""
    mean = 0.5 * (speed[1:] + speed[:-1])
    floor = 1e-3 * max(float(speed.max()), 1e-9)
    dt = np.diff(s) / np.maximum(mean, floor)
    return np.concatenate([[0.0], np.cumsum(dt)])


def _check(
    spline: BSpline, t_way: np.ndarray, v_max: np.ndarray, a_max: np.ndarray, j_max: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Peak |qd|, |qdd|, |qddd| per joint, and per waypoint the worst ratio to the limits."""
    # Check at the waypoints and the middles between them.
    mids = 0.5 * (t_way[1:] + t_way[:-1])
    t = np.sort(np.concatenate([t_way, mids]))
    ratios = []
    peaks = []
    for nu, bound in ((1, v_max), (2, a_max), (3, j_max)):
        values = np.abs(spline(t, nu))
        peaks.append(values.max(axis=0))
        ratios.append((values / bound).max(axis=1))
    worst = np.max(ratios, axis=0)
    # Map the check points back onto waypoints (a middle charges both neighbours).
    per_way = np.maximum(worst[0::2], np.concatenate([worst[1::2], [0.0]]))
    per_way[1:] = np.maximum(per_way[1:], worst[1::2])
    return np.array(peaks), per_way


def _slowdowns(
    s: np.ndarray,
    speed: np.ndarray,
    bound: np.ndarray,
    which: tuple[np.ndarray, np.ndarray],
    names: tuple[str, ...],
) -> tuple[Slowdown, ...]:
    """Stretches run below 98 % of the demonstrated speed because a limit demanded it.

    A stretch is a run of waypoints slower than 98 %; it counts when some waypoint in it has
    its own limit-derived bound below 98 % (the ramps from and to rest alone do not).
    ``min_ratio`` is the smallest speed a limit allows in it.
    """
    slow = speed < 0.98
    limited = bound < 0.98
    kinds = ("velocity", "acceleration", "jerk")
    found = []
    i = 0
    while i < len(s):
        if not slow[i]:
            i += 1
            continue
        j = i
        while j + 1 < len(s) and slow[j + 1]:
            j += 1
        inside = np.flatnonzero(limited[i : j + 1]) + i
        if inside.size:
            k = int(inside[np.argmin(bound[inside])])
            found.append(
                Slowdown(
                    float(s[i]),
                    float(s[j]),
                    float(min(bound[k], 1.0)),
                    f"{kinds[which[0][k]]} of {names[which[1][k]]}",
                )
            )
        i = j + 1
    return tuple(found)
