"""A corpus of human-like demonstrations: shape families drawn by a modelled person.

Each :class:`CorpusSet` is one task shown 4–15 times by one person with one tracker, generated
deterministically from ``(seed, family, index)``. It exists to measure how a learner generalizes
(``benchmarks/generalization_corpus.py``): leave one demonstration out, learn from the rest,
compare with the held-out one.

The generator was written from first principles of human motion and its parameters were fixed
once, before any learner was run on it; they are not to be tuned towards a method (a change of a
constant below is a new corpus, and figures measured on the old one no longer compare).

The motion model
----------------
shape
    A family's template is a sequence of *strokes* in a unit-size frame: straight segments
    between via points (corners, zig-zags, polyline letters, 3-D paths) or pieces of a curve
    (arcs, cursive loops, helix turns). A set draws the template's parameters once (the task),
    then the person's *style*: a smooth low-frequency spatial deformation of the template (3 %
    of the size), shared by all the set's demonstrations.
submovements
    Every stroke is one minimum-jerk submovement (Flash & Hogan 1985): the progress along it is
    ``10τ³ - 15τ⁴ + 6τ⁵``, a bell-shaped speed profile. Along curved strokes the progress is
    taken in the coordinate ``∫ (κ + κ₀)^(1/3) ds``, so the speed falls where the curvature
    rises (the two-thirds power law, Lacquaniti et al. 1983). A stroke's duration grows with
    the square root of its length (``0.2 s + 0.8 s·sqrt(L / 1 m)``: roughly isochronous, larger
    movements faster), ×exp(0.1·N(0, 1)) per stroke. Consecutive submovements overlap by 10–35 %
    of the earlier one's duration and their displacements add (Flash & Henis 1991): corners come
    out rounded and the speed dips, but does not stop, at stroke boundaries.
speed and timing
    Per demonstration an overall speed factor log-uniform in [1/√2, √2] (so two demonstrations
    differ by up to ×2), a smooth non-uniform modulation of the speed (three sines of periods
    1–4 s, ±20 % in log speed), pauses (Poisson, mean 0.7 per demonstration, 0.15–0.6 s at a
    stroke boundary, the hand at rest) and hesitations (Poisson, mean 0.5, the speed falling by
    50–80 % over a Gaussian dip of 50–150 ms std inside a stroke; overlapping dips do not
    compound). Recording starts and stops 0.1–0.4 s before and after the motion, at rest.
tremor and tracker
    Physiological tremor: per axis a sum of 24 sinusoids of random frequencies in 8–12 Hz with
    random phases, RMS 0.25 % of the size, its amplitude modulated ±30 % at 0.2–0.5 Hz. Tracker
    noise: white, 0.05 mm per axis. Samples are uniform in time at the set's rate (30, 50, 60,
    100, 120, 200, 250 or 500 Hz); the tremor is evaluated at the sample times, so low rates
    alias it as a real tracker would.
the person's variation
    Per demonstration a smooth low-frequency spatial deformation (1.5 % of the size, a field over
    space, so a skipped stroke does not shift it), a rotation (std 2° about the plane's normal,
    or about a random axis in 3-D), a scale (std 4 %) and an offset (std 2 % of the size).
placement
    Sizes log-uniform from 1 cm to 1 m (the largest side of the template's bounding box in its
    own frame). Planar families are drawn
    on a table, the plane z = 0 of the tracker frame, at a random in-plane angle: their z is
    exactly 0 (no tremor or noise off the surface). 3-D families are drawn in the air at a random
    orientation. The set's centre is within ±0.3 m of the origin (z in [0, 0.3] m in 3-D).
set variants (by ``index % 3``)
    0: one demonstration skips a stroke (a loop or helix turn cut by its chord, or a via point
    cut short — for ``curve`` the chord across two arcs; even ``index // 3``) or repeats one
    (the stroke retraced back and forth; odd). The skip is taken where it shortens the path by
    10 % or more, else where it shortens it most (an S of two opposite arcs: a few %).
    1: one demonstration is an outlier: another family's shape at the same size and place
    (even ``index // 3``), or a botched one (×5 the deformation, stopped after 60 % of the
    strokes; odd). Its index is :attr:`CorpusSet.outlier`.
    2: no planted anomaly.

The families (:func:`family_names`): ``curve`` (three circular arcs of alternating turn, planar),
``loop`` (2–4 cursive loops of a prolate trochoid, planar), ``corner`` (2–3 straight segments
turning 60–135°, planar), ``zigzag`` (4–7 teeth, planar), ``letter`` (N, M, W, Z or a square U as
polylines, planar), ``helix`` (2–3 turns, axis tilted up to 30°, 3-D) and ``path3d`` (3–5
segments in 3-D turning 60–120°).
"""

