"""The components a service starts, in order (closed in reverse).

Each entry is a factory ``() -> Component`` (see the protocol in service/node.py). To add one,
append ONE line here, e.g. ``COMPONENTS.append(Executor)`` after importing it.
"""

from __future__ import annotations

from skillcell.service.executor import Executor
from skillcell.service.learner import Learner
from skillcell.service.library import Library
from skillcell.service.node import ComponentFactory
from skillcell.service.recorder import Recorder

COMPONENTS: list[ComponentFactory] = [Recorder, Library, Learner]
COMPONENTS.append(Executor)
