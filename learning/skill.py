"""What learning produces: the generalized trajectory and the report of how it was learned."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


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
    """

    times: np.ndarray
    positions: np.ndarray
    orientations: np.ndarray | None
    keypoint_times: np.ndarray
    keypoint_positions: np.ndarray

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

    @property
    def learned_from(self) -> tuple[int, ...]:
        """``used_demos``, or all ``n_demos`` for a report made before that field existed."""
        return self.used_demos or tuple(range(self.n_demos))


@dataclass(frozen=True, eq=False)
class Skill:
    """A learned skill: the trajectory to reproduce and the report."""

    trajectory: GeneralizedTrajectory
    report: LearnReport
