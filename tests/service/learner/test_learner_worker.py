"""The learner keeps its warmed worker process between requests and replaces a failed one."""

from __future__ import annotations

import numpy as np
import pytest

from harness.demo_sets import short_task
from harness.running import Running
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ClientError
from skillcell.service.storage.samples import N_COLUMNS
from skillcell.service.storage.store import SampleBatch, SampleBlock

OPTIONS = {"run_hmm": "false", "crf_max_iter": "20"}


def store_demos(cell: Running, skill: str, n: int = 4) -> None:
    store = cell.ctx.store
    for demo in short_task("peening", n_demos=n, seed=3, n_samples=600):
        demo_id = store.create_demo(skill, "pen")
        data = np.full((demo.n_steps, N_COLUMNS), np.nan)
        data[:, 0], data[:, 1:4] = demo.times, demo.positions
        store.write_batch(SampleBatch(blocks=[SampleBlock(demo_id, 0, data)]))
        store.finish_demo(demo_id, "complete", demo.n_steps, float(data[-1, 0]), {})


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
