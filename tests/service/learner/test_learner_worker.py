"""The learner keeps its warmed worker process between requests and replaces a failed one."""

from __future__ import annotations

import pytest

from harness.demo_sets import store_short_demos
from harness.running import Running
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ClientError

OPTIONS = {"run_hmm": "false", "crf_max_iter": "20"}


def store_demos(cell: Running, skill: str, n: int = 4) -> None:
    store_short_demos(cell.ctx.store, skill, n)


def learner_details(cell: Running) -> dict[str, str]:
    status = cell.client.status()
    return next(dict(c.details) for c in status.components if c.name == "learner")


def test_the_worker_is_kept_between_requests(running: Running):
    store_demos(running, "wave")
    first = running.client.learn("wave", pb.LearnRequest(options=OPTIONS), timeout_s=300)
    second = running.client.learn("wave", pb.LearnRequest(options=OPTIONS), timeout_s=300)
    assert first.version == 1 and second.version == 2
    # The second request found the worker ready: no start of its own to wait for.
    assert "worker_start" in second.seconds and "imports" not in second.seconds
    assert second.seconds["cpu"] > 0
    assert learner_details(running)["idle_workers"] == "1"


def test_a_worker_that_timed_out_is_killed_and_replaced(running: Running):
    store_demos(running, "wave")
    running.ctx.config.learner.timeout_s = 0.5
    with pytest.raises(ClientError, match="timed out") as error:
        running.client.learn("wave", pb.LearnRequest(options=OPTIONS), timeout_s=60)
    assert error.value.code == pb.ErrorReply.FAILED
    running.ctx.config.learner.timeout_s = 600.0
    reply = running.client.learn("wave", pb.LearnRequest(options=OPTIONS), timeout_s=300)
    assert reply.version == 1 and reply.n_demos == 4