from __future__ import annotations

import itertools
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from skillcell.learning.demonstration import Demonstration

SIZE_RANGE_M = (0.01, 1.0)
SAMPLE_RATES_HZ = (30.0, 50.0, 60.0, 100.0, 120.0, 200.0, 250.0, 500.0)
DEMO_COUNT_RANGE = (4, 15)
SPEED_FACTOR_RANGE = (2.0**-0.5, 2.0**0.5)

_STYLE_DEFORMATION = 0.03  # fraction of the size, per axis RMS
_DEMO_DEFORMATION = 0.015
_DEMO_ROTATION_DEG = 2.0
_DEMO_SCALE = 0.04
_DEMO_OFFSET = 0.02
_TREMOR_RMS = 0.0025  # fraction of the size, per axis
_TREMOR_BAND_HZ = (8.0, 12.0)
_TREMOR_COMPONENTS = 24
_TRACKER_NOISE_M = 0.05e-3
_STROKE_BASE_S, _STROKE_GAIN_S = 0.2, 0.8
_STROKE_JITTER = 0.1
_OVERLAP_RANGE = (0.10, 0.35)
_PAUSES_MEAN, _PAUSE_RANGE_S = 0.7, (0.15, 0.6)
_HESITATIONS_MEAN, _HESITATION_DEPTH, _HESITATION_WIDTH_S = 0.5, (0.5, 0.8), (0.05, 0.15)
_SPEED_MODULATION = 0.2
_REST_RANGE_S = (0.1, 0.4)
_BOTCHED_DEFORMATION = 5.0
_BOTCHED_FRACTION = 0.6
_POINTS_PER_STROKE = 100
_NOMINAL_DT = 1e-3  # s, the grid the time law is integrated on


@dataclass(frozen=True)
class DemoVariation:
    """What the generator did to one demonstration of a set.

    Attributes
    ----------
    kind : {"normal", "foreign", "botched"}
    speed_factor : float
        Overall speed relative to the nominal (log-uniform in [1/√2, √2]).
    n_pauses, n_hesitations : int
    path_length_m : float
        Length of the path the person meant to draw (before the submovements' blending, the
        tremor and the noise), metres.
    stroke_change : str or None
        ``"skip k"`` or ``"repeat k"`` (stroke index k), or None.
    """

    kind: str
    speed_factor: float
    n_pauses: int
    n_hesitations: int
    path_length_m: float
    stroke_change: str | None = None


@dataclass(frozen=True, eq=False)
class CorpusSet:
    """Demonstrations of one task by one person.

    Attributes
    ----------
    family : str
    index : int
        The set's number within its family (it decides the variant, see the module docstring).
    seed : int
    params : dict
        ``size_m``, ``sample_rate_hz``, ``n_demos``, ``planar``, ``variant`` and the family's
        shape parameters.
    demos : list of Demonstration
        Positions in metres, times from 0 s, no orientations.
    outlier : int or None
        Index into ``demos`` of the planted outlier.
    stroke_change : tuple of (int, str) or None
        Index of the demonstration with a skipped or repeated stroke, and ``"skip"`` /
        ``"repeat"``.
    variations : tuple of DemoVariation
        One per demonstration.
    """

    family: str
    index: int
    seed: int
    params: dict[str, object]
    demos: list[Demonstration]
    outlier: int | None
    stroke_change: tuple[int, str] | None
    variations: tuple[DemoVariation, ...] = field(default=())

    @property
    def name(self) -> str:
        return f"{self.family}-{self.index:02d}"


