"""The hostile-client suite in its small form (issue 25): ``benchmarks/hostile.py --smoke``.

200 seeded hostile queries from 4 concurrent clients over all queryables of a real ``serve``,
garbage on the tracker keys, a recording fed 5 rounds of every kind of sample the recorder must
reject, and a spoofing publisher of bogus robot states at 2 kHz while the clients ask for an
execution; the real ``sim-robot`` is the driver. Every goal must hold: no INTERNAL reply, no
reply missing, no execution accepted while the spoofer spoke, no limit violation at the robot,
the stored demos and skills byte-identical, and every rejected input counted by the service:
each forged state, each error reply by code, each tracker sample (ignored or recorded) and
each rejected sample by its reason. The long form is the benchmark itself
(docs/reliability.md).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from skillcell.service.ingest.tracker_batch import REASONS, reason_text
from skillcell.service.node.config import RecorderSection

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]


def test_the_hostile_suite_meets_every_goal():
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "hostile.py"), "--smoke", "--json"],
        capture_output=True,
        text=True,
        timeout=240,
        cwd=ROOT,
    )
    assert done.stdout.strip(), done.stderr[-3000:]
    figures = json.loads(done.stdout.strip().splitlines()[-1])
    failed = [goal for goal, met in figures["goals"].items() if not met]
    assert not failed, (failed, figures)
    assert figures["replies"].get("INTERNAL", 0) == 0
    rejected = figures["tracker"]["recorded"]["counted"]
    # Every reason the recorder has (with the default limits), and the valid samples.
    limits = RecorderSection()
    reasons = {
        reason_text(code, limits.max_position_m, limits.max_gap_s)
        for code in range(1, len(REASONS))
    }
    assert set(rejected) == reasons | {"valid"}, set(rejected) ^ (reasons | {"valid"})
    assert sum(figures["refusals"]["counted"].values()) > 50, figures["refusals"]
    assert done.returncode == 0, done.stderr[-3000:]
