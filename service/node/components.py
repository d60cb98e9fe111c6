"""The components ``skillcell serve`` starts, in order (closed in reverse).

Each entry is a factory ``() -> Component`` (the protocol is in
:mod:`skillcell.service.node.context`). The node imports nothing from here: its caller hands it
this list (or another one, as the tests do). To add a component, append it here.
"""

from __future__ import annotations

from skillcell.service.calibration.component import Calibrator
from skillcell.service.executor.component import Executor
from skillcell.service.executor.foxglove_live import FoxgloveLive
from skillcell.service.ingest.recorder import Recorder
from skillcell.service.learner.component import Learner
from skillcell.service.library.component import Library
from skillcell.service.library.export import Exporter
from skillcell.service.library.skill_copy import SkillCopier
from skillcell.service.node.context import ComponentFactory
from skillcell.service.ros2.bridge import Ros2Bridge
from skillcell.service.trackers.monitor import TrackerMonitor

# Ros2Bridge does nothing unless [ros2] enabled; it starts after the recorder it feeds.
# TrackerMonitor shows the tracker bridges (skillcell tracker) in the service's status.
# FoxgloveLive (the live view) does nothing unless [foxglove] enabled.
COMPONENTS: list[ComponentFactory] = [
    Recorder,
    Library,
    Learner,
    Calibrator,
    Executor,
    Exporter,
    Ros2Bridge,
    SkillCopier,
    TrackerMonitor,
    FoxgloveLive,
]