@dataclass(frozen=True)
class _Template:
    strokes: list[np.ndarray]  # each (m, 3), unit size, continuing from the previous one's end
    polyline: bool  # straight strokes between via points
    skip_span: int  # strokes a skip cuts short (2: a via point; 1: a loop or turn by its chord)
    planar: bool
    params: dict[str, object]


# ---------------------------------------------------------------------------------------------
# Templates, unit size (the largest extent of the shape is 1).


def _arc_points(start: np.ndarray, heading: float, turn: float, length: float) -> np.ndarray:
    s = np.linspace(0.0, length, _POINTS_PER_STROKE)
    curvature = turn / length
    angle = heading + curvature * s
    if abs(curvature) < 1e-9:
        x = start[0] + s * np.cos(heading)
        y = start[1] + s * np.sin(heading)
    else:
        x = start[0] + (np.sin(angle) - np.sin(heading)) / curvature
        y = start[1] - (np.cos(angle) - np.cos(heading)) / curvature
    return np.column_stack([x, y, np.zeros_like(x)])


def _curve(rng: np.random.Generator) -> _Template:
    turns = rng.uniform(np.deg2rad(60.0), np.deg2rad(150.0), 3) * np.array([1.0, -1.0, 1.0])
    turns *= rng.choice([-1.0, 1.0])
    strokes, start, heading = [], np.zeros(3), 0.0
    for turn in turns:
        points = _arc_points(start, heading, turn, 1.0)
        strokes.append(points)
        start, heading = points[-1], heading + turn
    return _Template(strokes, False, 2, True, {"turns_deg": np.rad2deg(turns).round(1).tolist()})


def _loop(rng: np.random.Generator) -> _Template:
    n_loops = int(rng.integers(2, 5))
    ratio = rng.uniform(1.4, 2.2)  # b / a of x = aθ - b sin θ, y = -b cos θ: loops when b > a
    strokes = []
    for k in range(n_loops):
        theta = np.linspace(-np.pi, np.pi, _POINTS_PER_STROKE) + 2.0 * np.pi * k
        x = theta - ratio * np.sin(theta)
        y = -ratio * np.cos(theta)
        strokes.append(np.column_stack([x, y, np.zeros_like(x)]))
    return _Template(strokes, False, 1, True, {"n_loops": n_loops, "loop_ratio": round(ratio, 3)})


def _via_strokes(via: np.ndarray) -> list[np.ndarray]:
    return [np.stack([a, b]) for a, b in itertools.pairwise(via)]


def _turning_polyline(
    rng: np.random.Generator, n_segments: int, turn_deg: tuple[float, float], planar: bool
) -> np.ndarray:
    via = [np.zeros(3)]
    direction = np.array([1.0, 0.0, 0.0])
    for k in range(n_segments):
        if k > 0:
            turn = np.deg2rad(rng.uniform(*turn_deg))
            if planar:
                sign = rng.choice([-1.0, 1.0])
                c, s = np.cos(sign * turn), np.sin(sign * turn)
                direction = np.array(
                    [c * direction[0] - s * direction[1], s * direction[0] + c * direction[1], 0]
                )
            else:
                normal = np.cross(direction, rng.standard_normal(3))
                normal /= np.linalg.norm(normal)
                direction = np.cos(turn) * direction + np.sin(turn) * normal
        via.append(via[-1] + rng.uniform(0.5, 1.0) * direction)
    return np.array(via)


