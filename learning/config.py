"""Settings of the learning pipeline, with the paper's presets per task."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from skillcell.learning.features import parse_feature_groups

# Leave-one-out needs at least two training demos per fold.
MIN_DEMOS = 3


@dataclass(frozen=True)
class LearnConfig:
    """Everything :func:`skillcell.learning.pipeline.learn_skill` can be told.

    Attributes
    ----------
    features : str
        Observed feature groups, comma separated: ``"pos"``, ``"vel"``, ``"orient"`` (twist of
        the tool about its own axis), e.g. ``"pos,vel"``; ``"all"`` = ``"pos,vel,orient"``.
    n_symbols : int
        LBG symbols per observed feature (paper: 32 painting, 16 peening).
    n_keypoint_clusters : int or None
        LBG clusters of [x, y, z, vx, vy, vz] for the initial key points (paper: 32 painting,
        4 peening); None (default) chooses the count from the data
        (:class:`~skillcell.learning.keypoints.InitialKeyPoints`).
    min_dwell_s : float
        Cluster-label runs shorter than this are merged into the preceding run before the
        transitions are read off (tracker noise makes labels flicker at cluster borders).
    screen_outliers : bool
        Leave out demonstrations whose path disagrees with the others' (another task, a
        botched attempt, strokes left out or drawn twice) and name them in the report
        (:mod:`skillcell.learning.outliers`).
    keypoint_time_band : float
        Two demos' transition events may only be matched when their normalized times (t / T)
        differ by at most this fraction.
    velocity_window_s : float
        Savitzky–Golay window for velocities from positions.
    context : int
        Neighbouring-sample symbol columns: symbols of o_{t-k} and o_{t+k} for k = 1..context
        (0 = the paper's plain symbols).
    context_step : int
        Samples between neighbouring observations used as context (k × step).
    continuous : bool
        Add the normalized features as continuous CRF state features (Vail et al.). On by
        default: the continuous position pins the progress through a repetitive motion, where
        an unseen state–symbol pair only weighs 0 for the CRF (the HMM's emission probability
        for it is near 0). Seed 0, pos+vel, leave-one-out CR: painting 95.8 → 96.5 %,
        peening 96.9 → 98.5 % (with l2 = 1 the plain CRF lost track of the peening strokes in
        some demos, 74 % → 97.6 %), at about 1.5–4× the CRF training time. Neighbouring-sample
        symbols (``context=1``) gave less (96.2 / 97.2 %) at more cost, so they stay off.
    observation_transitions : bool
        Observation-dependent CRF transition features.
    l2 : float or None
        L2 strength of the CRF; None = the CRF's default.
    crf_max_iter : int
        L-BFGS iteration cap.
    decode : {"marginal", "viterbi"}
        Labeling by maximal marginals (paper) or Viterbi.
    run_hmm : bool
        Also run the HMM baseline (leave-one-out) for comparison.
    n_jobs : int
        Threads for the leave-one-out folds.
    dtw_band : float or None
        Sakoe–Chiba band as a fraction of the longer sequence; None = unconstrained.
    warp_smoothing_s : float
        Gaussian smoothing (s) of the averaged time line (``"barycenter"``), or of each DTW
        warp before key points are placed on the reference time line (``"paper"``;
        :func:`skillcell.learning.dtw.smooth_warp`); 0 keeps DTW's staircase.
    rest_at_ends : bool
        The generalized trajectory starts and ends at rest, as the demonstrations do.
    generalization : {"barycenter", "paper"}
        ``"barycenter"`` (default): every sample of every demo averaged by key-point-anchored
        DBA from the DTW medoid, on the demos' median timing, then the weighted smoothing
        spline (:mod:`skillcell.learning.generalization`); ``"paper"``: the paper's spline
        through the key points (and ``points_per_segment`` points between them) warped onto
        the highest-CR demo's time line.
    anchor_keypoints : bool
        With ``generalization="barycenter"``: force the averaging's alignments through the
        demos' corresponding CRF key points. Off: on the corpus the CRF key points are not
        exact enough and anchoring on them lost (benchmarks/README.md).
    points_per_segment : int
        With ``generalization="paper"``: extra points between consecutive key points pooled
        into the spline (0 = key points only, as in the paper). They are taken at the same
        fraction of each demo's key-point segment, so they correspond across demos, and are
        weighted by their own inverse variance.
    """

    features: str = "pos,vel"
    n_symbols: int = 32
    n_keypoint_clusters: int | None = None
    min_dwell_s: float = 0.1
    screen_outliers: bool = True
    keypoint_time_band: float = 0.15
    velocity_window_s: float = 0.15
    context: int = 0
    context_step: int = 5
    continuous: bool = True
    observation_transitions: bool = False
    l2: float | None = None
    crf_max_iter: int = 200
    decode: str = "marginal"
    run_hmm: bool = True
    n_jobs: int = 2
    dtw_band: float | None = 0.2
    warp_smoothing_s: float = 0.1
    rest_at_ends: bool = True
    generalization: str = "barycenter"
    anchor_keypoints: bool = False
    points_per_segment: int = 8

    def __post_init__(self) -> None:
        # Values arrive from requests (JSON options): check types and sizes before anything uses
        # them, so that "5" features or 10**9 symbols are a clear ValueError, not a crash or an
        # allocation that takes the machine down.
        for name, kind in _FIELD_TYPES.items():
            _check_type(name, getattr(self, name), kind)
        for name, (low, high) in _RANGES.items():
            value = getattr(self, name)
            if value is not None and not low <= value <= high:
                raise ValueError(f"{name} must be in [{low:g}, {high:g}], got {value!r}")
        parse_feature_groups(self.features)
        if self.n_symbols < 2:
            raise ValueError(f"n_symbols must be at least 2, got {self.n_symbols}")
        if self.n_keypoint_clusters is not None and self.n_keypoint_clusters < 2:
            raise ValueError(
                f"n_keypoint_clusters must be at least 2, got {self.n_keypoint_clusters}"
            )
        if self.decode not in ("marginal", "viterbi"):
            raise ValueError(f"decode must be 'marginal' or 'viterbi', got {self.decode!r}")
        if self.context < 0 or self.context_step < 1:
            raise ValueError("context must be >= 0 and context_step >= 1")
        if not 0.0 < self.keypoint_time_band <= 1.0:
            raise ValueError("keypoint_time_band must be in (0, 1]")
        if self.dtw_band is not None and not 0.0 < self.dtw_band <= 1.0:
            raise ValueError("dtw_band must be in (0, 1] or None")
        if self.generalization not in ("barycenter", "paper"):
            raise ValueError(
                f"generalization must be 'barycenter' or 'paper', got {self.generalization!r}"
            )
        if self.points_per_segment < 0:
            raise ValueError("points_per_segment must be >= 0")

    @property
    def rich(self) -> bool:
        """Whether any feature beyond the paper's plain symbols is on."""
        return self.context > 0 or self.continuous or self.observation_transitions

    def with_options(self, **changes: object) -> LearnConfig:
        """A copy with some fields changed."""
        return replace(self, **changes)

    def plain(self) -> LearnConfig:
        """The paper's model: plain symbol state features and transitions only."""
        return replace(self, context=0, continuous=False, observation_transitions=False)

    @classmethod
    def for_task(cls, task: str, **changes: object) -> LearnConfig:
        """The paper's settings for ``"painting"`` or ``"peening"``, then ``changes``."""
        presets = {
            "painting": {"n_symbols": 32, "n_keypoint_clusters": 32},
            "peening": {"n_symbols": 16, "n_keypoint_clusters": 4},
        }
        if task not in presets:
            raise ValueError(f"unknown task preset {task!r}; expected painting or peening")
        return cls(**{**presets[task], **changes})


_FIELD_TYPES: dict[str, str] = {
    "features": "str",
    "decode": "str",
    "generalization": "str",
    "n_symbols": "int",
    "n_keypoint_clusters": "int?",
    "context": "int",
    "context_step": "int",
    "crf_max_iter": "int",
    "n_jobs": "int",
    "points_per_segment": "int",
    "min_dwell_s": "float",
    "keypoint_time_band": "float",
    "velocity_window_s": "float",
    "warp_smoothing_s": "float",
    "l2": "float?",
    "dtw_band": "float?",
    "continuous": "bool",
    "observation_transitions": "bool",
    "run_hmm": "bool",
    "screen_outliers": "bool",
    "anchor_keypoints": "bool",
    "rest_at_ends": "bool",
}
# Sizes far beyond any use (the paper: 16-32 symbols, 4-32 clusters) that would only exhaust
# memory or threads.
_RANGES: dict[str, tuple[float, float]] = {
    "n_symbols": (2, 1024),
    "n_keypoint_clusters": (2, 1024),
    "context": (0, 16),
    "context_step": (1, 10_000),
    "crf_max_iter": (1, 100_000),
    "n_jobs": (1, 256),
    "points_per_segment": (0, 1000),
    "min_dwell_s": (0.0, 3600.0),
    "velocity_window_s": (0.0, 3600.0),
    "warp_smoothing_s": (0.0, 60.0),
    "l2": (0.0, 1e12),
}


def _check_type(name: str, value: object, kind: str) -> None:
    if kind.endswith("?"):
        if value is None:
            return
        kind = kind[:-1]
    if kind == "str":
        ok = isinstance(value, str)
    elif kind == "bool":
        ok = isinstance(value, bool)
    elif kind == "int":
        ok = isinstance(value, int) and not isinstance(value, bool)
    else:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        if ok and not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value!r}")
    if not ok:
        raise ValueError(f"{name} must be {_TYPE_WORDS[kind]}, got {value!r}")


_TYPE_WORDS = {"str": "a string", "bool": "true or false", "int": "an integer", "float": "a number"}
