"""One finished ``skillcell demo`` run shared by the tests that check its outcome.

A demo takes ~40 s on the 2-core CI machine; the demo test, the process-signal test, the
second-run test and the live-preview test all start from a first run with the same options,
so they share this one (session-scoped: it runs once, when the first of them needs it), with
its live preview watched by headless chromium during the execution (so it needs the browser
that ``tools/test`` installs). Its data folder is read only by the tests that share it; a test
that runs the demo again copies it first.
"""

from __future__ import annotations

import pytest
from _demo_support import FinishedDemo, run_watched_demo


@pytest.fixture(scope="session")
def finished_demo(tmp_path_factory: pytest.TempPathFactory) -> FinishedDemo:
    return run_watched_demo(tmp_path_factory.mktemp("demo") / "data")