def _corner(rng: np.random.Generator) -> _Template:
    n = int(rng.integers(2, 4))
    via = _turning_polyline(rng, n, (60.0, 135.0), planar=True)
    return _Template(_via_strokes(via), True, 2, True, {"n_segments": n})


def _zigzag(rng: np.random.Generator) -> _Template:
    n_teeth = int(rng.integers(4, 8))
    height = rng.uniform(0.6, 1.6)  # amplitude / pitch
    k = np.arange(n_teeth + 1)
    via = np.column_stack([k, height * (k % 2), np.zeros_like(k)]).astype(float)
    return _Template(
        _via_strokes(via), True, 2, True, {"n_teeth": n_teeth, "height_ratio": round(height, 3)}
    )


LETTERS: dict[str, tuple[tuple[float, float], ...]] = {
    "N": ((0.0, 0.0), (0.0, 1.0), (0.7, 0.0), (0.7, 1.0)),
    "M": ((0.0, 0.0), (0.0, 1.0), (0.45, 0.35), (0.9, 1.0), (0.9, 0.0)),
    "W": ((0.0, 1.0), (0.25, 0.0), (0.5, 0.7), (0.75, 0.0), (1.0, 1.0)),
    "Z": ((0.0, 1.0), (0.7, 1.0), (0.0, 0.0), (0.7, 0.0)),
    "U": ((0.0, 1.0), (0.0, 0.0), (0.7, 0.0), (0.7, 1.0)),
}


def _letter(rng: np.random.Generator) -> _Template:
    letter = str(rng.choice(sorted(LETTERS)))
    via = np.array([(x, y, 0.0) for x, y in LETTERS[letter]])
    return _Template(_via_strokes(via), True, 2, True, {"letter": letter})


def _helix(rng: np.random.Generator) -> _Template:
    n_turns = int(rng.integers(2, 4))
    pitch = rng.uniform(0.3, 0.6)  # per turn, radius 0.5
    strokes = []
    for k in range(n_turns):
        phi = np.linspace(0.0, 2.0 * np.pi, _POINTS_PER_STROKE) + 2.0 * np.pi * k
        strokes.append(
            np.column_stack([0.5 * np.cos(phi), 0.5 * np.sin(phi), pitch * phi / (2 * np.pi)])
        )
    azimuth = rng.uniform(0, 2 * np.pi)
    tilt_axis = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    tilt = _rotation_matrix(tilt_axis, np.deg2rad(rng.uniform(0.0, 30.0)))
    strokes = [s @ tilt.T for s in strokes]
    return _Template(strokes, False, 1, False, {"n_turns": n_turns, "pitch": round(pitch, 3)})


def _path3d(rng: np.random.Generator) -> _Template:
    n = int(rng.integers(3, 6))
    via = _turning_polyline(rng, n, (60.0, 120.0), planar=False)
    return _Template(_via_strokes(via), True, 2, False, {"n_segments": n})


_FAMILIES: dict[str, Callable[[np.random.Generator], _Template]] = {
    "curve": _curve,
    "loop": _loop,
    "corner": _corner,
    "zigzag": _zigzag,
    "letter": _letter,
    "helix": _helix,
    "path3d": _path3d,
}


def family_names() -> tuple[str, ...]:
    """The shape families, planar first."""
    return tuple(_FAMILIES)


# ---------------------------------------------------------------------------------------------
# Geometry helpers.


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def _rotation_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' formula; ``axis`` is normalized here (a zero axis gives the identity)."""
    norm = np.linalg.norm(axis)
    if norm < 1e-12 or angle == 0.0:
        return np.eye(3)
    x, y, z = axis / norm
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def _densify(stroke: np.ndarray) -> np.ndarray:
    """``_POINTS_PER_STROKE`` points uniform in arc length along a stroke."""
    steps = np.linalg.norm(np.diff(stroke, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(steps)])
    target = np.linspace(0.0, s[-1], _POINTS_PER_STROKE)
    return np.stack([np.interp(target, s, stroke[:, d]) for d in range(3)], axis=1)


