"""Overload, short: 20 tools at 100 Hz, 4 query threads and 3 learn requests at once, 4 s.

The assertion-bearing variant of ``benchmarks/load.py`` (no timing asserts): zero samples lost,
every query answered, one learn request learns and the others are refused BUSY, the service is
alive at the end.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from harness.cases import report_cases
from harness.load import run_load

pytestmark = pytest.mark.integration


def test_streams_queries_and_learn_requests_at_once_lose_nothing(tmp_path: Path):
    figures = run_load(tmp_path, tools=20, seconds=4.0, query_threads=4, learn_requests=3)
    report_cases("load.short", int(figures["queries"]), **figures)
    assert figures["lost"] == 0 and figures["stored"] == figures["published"] == 20 * 400
    assert figures["query_failures"] == 0, figures["first_failures"]
    assert figures["queries"] > 0
    assert figures["learn_outcomes"] == {"learned": 1, "BUSY": 2}
    assert figures["service_alive"]
