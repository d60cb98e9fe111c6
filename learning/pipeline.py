"""``learn_skill``: demonstrations → generalized trajectory, with the paper's leave-one-out report.

Steps, one function each: validation (:func:`validate_demos`: only what cannot be learned is
refused), outlier screening (:func:`screen`: demonstrations that disagree with the rest are left
out and named), features and normalization, LBG symbols per feature, initial key points
``S_init`` from LBG clusters of [x, y, z, vx, vy, vz] (:func:`initial_keypoints`), CRF
leave-one-out labeling (:func:`crf_labeling`) and the HMM baseline (:func:`hmm_baseline`), then
the generalization: by default every sample of every demo averaged by DTW barycenter averaging
from the demos' DTW medoid, on their median timing, and smoothed by a cross-validated spline
(:func:`skillcell.learning.generalization.generalize`); with ``generalization="paper"`` the
paper's weighted spline through the CRF key points warped onto the highest-CR demo
(:func:`reference_times`, :func:`~skillcell.learning.generalization.generalize_keypoints`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from skillcell.learning import loo
from skillcell.learning.config import MIN_DEMOS, LearnConfig
from skillcell.learning.demonstration import Demonstration
from skillcell.learning.dtw import dtw, smooth_warp
from skillcell.learning.features import (
    FeatureNormalizer,
    add_context,
    feature_groups,
    feature_names,
    parse_feature_groups,
    raw_features,
)
from skillcell.learning.generalization import generalize, generalize_keypoints, position_medoid
from skillcell.learning.keypoints import InitialKeyPoints, keypoints_from_labels
from skillcell.learning.outliers import Screening, screen_demos
from skillcell.learning.quantization import FeatureQuantizer
from skillcell.learning.skill import (
    FeatureSetScore,
    LearnReport,
    ProcessProfile,
    ProcessSwitch,
    Skill,
)

MIN_SAMPLES = 20


@dataclass(frozen=True)
class Progress:
    """A step of :func:`learn_skill` done or under way.

    Attributes
    ----------
    stage : str
        ``"features"``, ``"screening"`` (an outlier excluded), ``"keypoints"``, ``"crf"``,
        ``"hmm"``, ``"dtw"``, ``"generalization"`` or ``"done"``.
    fold : int
        Leave-one-out folds finished so far in this stage (0 outside ``crf`` / ``hmm``).
    n_folds : int
    message : str
    """

    stage: str
    fold: int = 0
    n_folds: int = 0
    message: str = ""


@dataclass(frozen=True, eq=False)
class PreparedDemos:
    """What the models see: per demo symbols, continuous features and ``S_init``.

    Attributes
    ----------
    symbols : list of array of int, shape (n_steps, n_columns)
        LBG symbols of the observed features (plus context columns when configured).
    plain_symbols : list of array of int, shape (n_steps, n_features)
        The observed features' symbols alone (the paper's observation; the HMM's input).
    n_symbols : list of int
        Symbols per column of ``symbols``.
    continuous : list of array, shape (n_steps, n_features) or None
        Normalized observed features, when continuous CRF features are on.
    labels : list of array of int, shape (n_steps,)
        ``S_init``.
    keypoints : InitialKeyPoints
    alignment_features : list of array, shape (n_steps, n_dims)
        Normalized position and velocity, used by DTW.
    warnings : list of str
    """

    symbols: list[np.ndarray]
    plain_symbols: list[np.ndarray]
    n_symbols: list[int]
    continuous: list[np.ndarray] | None
    labels: list[np.ndarray]
    keypoints: InitialKeyPoints
    alignment_features: list[np.ndarray]
    warnings: list[str]

    @property
    def n_states(self) -> int:
        return self.keypoints.n_states

    @property
    def n_plain_symbols(self) -> list[int]:
        return self.n_symbols[: self.plain_symbols[0].shape[1]]


def validate_demos(demos: Sequence[Demonstration], config: LearnConfig) -> None:
    """Raise ValueError naming the problem when the demos cannot be learned from."""
    if len(demos) < MIN_DEMOS:
        raise ValueError(
            f"learning needs at least {MIN_DEMOS} demonstrations (leave-one-out), got {len(demos)}"
        )
    for i, demo in enumerate(demos):
        if not isinstance(demo, Demonstration):
            raise ValueError(f"item {i} is a {type(demo).__name__}, not a Demonstration")
        if demo.n_steps < MIN_SAMPLES:
            name = demo.name or f"#{i}"
            raise ValueError(
                f"demonstration {name} has {demo.n_steps} samples; at least {MIN_SAMPLES} needed"
            )
    if "orient" in parse_feature_groups(config.features):
        missing = [d.name or f"#{i}" for i, d in enumerate(demos) if d.orientations is None]
        if missing:
            raise ValueError(
                f"features {config.features!r} need orientations; missing in {', '.join(missing)}"
            )


def prepare(demos: Sequence[Demonstration], config: LearnConfig) -> PreparedDemos:
    """Features, symbols and initial key-point labels of the demos (no model fitted)."""
    validate_demos(demos, config)
    warnings: list[str] = []
    groups = parse_feature_groups(config.features)
    observed, kept_names = _normalized(demos, groups, config, warnings)
    quantizer = FeatureQuantizer(config.n_symbols).fit(observed)
    plain = quantizer.transform(observed)
    for name, count in zip(kept_names, quantizer.n_symbols_, strict=True):
        if count < config.n_symbols:
            warnings.append(f"{name} has only {count} distinct LBG symbols of {config.n_symbols}")
    symbols = [add_context(s, config.context, config.context_step) for s in plain]
    n_symbols = list(quantizer.n_symbols_) * (1 + 2 * config.context)
    # Key points always come from position and velocity (paper), whatever is observed.
    if groups == ("pos", "vel"):
        alignment = observed
    else:
        alignment, _ = _normalized(demos, ("pos", "vel"), config, [])
    detector = initial_keypoints(demos, alignment, config, warnings)
    return PreparedDemos(
        symbols=symbols,
        plain_symbols=plain,
        n_symbols=n_symbols,
        continuous=observed if config.continuous else None,
        labels=detector.labels_,
        keypoints=detector,
        alignment_features=alignment,
        warnings=warnings,
    )


def screen(demos: Sequence[Demonstration], config: LearnConfig) -> Screening:
    """The outlier screening of :mod:`skillcell.learning.outliers` on the demos' path shapes
    and on where they start and end (all kept when ``config.screen_outliers`` is off)."""
    if not config.screen_outliers:
        n = len(demos)
        return Screening(np.zeros((n, n)), 0, tuple(range(n)), ())
    return screen_demos(
        [d.times for d in demos],
        [d.positions for d in demos],
        [d.name for d in demos],
        band=config.dtw_band,
        min_kept=MIN_DEMOS,
    )


def initial_keypoints(
    demos: Sequence[Demonstration],
    features: Sequence[np.ndarray],
    config: LearnConfig,
    warnings: list[str],
) -> InitialKeyPoints:
    """``S_init`` from the normalized position and velocity ``features``; never refuses (see
    :mod:`skillcell.learning.keypoints`), says in ``warnings`` what it had to do."""
    rate = float(np.median([d.sample_rate for d in demos]))
    detector = InitialKeyPoints(
        config.n_keypoint_clusters,
        min_dwell=max(1, round(config.min_dwell_s * rate)),
        time_band=config.keypoint_time_band,
        dtw_band=config.dtw_band,
    ).fit(features)
    if detector.fallback_:
        warnings.append(
            "no cluster transition recurs in most demonstrations; key points cut the motion "
            f"into {detector.n_states} segments of equal path length instead"
        )
    elif detector.placed_.any():
        names = [demos[n].name or f"#{n}" for n in np.flatnonzero(detector.placed_.any(axis=1))]
        warnings.append(
            f"{int(detector.placed_.sum())} key-point transitions missing in "
            f"{', '.join(names)} were placed by DTW alignment to the other demonstrations"
        )
    return detector


def _normalized(
    demos: Sequence[Demonstration],
    groups: Sequence[str],
    config: LearnConfig,
    warnings: list[str],
) -> tuple[list[np.ndarray], list[str]]:
    """Normalized features of the groups, and the names of the columns kept."""
    raw = raw_features(demos, groups, config.velocity_window_s)
    names = feature_names(groups)
    normalizer = FeatureNormalizer(groups=feature_groups(groups), names=names)
    normalized = normalizer.fit_transform(raw)
    warnings.extend(normalizer.warnings_)
    return normalized, [n for n, kept in zip(names, normalizer.kept_, strict=True) if kept]


def classification_rates(predicted: Sequence[np.ndarray], truth: Sequence[np.ndarray]) -> tuple:
    """CR per sequence (eq. 14): the fraction of samples labeled as ``S_init``."""
    return tuple(float(np.mean(p == t)) for p, t in zip(predicted, truth, strict=True))


class _StageClock:
    """Wall time per stage of :func:`learn_skill`, for the report."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._start = self._last = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.seconds[stage] = now - self._last
        self._last = now

    def total(self) -> dict[str, float]:
        return {**self.seconds, "total": time.perf_counter() - self._start}


