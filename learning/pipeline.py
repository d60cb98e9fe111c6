"""``learn_skill``: demonstrations → generalized trajectory, with the paper's leave-one-out report.

Steps (paper section 4, the method step by step): features and normalization, LBG symbols per
feature, initial key points ``S_init`` from LBG clusters of [x, y, z, vx, vy, vz], CRF
leave-one-out labeling (and the HMM baseline), the reference demo (highest CRF CR), DTW of every
demo onto it, and the weighted smoothing-spline generalization of the CRF key points.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from skillcell.learning import loo
from skillcell.learning.config import LearnConfig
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
from skillcell.learning.generalization import generalize
from skillcell.learning.keypoints import InitialKeyPoints, keypoints_from_labels
from skillcell.learning.quantization import FeatureQuantizer
from skillcell.learning.skill import FeatureSetScore, LearnReport, Skill

MIN_DEMOS = 3
MIN_SAMPLES = 20


@dataclass(frozen=True)
class Progress:
    """A step of :func:`learn_skill` done or under way.

    Attributes
    ----------
    stage : str
        ``"features"``, ``"keypoints"``, ``"crf"``, ``"hmm"``, ``"dtw"``, ``"generalization"``
        or ``"done"``.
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
    rate = float(np.median([d.sample_rate for d in demos]))
    detector = InitialKeyPoints(
        config.n_keypoint_clusters,
        min_dwell=max(1, round(config.min_dwell_s * rate)),
        time_band=config.keypoint_time_band,
    ).fit(alignment)
    if detector.n_keypoints < 3:
        raise ValueError(
            "no cluster transition occurs in the same order in all demonstrations; the demos "
            "may show different tasks (or try fewer key-point clusters)"
        )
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


def learn_skill(
    demos: Sequence[Demonstration],
    config: LearnConfig | None = None,
    progress: Callable[[Progress], None] | None = None,
) -> Skill:
    """Learn a skill from demonstrations.

    Parameters
    ----------
    demos : sequence of Demonstration
        At least 3, same task.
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
        Too few demos, too short demos, missing orientations for ``orient``, no common key
        points.
    """
    config = config or LearnConfig()
    report = progress or (lambda _: None)
    seconds: dict[str, float] = {}
    start = clock = time.perf_counter()

    def lap(stage: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        seconds[stage] = now - clock
        clock = now

    report(Progress("features", message=f"{len(demos)} demonstrations, features {config.features}"))
    data = prepare(demos, config)
    lap("preparation")
    report(
        Progress(
            "keypoints",
            message=f"{data.keypoints.n_keypoints} initial key points, {data.n_states} states",
        )
    )
    n_folds = len(demos)
    crf_labels = loo.crf_leave_one_out(
        data.symbols,
        data.labels,
        data.n_states,
        data.n_symbols,
        continuous=data.continuous,
        n_jobs=config.n_jobs,
        progress=_fold_reporter(report, "crf", n_folds),
        **crf_options(config),
    ).labels
    crf = FeatureSetScore(classification_rates(crf_labels, data.labels))
    lap("crf")
    hmm = None
    if config.run_hmm:
        # The baseline is for comparison only: its failure is reported, not fatal.
        try:
            hmm_labels = loo.hmm_leave_one_out(
                data.plain_symbols,
                data.labels,
                data.n_states,
                data.n_plain_symbols,
                n_jobs=config.n_jobs,
                progress=_fold_reporter(report, "hmm", n_folds),
            ).labels
            hmm = FeatureSetScore(classification_rates(hmm_labels, data.labels))
        except (ValueError, FloatingPointError) as exc:
            data.warnings.append(f"HMM baseline failed: {exc}")
        lap("hmm")
    reference = int(np.argmax(crf.per_demo))
    keypoints = [keypoints_from_labels(labels, data.n_states) for labels in crf_labels]
    report(Progress("dtw", message=f"aligning to reference demonstration {reference}"))
    ref_demo = demos[reference]
    ref_times = ref_demo.times - ref_demo.times[0]
    rate = float(np.median([d.sample_rate for d in demos]))
    reference_times = []
    for n, features in enumerate(data.alignment_features):
        if n == reference:
            reference_times.append(ref_times)
            continue
        alignment = dtw(features, data.alignment_features[reference], band=config.dtw_band)
        index = smooth_warp(
            alignment.reference_index(features.shape[0]),
            ref_times.shape[0],
            sigma=config.warp_smoothing_s * rate,
        )
        reference_times.append(np.interp(index, np.arange(ref_times.shape[0]), ref_times))
    lap("dtw")
    report(Progress("generalization"))
    trajectory = generalize(
        demos,
        keypoints,
        reference_times,
        reference,
        points_per_segment=config.points_per_segment,
        rest_at_ends=config.rest_at_ends,
    )
    lap("generalization")
    seconds["total"] = time.perf_counter() - start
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
        seconds=seconds,
        warnings=tuple(data.warnings),
    )
    report(Progress("done", message=f"CRF CR {100 * crf.mean:.2f} %"))
    return Skill(trajectory=trajectory, report=learn_report)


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
