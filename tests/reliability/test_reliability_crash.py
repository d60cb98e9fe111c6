"""SIGKILL the service at random moments (recording, learning, writing a skill, executing).

Short CI variant of ``benchmarks/crash_loop.py --runs 20``: six kills covering each moment.
After every kill: ``PRAGMA integrity_check`` is ok, every completed demo and every skill a learn
reply reported is present and identical after the restart, the interrupted recording is
``incomplete``, every served skill is whole, no learning worker or control process outlives the
service, and the simulated robot driver detected the stale setpoint stream and held.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from harness.cases import report_cases
from harness.crash import CRASH_MOMENTS, CrashLoop
from harness.processes import open_client_session
from skillcell.proto.keys import Keys
from skillcell.service.client.session import ClientError, ServiceClient

pytestmark = pytest.mark.integration

CI_MOMENTS = (*CRASH_MOMENTS, "recording", "writing_skill")


def test_six_kills_at_each_moment_lose_nothing_completed(tmp_path: Path):
    loop = CrashLoop(tmp_path, seed=7)
    try:
        for moment in CI_MOMENTS:
            loop.run(moment)
        # A last restart: the checks of the final kill.
        loop.service.start()
        with open_client_session(loop.endpoint) as session:
            client = ServiceClient(session, Keys(), timeout_s=10.0)
            loop.service.wait_ready(client)
            loop.verify(client)
    except (AssertionError, ClientError):
        print((tmp_path / "service.log").read_text()[-4000:])
        raise
    finally:
        loop.close()
    figures = loop.figures
    report_cases("crash.sigkill", figures.runs, **figures.as_dict())
    assert figures.runs == len(CI_MOMENTS)
    assert figures.integrity == ["ok"] * figures.runs
    assert figures.stale_holds + figures.rest_stops >= 1 and figures.orphans == 0
    assert figures.demos_completed >= 2 and figures.demos_interrupted >= 2
