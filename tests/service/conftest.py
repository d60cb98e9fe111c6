"""The ``running`` fixture: a Service with Recorder, Library and Learner in this process."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from harness.running import Running, running_service


@pytest.fixture
def running(tmp_path: Path) -> Iterator[Running]:
    with running_service(tmp_path) as service:
        yield service
