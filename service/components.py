"""The components a service starts, in order (closed in reverse).

Each entry is a factory ``() -> Component`` (see the protocol in service/node.py). To add one,
append ONE line here, e.g. ``COMPONENTS.append(Executor)`` after importing it.
"""

from __future__ import annotations

from service.executor import Executor
from service.learner import Learner
from service.library import Library
from service.node import ComponentFactory
from service.recorder import Recorder

COMPONENTS: list[ComponentFactory] = [Recorder, Library, Learner]
COMPONENTS.append(Executor)