def _normalized(strokes: list[np.ndarray]) -> list[np.ndarray]:
    """Strokes centred on their bounding box, the largest extent 1."""
    points = np.concatenate(strokes)
    low, high = points.min(axis=0), points.max(axis=0)
    centre, extent = 0.5 * (low + high), float((high - low).max())
    return [(s - centre) / extent for s in strokes]


@dataclass(frozen=True)
class _SmoothField:
    """A smooth random displacement field over space: three plane waves per axis."""

    wave_vectors: np.ndarray  # (3 axes, 3 waves, 3)
    phases: np.ndarray  # (3, 3)
    amplitudes: np.ndarray  # (3,) per axis

    @classmethod
    def draw(
        cls, rng: np.random.Generator, rms: float, wavelength: float, planar: bool
    ) -> _SmoothField:
        directions = rng.standard_normal((3, 3, 3))
        if planar:
            directions[..., 2] = 0.0
        directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
        lengths = wavelength * rng.uniform(0.7, 1.4, (3, 3, 1))
        amplitudes = np.full(3, rms / np.sqrt(1.5))  # three unit sines: RMS sqrt(3/2)
        if planar:
            amplitudes[2] = 0.0
        return cls(
            2.0 * np.pi * directions / lengths, rng.uniform(0, 2 * np.pi, (3, 3)), amplitudes
        )

    def __call__(self, points: np.ndarray) -> np.ndarray:
        waves = np.sin(np.einsum("awd,nd->naw", self.wave_vectors, points) + self.phases)
        return waves.sum(axis=2) * self.amplitudes


# ---------------------------------------------------------------------------------------------
# One demonstration.


def _minimum_jerk(tau: np.ndarray) -> np.ndarray:
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)


def _power_law_progress(points: np.ndarray, size: float) -> np.ndarray:
    """Cumulative ``∫ (κ + κ₀)^(1/3) ds`` along a stroke, normalized to 0..1, shape (m,)."""
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(steps)])
    if s[-1] <= 0.0:
        return np.linspace(0.0, 1.0, points.shape[0])
    d1 = np.gradient(points, s, axis=0)
    d2 = np.gradient(d1, s, axis=0)
    speed = np.maximum(np.linalg.norm(d1, axis=1), 1e-12)
    curvature = np.linalg.norm(np.cross(d1, d2), axis=1) / speed**3
    weight = (curvature + 1.0 / size) ** (1.0 / 3.0)
    u = np.concatenate([[0.0], np.cumsum(0.5 * (weight[1:] + weight[:-1]) * steps)])
    u /= u[-1]
    # Strictly increasing for the interpolation (repeated points would give flat steps).
    return (1.0 - 1e-9) * u + 1e-9 * np.linspace(0.0, 1.0, u.shape[0])


def _stroke_length(stroke: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(stroke, axis=0), axis=1).sum())


def _skip(strokes: list[np.ndarray], k: int, span: int) -> list[np.ndarray]:
    """Strokes ``k .. k + span - 1`` replaced by the straight cut from their start to their end
    (span 2 cuts a via point short; span 1 cuts a loop or a turn by its chord)."""
    cut = np.stack([strokes[k][0], strokes[k + span - 1][-1]])
    return [*strokes[:k], cut, *strokes[k + span :]]


def _repeat(strokes: list[np.ndarray], k: int) -> list[np.ndarray]:
    return [*strokes[: k + 1], strokes[k][::-1], strokes[k], *strokes[k + 1 :]]


def _skip_choices(strokes: list[np.ndarray], span: int) -> list[int]:
    """Where a skip shortens the path by at least 10 % (else the one that shortens it most)."""
    total = sum(_stroke_length(s) for s in strokes)
    saved = [
        sum(_stroke_length(s) for s in strokes[k : k + span])
        - float(np.linalg.norm(strokes[k + span - 1][-1] - strokes[k][0]))
        for k in range(len(strokes) - span + 1)
    ]
    good = [k for k, value in enumerate(saved) if value >= 0.1 * total]
    return good or [int(np.argmax(saved))]


