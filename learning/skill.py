"""What learning produces: the generalized trajectory and the report of how it was learned."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class ProcessProfile:
    """The learned process signal along a trajectory (:mod:`skillcell.learning.process`).

    Parameters
    ----------
    switch_times : array, shape (n_switches,)
        Switching times on the trajectory's time line (s), increasing, alternating on / off.
    switch_on : array of bool, shape (n_switches,)
        True where the process switches on.
    level : array, shape (n_steps,)
        The level (0..1) at each trajectory sample; 0 where off.
    switch_path : array, shape (n_switches,)
        The switches' distances along the path from its start (m).
    spread : array, shape (n_switches,)
        Standard deviation across demonstrations of each switch along the path (m).
    n_demos : array of int, shape (n_switches,)
        Demonstrations that have each switch.
    n_signal_demos : int
        Demonstrations that carried a process signal.
    """

    switch_times: np.ndarray
    switch_on: np.ndarray
    level: np.ndarray
    switch_path: np.ndarray
    spread: np.ndarray
    n_demos: np.ndarray
    n_signal_demos: int

    def on_at(self, times: np.ndarray) -> np.ndarray:
        """The process state (bool) at ``times`` (any shape): the last switch before each.

        Before the first switch the state is the opposite of that switch (off before an "on").
        """
        times = np.asarray(times, dtype=float)
        if not self.switch_times.size:
            return np.zeros(times.shape, dtype=bool)
        k = np.searchsorted(self.switch_times, times, side="right") - 1
        initial = not bool(self.switch_on[0])
        return np.where(k < 0, initial, self.switch_on[np.maximum(k, 0)])

    def as_arrays(self) -> dict[str, np.ndarray]:
        """Named arrays (for an ``.npz`` and the store)."""
        return {
            "switch_times": self.switch_times,
            "switch_on": self.switch_on.astype(bool),
            "level": self.level,
            "switch_path": self.switch_path,
            "spread": self.spread,
            "n_demos": self.n_demos.astype(np.int64),
            "n_signal_demos": np.array(self.n_signal_demos, dtype=np.int64),
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> ProcessProfile:
        """The inverse of :meth:`as_arrays`."""
        return cls(
            switch_times=np.asarray(arrays["switch_times"], dtype=float),
            switch_on=np.asarray(arrays["switch_on"], dtype=bool),
            level=np.asarray(arrays["level"], dtype=float),
            switch_path=np.asarray(arrays["switch_path"], dtype=float),
            spread=np.asarray(arrays["spread"], dtype=float),
            n_demos=np.asarray(arrays["n_demos"], dtype=int),
            n_signal_demos=int(arrays["n_signal_demos"]),
        )


@dataclass(frozen=True, eq=False)
class GeneralizedTrajectory:
    """The learned tool trajectory, on the reference demonstration's time line.

    Parameters
    ----------
    times : array, shape (n_steps,)
        Seconds from the start, sampled at the demonstrations' rate.
    positions : array, shape (n_steps, 3)
        Tool positions in metres, tracker frame.
    orientations : array, shape (n_steps, 4) or None
        Unit quaternions (x, y, z, w), when the demonstrations had orientations.
    keypoint_times : array, shape (n_keypoints,)
        Times of the generalized key points (mean warped time per key point).
    keypoint_positions : array, shape (n_keypoints, 3)
        The generalized trajectory evaluated at the key-point times.
    process : ProcessProfile or None
        The learned process signal, when the demonstrations carried one.
    """

    times: np.ndarray
    positions: np.ndarray
    orientations: np.ndarray | None
    keypoint_times: np.ndarray
    keypoint_positions: np.ndarray
    process: ProcessProfile | None = None

    def path_length(self) -> np.ndarray:
        """Distance along the path from its start at each sample (m), shape (n_steps,)."""
        steps = np.linalg.norm(np.diff(np.asarray(self.positions, dtype=float), axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(steps)])

    @classmethod
    def from_path(
        cls, times: np.ndarray, positions: np.ndarray, orientations: np.ndarray | None = None
    ) -> GeneralizedTrajectory:
        """A trajectory that is a given path (e.g. a synthetic task's intended one), its two
        ends the only key points.

        Parameters
        ----------
        times : array, shape (n_steps,)
        positions : array, shape (n_steps, 3)
        orientations : array, shape (n_steps, 4), optional
        """
        times = np.asarray(times, dtype=float)
        positions = np.asarray(positions, dtype=float)
        return cls(times, positions, orientations, times[[0, -1]], positions[[0, -1]])


@dataclass(frozen=True)
class FeatureSetScore:
    """Leave-one-out classification rates of one model, per demonstration (fractions 0..1)."""

    per_demo: tuple[float, ...]

    @property
    def mean(self) -> float:
        return float(np.mean(self.per_demo))

    @property
    def std(self) -> float:
        return float(np.std(self.per_demo))


@dataclass(frozen=True)
class ExcludedDemo:
    """A demonstration left out of learning because it disagrees with the others.

    Attributes
    ----------
    index : int
        Position in the demonstrations given to :func:`~skillcell.learning.learn_skill`.
    name : str
        Its name (``#index`` when it had none).
    distance : float
        DTW cost per aligned pair to the medoid demonstration (normalized features).
    reason : str
        Why, in words, with the figures.
    """

    index: int
    name: str
    distance: float
    reason: str


@dataclass(frozen=True)
class ProcessSwitch:
    """One consensus switching point of the process signal, in a :class:`LearnReport`.

    Attributes
    ----------
    on : bool
        Switches on (True) or off.
    time : float
        Seconds on the trajectory's time line.
    path_mm : float
        Millimetres along the generalized path from its start.
    spread_mm : float
        Standard deviation across demonstrations of their switch along the path (mm).
    n_demos : int
        Demonstrations that have this switch.
    """

    on: bool
    time: float
    path_mm: float
    spread_mm: float
    n_demos: int


@dataclass(frozen=True)
class LearnReport:
    """How a skill was learned: scores, key points, timings.

    The per-demonstration fields (``crf.per_demo``, ``hmm.per_demo``, ``keypoint_times``,
    ``reference_demo``) follow the demonstrations learned from, ``used_demos``, in order.

    Attributes
    ----------
    features : str
        Observed feature set, e.g. ``"pos,vel"``.
    n_demos : int
        Number of demonstrations used.
    n_keypoints : int
        Initial key points per demonstration (common transitions + first + last).
    n_states : int
        Hidden states of the CRF (``n_keypoints - 1``).
    crf : FeatureSetScore
        CRF leave-one-out classification rate per demonstration.
    hmm : FeatureSetScore or None
        HMM baseline classification rate per demonstration, when it was run.
    reference_demo : int
        Which of the used demonstrations the generalization starts from: the DTW medoid on
        positions (``generalization="paper"``: the highest CRF CR).
    keypoint_times : tuple of tuple of float
        Per demonstration, the times (s, own time line) of its CRF key points.
    seconds : dict of str to float
        Wall time per step (``"quantization"``, ``"keypoints"``, ``"crf"``, ``"hmm"``,
        ``"dtw"``, ``"generalization"``, ``"total"``).
    warnings : tuple of str
        Things the user should know (dropped constant features, slow folds...).
    used_demos : tuple of int
        Indices, in the demonstrations given, of those learned from (empty in reports made
        before the field existed: all of them).
    excluded_demos : tuple of ExcludedDemo
        The demonstrations left out as outliers, with the reason.
    n_clusters : int
        LBG clusters of the initial key points (chosen from the data unless configured).
    placed_keypoints : int
        Initial key points placed by DTW in demonstrations that lacked the transition.
    process_switches : tuple of ProcessSwitch
        The learned process signal's switching points (empty: learned without one).
    process_demos : int
        Demonstrations that carried a process signal.
    """

    features: str
    n_demos: int
    n_keypoints: int
    n_states: int
    crf: FeatureSetScore
    hmm: FeatureSetScore | None
    reference_demo: int
    keypoint_times: tuple[tuple[float, ...], ...]
    seconds: dict[str, float] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    used_demos: tuple[int, ...] = ()
    excluded_demos: tuple[ExcludedDemo, ...] = ()
    n_clusters: int = 0
    placed_keypoints: int = 0
    process_switches: tuple[ProcessSwitch, ...] = ()
    process_demos: int = 0

    @property
    def process_spread_mm(self) -> float:
        """The largest switch spread across demonstrations (mm; 0 without a signal)."""
        return max((s.spread_mm for s in self.process_switches), default=0.0)

    @property
    def learned_from(self) -> tuple[int, ...]:
        """``used_demos``, or all ``n_demos`` for a report made before that field existed."""
        return self.used_demos or tuple(range(self.n_demos))


@dataclass(frozen=True, eq=False)
class Skill:
    """A learned skill: the trajectory to reproduce and the report."""

    trajectory: GeneralizedTrajectory
    report: LearnReport