def learn_skill(
    demos: Sequence[Demonstration],
    config: LearnConfig | None = None,
    progress: Callable[[Progress], None] | None = None,
) -> Skill:
    """Learn a skill from demonstrations.

    Parameters
    ----------
    demos : sequence of Demonstration
        At least 3 of one task; those that disagree with the rest are left out and named in
        the report (:func:`screen`).
    config : LearnConfig, optional
    progress : callable, optional
        Called with a :class:`Progress` at each step and after each leave-one-out fold.

    Returns
    -------
    Skill
        The generalized trajectory and the leave-one-out report.

    Raises
    ------
    ValueError
        What cannot be learned, named: too few demos, too short demos, missing orientations
        for ``orient``, no motion at all. Demonstrations that disagree with the others are
        not an error: they are left out and named in ``report.excluded_demos``.
    """
    config = config or LearnConfig()
    report = progress or (lambda _: None)
    clock = _StageClock()
    report(Progress("features", message=f"{len(demos)} demonstrations, features {config.features}"))
    validate_demos(demos, config)
    screening = screen(demos, config)
    for excluded in screening.excluded:
        report(Progress("screening", message=f"excluded {excluded.name}: {excluded.reason}"))
    demos = [demos[i] for i in screening.kept]
    data = prepare(demos, config)
    data.warnings.extend(f"excluded {e.name}: {e.reason}" for e in screening.excluded)
    clock.lap("preparation")
    report(
        Progress(
            "keypoints",
            message=f"{data.keypoints.n_keypoints} initial key points, {data.n_states} states",
        )
    )
    crf_labels, crf = crf_labeling(data, config, report)
    clock.lap("crf")
    hmm = None
    if config.run_hmm:
        hmm = hmm_baseline(data, config, report)
        clock.lap("hmm")
    keypoints = [keypoints_from_labels(labels, data.n_states) for labels in crf_labels]
    if config.generalization == "paper":
        reference = int(np.argmax(crf.per_demo))
        report(Progress("dtw", message=f"aligning to reference demonstration {reference}"))
        warped = reference_times(demos, data.alignment_features, reference, config)
        clock.lap("dtw")
        report(Progress("generalization"))
        trajectory = generalize_keypoints(
            demos,
            keypoints,
            warped,
            reference,
            points_per_segment=config.points_per_segment,
            rest_at_ends=config.rest_at_ends,
        )
    else:
        reference = position_medoid(demos)
        report(Progress("generalization", message=f"averaging from medoid demo {reference}"))
        trajectory = generalize(
            demos,
            keypoints,
            reference,
            anchor_keypoints=config.anchor_keypoints,
            time_smoothing_s=config.warp_smoothing_s,
            rest_at_ends=config.rest_at_ends,
        )
    clock.lap("generalization")
    if config.generalization == "paper" and any(d.has_process for d in demos):
        data.warnings.append(
            "the process signal is generalized only with generalization='barycenter'; "
            "learned without it"
        )
    process = trajectory.process
    learn_report = LearnReport(
        features=config.features,
        n_demos=len(demos),
        n_keypoints=data.keypoints.n_keypoints,
        n_states=data.n_states,
        crf=crf,
        hmm=hmm,
        reference_demo=reference,
        keypoint_times=tuple(
            tuple(float(d.times[k] - d.times[0]) for k in kp)
            for d, kp in zip(demos, keypoints, strict=True)
        ),
        seconds=clock.total(),
        warnings=tuple(data.warnings),
        used_demos=screening.kept,
        excluded_demos=screening.excluded,
        n_clusters=data.keypoints.n_clusters_,
        placed_keypoints=int(data.keypoints.placed_.sum()),
        process_switches=() if process is None else process_switches(process),
        process_demos=0 if process is None else process.n_signal_demos,
    )
    report(Progress("done", message=f"CRF CR {100 * crf.mean:.2f} %"))
    return Skill(trajectory=trajectory, report=learn_report)


