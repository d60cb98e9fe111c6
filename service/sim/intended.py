"""A synthetic task's intended path as a skill, its process signal exact (benchmarks, tests).

What a perfect demonstrator would have taught: the noise-free path of
:func:`skillcell.learning.synthetic.generate` and, where the task has one (painting), its spray
trigger as the skill's process profile (:func:`skillcell.learning.process.demonstration_profile`),
so what execution does with the switches can be measured against switches known exactly.
"""

from __future__ import annotations

from skillcell.learning.demonstration import Demonstration
from skillcell.learning.process import demonstration_profile
from skillcell.learning.skill import FeatureSetScore, GeneralizedTrajectory, LearnReport, Skill
from skillcell.learning.synthetic import generate


def intended_skill(task: str = "painting", n_samples: int | None = None) -> Skill:
    """The intended path's first ``n_samples`` (all by default) as a skill.

    The report is a placeholder (one demo, two key points): nothing was learned.
    """
    intended = generate(task, n_demos=1).intended
    n = n_samples or intended.n_steps
    cut = Demonstration(
        intended.times[:n],
        intended.positions[:n],
        intended.orientations[:n],
        intended.name,
        None if intended.process_on is None else intended.process_on[:n],
        None if intended.process_level is None else intended.process_level[:n],
    )
    base = GeneralizedTrajectory.from_path(cut.times, cut.positions, cut.orientations)
    trajectory = GeneralizedTrajectory(
        base.times,
        base.positions,
        base.orientations,
        base.keypoint_times,
        base.keypoint_positions,
        demonstration_profile(cut) if cut.has_process else None,
    )
    report = LearnReport("pos,vel", 1, 2, 1, FeatureSetScore((1.0,)), None, 0, ((0.0,),))
    return Skill(trajectory, report)