def _tremor(rng: np.random.Generator, times: np.ndarray, rms: float, planar: bool) -> np.ndarray:
    freqs = rng.uniform(*_TREMOR_BAND_HZ, (3, _TREMOR_COMPONENTS))
    phases = rng.uniform(0.0, 2.0 * np.pi, (3, _TREMOR_COMPONENTS))
    waves = np.sin(2.0 * np.pi * freqs[None] * times[:, None, None] + phases[None])
    # A sum of n unit sines of random phase has RMS sqrt(n / 2).
    tremor = waves.sum(axis=2) * (rms / np.sqrt(_TREMOR_COMPONENTS / 2.0))
    mod_f = rng.uniform(0.2, 0.5, 3)
    tremor *= 1.0 + 0.3 * np.sin(2 * np.pi * mod_f * times[:, None] + rng.uniform(0, 6.3, 3))
    if planar:
        tremor[:, 2] = 0.0
    return tremor


def _one_demo(
    rng: np.random.Generator,
    strokes: list[np.ndarray],
    size: float,
    rate: float,
    planar: bool,
    deformation: float,
    name: str,
) -> tuple[Demonstration, int, int, float, float]:
    """Draw one demonstration of already placed strokes (metres); returns it, pauses,
    hesitations, the speed factor and the intended path length."""
    # The person's variation of this demonstration: a smooth field, rotation, scale, offset.
    field_ = _SmoothField.draw(rng, deformation * size, 2.0 * size, planar)
    points = np.concatenate(strokes)
    centre = 0.5 * (points.min(axis=0) + points.max(axis=0))
    axis = np.array([0.0, 0.0, 1.0]) if planar else _random_unit(rng)
    rotation = _rotation_matrix(axis, np.deg2rad(_DEMO_ROTATION_DEG * rng.standard_normal()))
    scale = 1.0 + _DEMO_SCALE * rng.standard_normal()
    offset = _DEMO_OFFSET * size * rng.standard_normal(3)
    if planar:
        offset[2] = 0.0
    varied = []
    for stroke in strokes:
        dense = _densify(stroke)
        dense = dense + field_(dense)
        varied.append(centre + scale * (dense - centre) @ rotation.T + offset)
    # Submovements: durations, overlaps, pauses (nominal time).
    n = len(varied)
    lengths = np.array([np.linalg.norm(np.diff(s, axis=0), axis=1).sum() for s in varied])
    durations = (_STROKE_BASE_S + _STROKE_GAIN_S * np.sqrt(lengths)) * np.exp(
        _STROKE_JITTER * rng.standard_normal(n)
    )
    overlaps = rng.uniform(*_OVERLAP_RANGE, n)
    n_pauses = min(int(rng.poisson(_PAUSES_MEAN)), n - 1)
    pause_after = np.zeros(n)
    if n_pauses:
        where = rng.choice(n - 1, size=n_pauses, replace=False)
        pause_after[where] = rng.uniform(*_PAUSE_RANGE_S, n_pauses)
    starts = np.zeros(n)
    for k in range(1, n):
        if pause_after[k - 1] > 0:
            starts[k] = starts[k - 1] + durations[k - 1] + pause_after[k - 1]
        else:
            starts[k] = starts[k - 1] + durations[k - 1] * (1.0 - overlaps[k - 1])
    nominal_end = float(max(starts[k] + durations[k] for k in range(n)))
    # Real time per nominal time: overall speed, smooth modulation, hesitations.
    speed_factor = float(np.exp(rng.uniform(*np.log(SPEED_FACTOR_RANGE))))
    t_nominal = np.arange(0.0, nominal_end + _NOMINAL_DT, _NOMINAL_DT)
    periods = rng.uniform(1.0, 4.0, 3)
    modulation = (
        np.sin(2 * np.pi * t_nominal[:, None] / periods + rng.uniform(0, 6.3, 3)).sum(axis=1)
        * _SPEED_MODULATION
        / 3.0
    )
    speed = speed_factor * np.exp(modulation)
    n_hesitations = int(rng.poisson(_HESITATIONS_MEAN))
    dip = np.zeros_like(t_nominal)
    for _ in range(n_hesitations):  # overlapping ones do not compound: the deepest counts
        c = rng.uniform(0.1, 0.9) * nominal_end
        width = rng.uniform(*_HESITATION_WIDTH_S)
        depth = rng.uniform(*_HESITATION_DEPTH)
        dip = np.maximum(dip, depth * np.exp(-0.5 * ((t_nominal - c) / width) ** 2))
    speed = speed * (1.0 - dip)
    real_of_nominal = np.concatenate([[0.0], np.cumsum(_NOMINAL_DT / speed[:-1])])
    rest_before, rest_after = rng.uniform(*_REST_RANGE_S, 2)
    duration = rest_before + real_of_nominal[-1] + rest_after
    times = np.arange(int(np.floor(duration * rate)) + 1) / rate
    nominal = np.interp(times - rest_before, real_of_nominal, t_nominal)  # clamps the rests
    # Superposed submovements: each adds its displacement.
    positions = np.tile(varied[0][0], (times.shape[0], 1))
    for k, stroke in enumerate(varied):
        progress = _power_law_progress(stroke, size)
        u = _minimum_jerk((nominal - starts[k]) / durations[k])
        for d in range(3):
            positions[:, d] += np.interp(u, progress, stroke[:, d]) - stroke[0, d]
    positions += _tremor(rng, times, _TREMOR_RMS * size, planar)
    noise = _TRACKER_NOISE_M * rng.standard_normal(positions.shape)
    if planar:
        noise[:, 2] = 0.0
    positions += noise
    demo = Demonstration(times, positions, name=name)
    return demo, n_pauses, n_hesitations, speed_factor, float(lengths.sum())


