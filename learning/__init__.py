"""The method: learn one generalized trajectory from a few demonstrations with a linear-chain CRF.

Notation, as in the paper (Vakanski et al.) and the docstrings below: ``n`` indexes the
demonstrations ``O(n)``, ``t`` the time steps of one demonstration, ``K`` the key points and
``K - 1`` the hidden states between them; arrays are ``(n_steps, n_features)`` per demonstration.

The steps, each an estimator or a function of its own module: :class:`Demonstration` (tool poses),
features and :class:`FeatureNormalizer`, LBG vector quantization (:class:`FeatureQuantizer`),
initial key points (:class:`InitialKeyPoints`), :class:`LinearChainCRF` with leave-one-out
training (:func:`crf_leave_one_out`), the :class:`MultidimensionalHMM` baseline, multidimensional
:func:`dtw`, the weighted smoothing-spline :func:`generalize`, and the process signal's
consensus switching points (:class:`ProcessSignalGeneralizer`). :func:`learn_skill` runs them all
and returns a :class:`Skill`. numpy, scipy and numba only: no Zenoh, no robot, no files.

Names load on first use (``lazy_loader``), so importing one part does not compile the others.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "config": ["LearnConfig"],
        "corpus": ["CorpusSet", "DemoVariation", "family_names", "generate_corpus", "generate_set"],
        "crf": ["ChainData", "CurvatureMemory", "LinearChainCRF"],
        "demonstration": ["Demonstration", "InvalidDemonstrationError"],
        "dtw": ["Alignment", "aligned_rms", "dtw"],
        "features": ["FeatureNormalizer", "feature_names", "parse_feature_groups", "velocities"],
        "generalization": ["generalize", "weighted_smoothing_spline"],
        "hmm": ["MultidimensionalHMM"],
        "keypoints": ["InitialKeyPoints", "keypoints_from_labels", "labels_from_keypoints"],
        "loo": ["LeaveOneOutResult", "crf_leave_one_out", "hmm_leave_one_out"],
        "pipeline": ["Progress", "learn_skill", "validate_demos"],
        "process": ["ProcessSignalGeneralizer", "demonstration_profile"],
        "quantization": ["FeatureQuantizer", "LBGQuantizer"],
        "outliers": ["Screening", "screen_demos"],
        "skill": [
            "ExcludedDemo",
            "FeatureSetScore",
            "GeneralizedTrajectory",
            "LearnReport",
            "ProcessProfile",
            "ProcessSwitch",
            "Skill",
        ],
        "synthetic": ["SyntheticTask", "generate", "task_names"],
    },
)
