"""Observed features of demonstrations: positions, smoothed velocities, tool twist; normalization.

Velocities come from a Savitzky–Golay derivative (a local quadratic fit), which suppresses the
tracker's sample-to-sample noise that plain finite differences amplify by the rate (100 Hz).
The actual time stamps are honoured by the chain rule: dp/dt = (dp/di) / (dt/di), both
derivatives taken with the same filter over the sample index i.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from skillcell.learning.demonstration import Demonstration
from skillcell.learning.orientation import (
    mean_quaternion,
    quaternion_conjugate,
    quaternion_multiply,
)

FEATURE_GROUPS: dict[str, tuple[str, ...]] = {
    "pos": ("x", "y", "z"),
    "vel": ("vx", "vy", "vz"),
    # The twist of the tool about its own (z) axis relative to the mean orientation: the one
    # orientation angle the paper uses for peening (the other two follow the surface).
    "orient": ("twist",),
}


def parse_feature_groups(spec: str) -> tuple[str, ...]:
    """``"pos,vel"`` → ``("pos", "vel")``; ``"all"`` → every group. Raises ValueError."""
    if spec.strip() == "all":
        return tuple(FEATURE_GROUPS)
    groups = tuple(part.strip() for part in spec.split(",") if part.strip())
    unknown = [g for g in groups if g not in FEATURE_GROUPS]
    if not groups or unknown:
        raise ValueError(
            f"bad feature set {spec!r}; use a comma list of {', '.join(FEATURE_GROUPS)} or 'all'"
        )
    if len(set(groups)) != len(groups):
        raise ValueError(f"feature set {spec!r} repeats a group")
    return groups


def _savgol(times: np.ndarray, values: np.ndarray, window_s: float, deriv: int) -> np.ndarray:
    """Savitzky–Golay filter of ``values`` (along axis 0) over a window of ``window_s`` seconds
    (rounded to an odd sample count, at least 5, at most the sequence), polynomial order 2."""
    rate = 1.0 / np.median(np.diff(times))
    n_steps = times.shape[0]
    window = max(5, round(window_s * rate) | 1)
    window = min(window, n_steps if n_steps % 2 else n_steps - 1)
    # Imported here: scipy.signal takes ~0.7 s to import, and the service's main process
    # imports this module (LearnConfig's feature names) but never filters.
    from scipy.signal import savgol_filter

    return savgol_filter(values, window, min(2, window - 1), deriv=deriv, axis=0, mode="interp")


def velocities(times: np.ndarray, positions: np.ndarray, window_s: float = 0.15) -> np.ndarray:
    """Velocities by Savitzky–Golay differentiation.

    Parameters
    ----------
    times : array, shape (n_steps,)
        Seconds, strictly increasing.
    positions : array, shape (n_steps, n_dims)
    window_s : float
        Filter window in seconds (rounded to an odd sample count, at least 5).

    Returns
    -------
    array, shape (n_steps, n_dims)
        Units of positions per second.
    """
    times = np.asarray(times, dtype=float)
    positions = np.asarray(positions, dtype=float)
    if times.shape[0] < 5:  # too short for the filter: central differences on the real time stamps
        return np.gradient(positions, times, axis=0)
    dpos = _savgol(times, positions, window_s, deriv=1)
    return dpos / _savgol(times, times, window_s, deriv=1)[:, None]


def smoothed_positions(
    times: np.ndarray, positions: np.ndarray, window_s: float = 0.15
) -> np.ndarray:
    """Positions smoothed by the Savitzky–Golay filter of :func:`velocities` (order 2; the same
    parameters and shapes): the tremor and tracker noise out, the drawn path kept."""
    times = np.asarray(times, dtype=float)
    positions = np.asarray(positions, dtype=float)
    if times.shape[0] < 5:
        return positions.copy()
    return _savgol(times, positions, window_s, deriv=0)


def tool_twist(orientations: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Angle about the tool's own z axis of each orientation relative to ``reference``.

    The swing–twist decomposition of ``reference⁻¹ ⊗ q`` about z: the twist angle is
    ``2·atan2(r_z, r_w)``, wrapped to (-π, π].

    Parameters
    ----------
    orientations : array, shape (n_steps, 4)
        Quaternions (x, y, z, w).
    reference : array, shape (4,)

    Returns
    -------
    array, shape (n_steps,)
        Radians.
    """
    r = quaternion_multiply(quaternion_conjugate(reference), orientations)
    angle = 2.0 * np.arctan2(r[:, 2], r[:, 3])
    return np.angle(np.exp(1j * angle))


def feature_names(groups: Sequence[str]) -> tuple[str, ...]:
    """Column names for the feature groups, in order."""
    return tuple(name for g in groups for name in FEATURE_GROUPS[g])


def feature_groups(groups: Sequence[str]) -> tuple[str, ...]:
    """The group of each column, in order (``("pos", "pos", "pos", "vel", ...)``)."""
    return tuple(g for g in groups for _ in FEATURE_GROUPS[g])