# ---------------------------------------------------------------------------------------------
# Sets.


def _placed(strokes: list[np.ndarray], size: float, pose: tuple[np.ndarray, np.ndarray]):
    rotation, centre = pose
    return [centre + size * s @ rotation.T for s in strokes]


def _styled(template: _Template, rng: np.random.Generator) -> list[np.ndarray]:
    """The template in unit size with the person's style deformation."""
    style = _SmoothField.draw(rng, _STYLE_DEFORMATION, 2.0, template.planar)
    unit = _normalized(template.strokes)
    if template.polyline:  # the via points move; the demo's own deformation bends the segments
        return [s + style(s) for s in unit]
    return [s + style(s) for s in (_densify(s) for s in unit)]


def generate_set(family: str, index: int = 0, *, seed: int = 0) -> CorpusSet:
    """Generate one set of demonstrations.

    Parameters
    ----------
    family : str
        One of :func:`family_names`.
    index : int
        The set's number within the family; ``index % 3`` chooses the variant (stroke change,
        outlier, none).
    seed : int

    Returns
    -------
    CorpusSet
        The same for the same ``(family, index, seed)``.
    """
    if family not in _FAMILIES:
        raise ValueError(f"unknown family {family!r}; expected one of {', '.join(_FAMILIES)}")
    if index < 0:
        raise ValueError(f"index must be >= 0, got {index}")
    rng = np.random.default_rng([seed, zlib.crc32(family.encode()), index])
    template = _FAMILIES[family](rng)
    size = float(np.exp(rng.uniform(*np.log(SIZE_RANGE_M))))
    rate = float(rng.choice(SAMPLE_RATES_HZ))
    n_demos = int(rng.integers(DEMO_COUNT_RANGE[0], DEMO_COUNT_RANGE[1] + 1))
    if template.planar:
        angle = rng.uniform(0, 2 * np.pi)
        rotation = _rotation_matrix(np.array([0.0, 0.0, 1.0]), angle)
        centre = np.array([*rng.uniform(-0.3, 0.3, 2), 0.0])
    else:
        rotation = _rotation_matrix(_random_unit(rng), rng.uniform(0, np.pi))
        centre = np.array([*rng.uniform(-0.3, 0.3, 2), rng.uniform(0.0, 0.3)])
    style = _styled(template, rng)
    variant = ("stroke", "outlier", "none")[index % 3]
    alternate = (index // 3) % 2 == 1
    special = int(rng.integers(n_demos))
    outlier: int | None = None
    stroke_change: tuple[int, str] | None = None
    change_text: str | None = None
    params_foreign: str | None = None
    shape = shape_special = style
    if variant == "stroke":
        if alternate:
            k = int(rng.integers(len(style)))
            shape_special = _repeat(style, k)
            stroke_change, change_text = (special, "repeat"), f"repeat {k}"
        else:
            k = int(rng.choice(_skip_choices(style, template.skip_span)))
            shape_special = _skip(style, k, template.skip_span)
            stroke_change, change_text = (special, "skip"), f"skip {k}"
    elif variant == "outlier":
        outlier = special
        if alternate:
            keep = max(1, round(_BOTCHED_FRACTION * len(style)))
            shape_special = style[:keep]
        else:
            others = [f for f in _FAMILIES if f != family]
            foreign_family = others[int(rng.integers(len(others)))]
            foreign = _FAMILIES[foreign_family](rng)
            if template.planar:  # stays on the table
                flat = [s * np.array([1.0, 1.0, 0.0]) for s in foreign.strokes]
                foreign = _Template(flat, foreign.polyline, foreign.skip_span, True, foreign.params)
            shape_special = _styled(foreign, rng)
            params_foreign = foreign_family
    pose = (rotation, centre)
    demos, variations = [], []
    for i in range(n_demos):
        is_special = variant != "none" and i == special
        strokes = shape_special if is_special else shape
        deformation = _DEMO_DEFORMATION
        kind = "normal"
        if outlier == i:
            kind = "botched" if alternate else "foreign"
            if alternate:
                deformation *= _BOTCHED_DEFORMATION
        demo, pauses, hesitations, speed, length = _one_demo(
            rng,
            _placed(strokes, size, pose),
            size,
            rate,
            template.planar,
            deformation,
            f"{family}-{index:02d}-{i:02d}",
        )
        demos.append(demo)
        variations.append(
            DemoVariation(
                kind,
                speed,
                pauses,
                hesitations,
                length,
                change_text if is_special else None,
            )
        )
    params: dict[str, object] = {
        "size_m": size,
        "sample_rate_hz": rate,
        "n_demos": n_demos,
        "planar": template.planar,
        "variant": variant,
        **template.params,
    }
    if outlier is not None:
        params["outlier_kind"] = variations[outlier].kind
        if params_foreign is not None:
            params["outlier_family"] = params_foreign
    return CorpusSet(
        family=family,
        index=index,
        seed=seed,
        params=params,
        demos=demos,
        outlier=outlier,
        stroke_change=stroke_change,
        variations=tuple(variations),
    )


def generate_corpus(
    families: tuple[str, ...] | list[str] | None = None, sets_per_family: int = 3, *, seed: int = 0
) -> list[CorpusSet]:
    """Sets ``0 .. sets_per_family - 1`` of each family (all families by default).

    Returns
    -------
    list of CorpusSet
        Family by family, in the order given.
    """
    if sets_per_family < 1:
        raise ValueError(f"sets_per_family must be at least 1, got {sets_per_family}")
    chosen = family_names() if families is None else tuple(families)
    return [generate_set(f, i, seed=seed) for f in chosen for i in range(sets_per_family)]
