"""The components ``skillcell serve`` starts, in order (closed in reverse).

Each entry is a factory ``() -> Component`` (the protocol is in :mod:`skillcell.service.context`).
The node imports nothing from here: its caller hands it this list (or another one, as the tests
do). To add a component, append it here.
"""

from __future__ import annotations

from skillcell.service.calibration import Calibrator
from skillcell.service.context import ComponentFactory
from skillcell.service.executor.component import Executor
from skillcell.service.exporter import Exporter
from skillcell.service.learner import Learner
from skillcell.service.library import Library
from skillcell.service.recorder import Recorder
from skillcell.service.ros2.bridge import Ros2Bridge
from skillcell.service.skill_copy import SkillCopier

# Ros2Bridge does nothing unless [ros2] enabled; it starts after the recorder it feeds.
COMPONENTS: list[ComponentFactory] = [
    Recorder,
    Library,
    Learner,
    Calibrator,
    Executor,
    Exporter,
    Ros2Bridge,
    SkillCopier,
]