def raw_features(
    demos: Sequence[Demonstration], groups: Sequence[str], velocity_window_s: float = 0.15
) -> list[np.ndarray]:
    """Un-normalized features of each demonstration.

    Parameters
    ----------
    demos : sequence of Demonstration
    groups : sequence of {"pos", "vel", "orient"}
    velocity_window_s : float

    Returns
    -------
    list of array, shape (n_steps, n_features)
        Columns as :func:`feature_names` lists them.
    """
    mean_orientation = None
    if "orient" in groups:
        missing = [d.name or str(i) for i, d in enumerate(demos) if d.orientations is None]
        if missing:
            raise ValueError(
                f"feature 'orient' needs orientations; missing in {', '.join(missing)}"
            )
        stacked = np.concatenate([d.orientations for d in demos])
        mean_orientation = mean_quaternion(stacked)
    out = []
    for demo in demos:
        columns = []
        for group in groups:
            if group == "pos":
                columns.append(demo.positions)
            elif group == "vel":
                columns.append(velocities(demo.times, demo.positions, velocity_window_s))
            else:
                columns.append(tool_twist(demo.orientations, mean_orientation)[:, None])
        out.append(np.column_stack(columns))
    return out


@dataclass
class FeatureNormalizer:
    """Zero mean, unit variance per feature over all sequences concatenated.

    A feature that (nearly) does not vary is dropped — never divided by (near) zero — and named
    in ``warnings_``. "Nearly" is either absolute (std below ``min_std`` in its own units) or
    relative to the other axes of the same quantity (std below ``relative_min_std`` times the
    largest std in its group): the z of a planar painting path, or a velocity axis with nothing
    but tremor and tracker noise on it, would otherwise be blown up to unit variance and weigh as
    much as the real motion in every clustering.

    Parameters
    ----------
    min_std : float
    relative_min_std : float
    groups : sequence of str, optional
        Group of each column (e.g. ``"pos"``); the relative test applies within a group.
    names : sequence of str, optional
        Column names for the warnings.

    Attributes
    ----------
    mean_ : array, shape (n_features,)
    scale_ : array, shape (n_features,)
    kept_ : array of bool, shape (n_features,)
    warnings_ : list of str
    """

    min_std: float = 1e-9
    relative_min_std: float = 0.05
    groups: Sequence[str] | None = None
    names: Sequence[str] | None = None
    mean_: np.ndarray = field(init=False, repr=False)
    scale_: np.ndarray = field(init=False, repr=False)
    kept_: np.ndarray = field(init=False, repr=False)
    warnings_: list[str] = field(init=False, default_factory=list)

    def fit(self, sequences: Sequence[np.ndarray]) -> FeatureNormalizer:
        """Learn mean and scale from sequences of shape (n_steps, n_features)."""
        stacked = np.concatenate([np.asarray(s, dtype=float) for s in sequences])
        n_features = stacked.shape[1]
        self.mean_ = stacked.mean(axis=0)
        std = stacked.std(axis=0)
        groups = np.asarray(self.groups if self.groups is not None else ["all"] * n_features)
        group_max = np.array([std[groups == g].max() for g in groups])
        self.kept_ = (std >= self.min_std) & (std >= self.relative_min_std * group_max)
        self.scale_ = np.where(self.kept_, std, 1.0)
        self.warnings_ = []
        names = self.names or [f"feature {i}" for i in range(n_features)]
        for i in np.flatnonzero(~self.kept_):
            self.warnings_.append(
                f"{names[i]} is (nearly) constant (std {std[i]:.3g}, largest in its group "
                f"{group_max[i]:.3g}); dropped from the observed features"
            )
        if not self.kept_.any():
            raise ValueError("every observed feature is constant; nothing to learn from")
        return self

    def transform(self, sequences: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Normalized sequences with only the kept features, shape (n_steps, n_kept)."""
        return [
            ((np.asarray(s, dtype=float) - self.mean_) / self.scale_)[:, self.kept_]
            for s in sequences
        ]

    def fit_transform(self, sequences: Sequence[np.ndarray]) -> list[np.ndarray]:
        return self.fit(sequences).transform(sequences)


def add_context(symbols: np.ndarray, context: int, step: int = 1) -> np.ndarray:
    """Append neighbouring samples' symbols as extra columns.

    For k = 1..context the columns of o_{t-k·step} then o_{t+k·step}, clamped at the ends
    (the first/last sample repeats), so every column keeps its feature's symbol range.

    Parameters
    ----------
    symbols : array of int, shape (n_steps, n_features)
    context : int
    step : int

    Returns
    -------
    array of int, shape (n_steps, n_features · (1 + 2·context))
    """
    n_steps = symbols.shape[0]
    index = np.arange(n_steps)
    blocks = [symbols]
    for k in range(1, context + 1):
        blocks.append(symbols[np.maximum(index - k * step, 0)])
        blocks.append(symbols[np.minimum(index + k * step, n_steps - 1)])
    return np.concatenate(blocks, axis=1)