def process_switches(process: ProcessProfile) -> tuple[ProcessSwitch, ...]:
    """The report's view of a learned process signal (mm along the path)."""
    return tuple(
        ProcessSwitch(
            on=bool(on),
            time=float(t),
            path_mm=float(s * 1e3),
            spread_mm=float(spread * 1e3),
            n_demos=int(n),
        )
        for on, t, s, spread, n in zip(
            process.switch_on,
            process.switch_times,
            process.switch_path,
            process.spread,
            process.n_demos,
            strict=True,
        )
    )


def crf_labeling(
    data: PreparedDemos, config: LearnConfig, report: Callable[[Progress], None]
) -> tuple[list[np.ndarray], FeatureSetScore]:
    """CRF leave-one-out labels of every demonstration and their CR against ``S_init``."""
    labels = loo.crf_leave_one_out(
        data.symbols,
        data.labels,
        data.n_states,
        data.n_symbols,
        continuous=data.continuous,
        n_jobs=config.n_jobs,
        progress=_fold_reporter(report, "crf", len(data.labels)),
        **crf_options(config),
    ).labels
    return labels, FeatureSetScore(classification_rates(labels, data.labels))


def hmm_baseline(
    data: PreparedDemos, config: LearnConfig, report: Callable[[Progress], None]
) -> FeatureSetScore | None:
    """The HMM's leave-one-out CR, or None (with a warning in ``data.warnings``) when it fails:
    the baseline is for comparison only."""
    try:
        labels = loo.hmm_leave_one_out(
            data.plain_symbols,
            data.labels,
            data.n_states,
            data.n_plain_symbols,
            n_jobs=config.n_jobs,
            progress=_fold_reporter(report, "hmm", len(data.labels)),
        ).labels
    except (ValueError, FloatingPointError) as exc:
        data.warnings.append(f"HMM baseline failed: {exc}")
        return None
    return FeatureSetScore(classification_rates(labels, data.labels))


