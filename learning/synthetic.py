"""Synthetic demonstrations of the paper's two tasks, painting and shot peening.

Each task is an *intended* tool path (what a perfect demonstrator would do) plus human-like
variability per demonstration, seeded and deterministic per seed:

* overall speed (the duration is drawn inside the paper's length range),
* smooth monotone time warping (speeding up and slowing down along the path),
* smooth spatial deviations of a few millimetres and a small per-demo offset,
* a small smooth wobble of the tool orientation,
* tracker noise: 0.5 mm per axis on positions, 0.1° per axis on orientations,
* painting only: the spray trigger (on along each stroke, off at the turns) with a human's
  timing variation, and the flow level (:func:`_painting_trigger`).

Sampling is 100 Hz, times start at 0. Coordinates are metres in the tracker frame.

Where things sit (tracker frame)
--------------------------------
painting
    A flat 0.6 m × 0.4 m panel centred on the origin in the plane z = 0, its long side along x,
    its front face towards +z. The spray nozzle is held 0.20 m in front of it (z ≈ 0.20 m),
    the tool axis (tool z) pointing along -z, normal to the panel. The demonstrator first paints
    the contour (a rectangle 2 cm inside the panel edge, counter-clockwise seen from +z, starting at
    the corner (-0.28, -0.18)), then rasters the interior in five passes along x, 6 cm apart.
peening
    A convex cylinder section of radius 0.5 m whose axis is the tracker y axis (the surface apex
    at z = 0.5 m, x = 0). The nozzle is held 0.15 m off the surface (radius 0.65 m), normal to it,
    waving back and forth across the curvature (±20° about the cylinder axis, ≈ 0.45 m of arc per
    stroke, 20 strokes) while creeping along the axis from y = -0.2 m to y = +0.2 m. The wrist
    rolls a few degrees about the tool axis with the sweep, as a forearm swing does.

The tool axis is the tool frame's z axis; orientations are quaternions (x, y, z, w).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from skillcell.learning.demonstration import Demonstration
from skillcell.learning.orientation import quaternion_multiply, rotvec_to_quaternion

SAMPLE_RATE = 100.0  # Hz, the paper's tracker rate
_TOOL_DOWN = np.array([1.0, 0.0, 0.0, 0.0])  # 180° about x: the tool z axis along -z


@dataclass(frozen=True, eq=False)
class SyntheticTask:
    """Demonstrations of one task and the noise-free path they try to follow.

    Attributes
    ----------
    task : str
        ``"painting"`` or ``"peening"``.
    demos : list of Demonstration
        With orientations (x, y, z, w), 100 Hz, times from 0.
    intended : Demonstration
        The noise-free intended path at 100 Hz, with orientations.
    """

    task: str
    demos: list[Demonstration]
    intended: Demonstration


@dataclass(frozen=True)
class _TaskSpec:
    n_demos: int
    duration_range: tuple[float, float]  # seconds, chosen so n_steps falls in the paper's range
    pose: Callable[[np.ndarray, np.random.Generator | None], tuple[np.ndarray, np.ndarray]]
    deviation_mm: float  # std per axis of the smooth spatial deviation
    warp_strength: float  # amplitude of the time-warp modulation (fraction of speed)
    # The tool's process signal (on, level) over the path parameter, or None: not recorded.
    trigger: (
        Callable[[np.ndarray, np.random.Generator | None], tuple[np.ndarray, np.ndarray]] | None
    ) = None


# ---------------------------------------------------------------------------------------------
# Painting: contour then raster, at 0.2 m standoff from the panel z = 0.

_PAINT_STANDOFF = 0.20
_PAINT_CORNER_SPEED = 0.3  # fraction of the cruising speed kept through a corner
_PAINT_TURN_TIME = 0.25  # s added per segment: slowing, turning, re-aiming


def _painting_waypoints() -> np.ndarray:
    hx, hy = 0.28, 0.18  # contour, 2 cm inside the 0.6 × 0.4 panel edge
    contour = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy), (-hx, -hy)]
    raster_x, raster_y = 0.24, np.linspace(-0.12, 0.12, 5)
    raster: list[tuple[float, float]] = []
    for i, y in enumerate(raster_y):
        xs = (-raster_x, raster_x) if i % 2 == 0 else (raster_x, -raster_x)
        raster.extend([(xs[0], y), (xs[1], y)])
    return np.array(contour + raster, dtype=float)


def _segment_time_law(
    lengths: np.ndarray, durations: np.ndarray, corner_fraction: float, dt: float
) -> np.ndarray:
    """Arc length along a polyline over a fine time grid, slowing at each corner.

    Each segment blends from its start speed to its end speed (a corner speed shared with the
    neighbour; zero at the path's ends) with a raised-cosine surge in between sized so the
    segment's length is covered in its duration.
    """
    cruise = lengths / durations
    corner = np.zeros(len(lengths) + 1)
    corner[1:-1] = corner_fraction * np.minimum(cruise[:-1], cruise[1:])
    pieces = [np.zeros(1)]
    offset = 0.0
    for k, (length, duration) in enumerate(zip(lengths, durations, strict=True)):
        n = max(round(duration / dt), 2)
        tau = (np.arange(1, n + 1) - 0.5) / n
        blend = tau * tau * (3.0 - 2.0 * tau)
        va, vb = corner[k], corner[k + 1]
        surge = 2.0 * (length / duration - 0.5 * (va + vb))
        speed = va * (1.0 - blend) + vb * blend + surge * np.sin(np.pi * tau) ** 2
        s = np.cumsum(speed) * (duration / n)
        pieces.append(offset + s * (length / s[-1]))
        offset += length
    return np.concatenate(pieces)


def _polyline_at(waypoints: np.ndarray, s: np.ndarray) -> np.ndarray:
    steps = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    cumulative = np.concatenate([[0.0], np.cumsum(steps)])
    return np.stack([np.interp(s, cumulative, waypoints[:, d]) for d in range(2)], axis=1)


def _painting_pose(
    tau: np.ndarray, rng: np.random.Generator | None
) -> tuple[np.ndarray, np.ndarray]:
    del rng  # the painting path itself has no per-demo structure beyond the common variability
    return _painting_path(tau), np.tile(_TOOL_DOWN, (tau.shape[0], 1))


def _build_painting_path() -> tuple[np.ndarray, np.ndarray]:
    waypoints = _painting_waypoints()
    lengths = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    durations = lengths / 0.27 + _PAINT_TURN_TIME  # ~0.27 m/s cruising
    dt = 1e-3
    s = _segment_time_law(lengths, durations, _PAINT_CORNER_SPEED, dt)
    xy = _polyline_at(waypoints, s)
    # Hands round corners: a short time-domain smoothing (σ = 60 ms) does that, as arms do.
    xy = gaussian_filter1d(xy, sigma=0.06 / dt, axis=0, mode="nearest")
    tau = np.linspace(0.0, 1.0, xy.shape[0])
    xyz = np.column_stack([xy, np.full(xy.shape[0], _PAINT_STANDOFF)])
    return tau, xyz


_PAINT_TAU, _PAINT_XYZ = _build_painting_path()

# The spray trigger: on along each stroke (the contour's four sides, the five raster passes),
# off through the turns and the moves between strokes. A painter pulls the trigger once the
# gun is moving along the stroke and lets go before the turn: here 0.12 s (of the ~20 s
# nominal time law) after a stroke starts and before it ends, each switch of each demo late or
# early by a human reaction time (std 30 ms, plus 15 ms per demo), at a flow level of 0.8
# (± 0.05 per demo, ± 0.02 along the stroke).
_PAINT_STROKES = (0, 1, 2, 3, 5, 7, 9, 11, 13)  # segments of _painting_waypoints()
_PAINT_TRIGGER_MARGIN_S = 0.12
_PAINT_TRIGGER_JITTER_S = 0.030
_PAINT_TRIGGER_BIAS_S = 0.015
_PAINT_LEVEL = 0.8


def _painting_trigger_intervals() -> np.ndarray:
    """The intended (on, off) path parameters of each stroke, shape (n_strokes, 2)."""
    waypoints = _painting_waypoints()
    lengths = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    durations = lengths / 0.27 + _PAINT_TURN_TIME
    bounds = np.concatenate([[0.0], np.cumsum(durations)])
    margin = _PAINT_TRIGGER_MARGIN_S
    intervals = np.array([(bounds[k] + margin, bounds[k + 1] - margin) for k in _PAINT_STROKES])
    return intervals / bounds[-1]


_PAINT_TRIGGER = _painting_trigger_intervals()


def _painting_trigger(
    tau: np.ndarray, rng: np.random.Generator | None
) -> tuple[np.ndarray, np.ndarray]:
    """The trigger (0/1) and flow level at path parameters ``tau`` (one demo's, or intended)."""
    intervals = _PAINT_TRIGGER
    level = np.full(tau.shape, _PAINT_LEVEL)
    if rng is not None:
        total_s = 0.5 * sum(_TASKS["painting"].duration_range)
        jitter = rng.normal(0.0, _PAINT_TRIGGER_JITTER_S, intervals.shape)
        jitter += rng.normal(0.0, _PAINT_TRIGGER_BIAS_S)
        intervals = intervals + jitter / total_s
        level = level + rng.normal(0.0, 0.05) + _smooth_noise(tau.shape[0], 1, 0.02, 0.5, rng)[:, 0]
    inside = (tau[:, None] >= intervals[:, 0]) & (tau[:, None] < intervals[:, 1])
    on = inside.any(axis=1).astype(float)
    return on, np.clip(level, 0.0, 1.0) * on


def _painting_path(tau: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(tau, _PAINT_TAU, _PAINT_XYZ[:, d]) for d in range(3)], axis=1)


# ---------------------------------------------------------------------------------------------
# Peening: waving over a cylinder section (axis = tracker y, radius 0.5 m), 0.15 m standoff.

_PEEN_RADIUS = 0.50 + 0.15
_PEEN_SWEEP = np.deg2rad(20.0)  # half-amplitude of the sweep about the cylinder axis
_PEEN_STROKES = 20
_PEEN_Y = (-0.20, 0.20)
_PEEN_ROLL = np.deg2rad(6.0)  # wrist roll about the tool axis at the end of a sweep
_PEEN_AMPLITUDE_JITTER = 0.06  # relative per-stroke variation of the sweep amplitude


def _peening_pose(
    tau: np.ndarray, rng: np.random.Generator | None
) -> tuple[np.ndarray, np.ndarray]:
    # Stroke endpoints alternate sides; a human's reach varies a little stroke by stroke.
    amplitude = np.full(_PEEN_STROKES + 1, _PEEN_SWEEP)
    if rng is not None:
        amplitude *= 1.0 + _PEEN_AMPLITUDE_JITTER * rng.standard_normal(_PEEN_STROKES + 1)
    ends = amplitude * np.where(np.arange(_PEEN_STROKES + 1) % 2 == 0, -1.0, 1.0)
    phase = np.clip(tau, 0.0, 1.0) * _PEEN_STROKES
    k = np.minimum(phase.astype(int), _PEEN_STROKES - 1)
    f = phase - k
    # Raised cosine between endpoints: slow at the turn-arounds, fastest mid-sweep.
    theta = ends[k] + (ends[k + 1] - ends[k]) * 0.5 * (1.0 - np.cos(np.pi * f))
    y = _PEEN_Y[0] + (_PEEN_Y[1] - _PEEN_Y[0]) * tau
    positions = np.column_stack([_PEEN_RADIUS * np.sin(theta), y, _PEEN_RADIUS * np.cos(theta)])
    # Tool normal to the surface: rotate about the cylinder axis (y) by theta, tool axis inwards;
    # then the wrist roll about the tool's own axis.
    zero = np.zeros_like(theta)
    sweep = rotvec_to_quaternion(np.column_stack([zero, theta, zero]))
    roll = _PEEN_ROLL * theta / _PEEN_SWEEP
    twist = rotvec_to_quaternion(np.column_stack([zero, zero, roll]))
    orientations = quaternion_multiply(quaternion_multiply(sweep, _TOOL_DOWN), twist)
    return positions, orientations


# ---------------------------------------------------------------------------------------------

_TASKS: dict[str, _TaskSpec] = {
    # 1393–2073 samples at 100 Hz.
    "painting": _TaskSpec(14, (13.92, 20.72), _painting_pose, 3.0, 0.15, _painting_trigger),
    # 2438–2655 samples at 100 Hz.
    "peening": _TaskSpec(7, (24.37, 26.54), _peening_pose, 5.0, 0.10),
}

_TRACKER_NOISE_M = 0.5e-3
_TRACKER_NOISE_RAD = np.deg2rad(0.1)
_WOBBLE_RAD = np.deg2rad(1.5)
_OFFSET_M = 2.0e-3


def task_names() -> tuple[str, ...]:
    """The tasks :func:`generate` knows."""
    return tuple(_TASKS)


def generate(task: str, *, n_demos: int | None = None, seed: int = 0) -> SyntheticTask:
    """Generate demonstrations of a task.

    Parameters
    ----------
    task : {"painting", "peening"}
    n_demos : int, optional
        Number of demonstrations; the paper's count (14 painting, 7 peening) by default.
    seed : int
        Seed of the variability; the same seed gives the same demonstrations.

    Returns
    -------
    SyntheticTask
    """
    if task not in _TASKS:
        raise ValueError(f"unknown task {task!r}; expected one of {', '.join(_TASKS)}")
    spec = _TASKS[task]
    n = spec.n_demos if n_demos is None else int(n_demos)
    if n < 1:
        raise ValueError(f"n_demos must be at least 1, got {n}")
    rng = np.random.default_rng([seed, sum(map(ord, task))])
    nominal = 0.5 * (spec.duration_range[0] + spec.duration_range[1])
    intended_times = np.arange(int(nominal * SAMPLE_RATE) + 1) / SAMPLE_RATE
    tau = intended_times / intended_times[-1]
    positions, orientations = spec.pose(tau, None)
    on, level = spec.trigger(tau, None) if spec.trigger else (None, None)
    intended = Demonstration(intended_times, positions, orientations, f"{task}-intended", on, level)
    # The trigger's variability has its own generators: the poses stay those of before.
    demos = [
        _one_demo(
            spec, rng, f"{task}-{i:02d}", np.random.default_rng([seed, sum(map(ord, task)), 1, i])
        )
        for i in range(n)
    ]
    return SyntheticTask(task=task, demos=demos, intended=intended)


def _one_demo(
    spec: _TaskSpec, rng: np.random.Generator, name: str, trigger_rng: np.random.Generator
) -> Demonstration:
    duration = rng.uniform(*spec.duration_range)
    n_steps = int(duration * SAMPLE_RATE) + 1
    times = np.arange(n_steps) / SAMPLE_RATE
    tau = _time_warp(times / times[-1], spec.warp_strength, rng)
    positions, orientations = spec.pose(tau, rng)
    positions = (
        positions
        + _OFFSET_M * rng.standard_normal(3)
        + _smooth_noise(n_steps, 3, spec.deviation_mm * 1e-3, 0.5, rng)
        + _TRACKER_NOISE_M * rng.standard_normal((n_steps, 3))
    )
    wobble = _smooth_noise(n_steps, 3, _WOBBLE_RAD, 0.4, rng)
    wobble += _TRACKER_NOISE_RAD * rng.standard_normal((n_steps, 3))
    orientations = quaternion_multiply(orientations, rotvec_to_quaternion(wobble))
    on, level = spec.trigger(tau, trigger_rng) if spec.trigger else (None, None)
    return Demonstration(times, positions, orientations, name, on, level)


def _time_warp(x: np.ndarray, strength: float, rng: np.random.Generator) -> np.ndarray:
    """A smooth monotone map of [0, 1] onto itself: x + Σ a_k sin(kπx)/(kπ), k = 1..4.

    Its slope 1 + Σ a_k cos(kπx) is the local speed factor; |a| is capped so it stays > 0.4.
    """
    k = np.arange(1, 5)
    a = strength * rng.standard_normal(4) / np.sqrt(k)
    total = np.abs(a).sum()
    if total > 0.6:
        a *= 0.6 / total
    return x + (np.sin(np.pi * np.outer(x, k)) / (np.pi * k)) @ a


def _smooth_noise(
    n_steps: int, n_dims: int, std: float, correlation_s: float, rng: np.random.Generator
) -> np.ndarray:
    """Gaussian-filtered white noise with the given per-axis std and correlation time."""
    sigma = correlation_s * SAMPLE_RATE
    pad = int(4 * sigma)
    white = rng.standard_normal((n_steps + 2 * pad, n_dims))
    smooth = gaussian_filter1d(white, sigma=sigma, axis=0)[pad : pad + n_steps]
    return smooth * (std / smooth.std(axis=0, keepdims=True))