def reference_times(
    demos: Sequence[Demonstration],
    features: Sequence[np.ndarray],
    reference: int,
    config: LearnConfig,
) -> list[np.ndarray]:
    """Each demo's samples placed on the reference demo's time line by DTW.

    Parameters
    ----------
    demos : sequence of Demonstration
    features : list of array, shape (n_steps, n_dims)
        What DTW aligns (normalized position and velocity).
    reference : int
    config : LearnConfig
        ``dtw_band`` and ``warp_smoothing_s``.

    Returns
    -------
    list of array, shape (n_steps,)
        Per demo, the reference time (s from its start) of every sample.
    """
    ref_demo = demos[reference]
    ref_times = ref_demo.times - ref_demo.times[0]
    rate = float(np.median([d.sample_rate for d in demos]))
    out = []
    for n, query in enumerate(features):
        if n == reference:
            out.append(ref_times)
            continue
        alignment = dtw(query, features[reference], band=config.dtw_band)
        index = smooth_warp(
            alignment.reference_index(query.shape[0]),
            ref_times.shape[0],
            sigma=config.warp_smoothing_s * rate,
        )
        out.append(np.interp(index, np.arange(ref_times.shape[0]), ref_times))
    return out


def crf_options(config: LearnConfig) -> dict[str, object]:
    """Keyword arguments for the CRF from the config."""
    options: dict[str, object] = {
        "max_iter": config.crf_max_iter,
        "observation_transitions": config.observation_transitions,
        "method": config.decode,
    }
    if config.l2 is not None:
        options["l2"] = config.l2
    return options


def _fold_reporter(
    report: Callable[[Progress], None], stage: str, n_folds: int
) -> Callable[..., None]:
    done = 0

    def on_fold(*_args: object, **_kwargs: object) -> None:
        nonlocal done
        done += 1
        report(
            Progress(stage, fold=done, n_folds=n_folds, message=f"{stage} fold {done}/{n_folds}")
        )

    return on_fold
