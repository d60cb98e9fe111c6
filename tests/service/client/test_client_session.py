"""ServiceClient.query tells "nothing answers this key" from "it did not answer in time".

Two real Zenoh sessions on 127.0.0.1 (multicast scouting off): a peer listening like the
service, holding plain queryables, and a client session connected to it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import Keys
from skillcell.service.client.session import NO_QUERYABLE, TIMED_OUT, ClientError, ServiceClient
from skillcell.service.node.config import ZenohSection
from skillcell.service.node.zenoh_config import client_config, free_port, service_config


@pytest.fixture
def sessions() -> Iterator[tuple[zenoh.Session, ServiceClient]]:
    settings = ZenohSection(listen=[f"tcp/127.0.0.1:{free_port()}"])
    with (
        zenoh.open(service_config(settings)) as server,
        zenoh.open(client_config(settings, timeout_s=5.0)) as session,
    ):
        yield server, ServiceClient(session, Keys(), timeout_s=0.8)


def test_no_queryable_is_said_at_once(sessions):
    _, client = sessions
    began = time.monotonic()
    with pytest.raises(ClientError, match="no queryable matched") as error:
        client.status()
    assert time.monotonic() - began < 0.7, "no match must not wait for the timeout"
    assert error.value.silence == NO_QUERYABLE
    assert error.value.code == pb.ErrorReply.UNAVAILABLE


def test_a_queryable_that_does_not_answer_is_a_timeout(sessions):
    server, client = sessions
    held: list[zenoh.Query] = []
    server.declare_queryable(client.keys.status, held.append)  # takes it, never answers
    time.sleep(0.5)  # the declaration reaches the client
    began = time.monotonic()
    with pytest.raises(ClientError, match=r"within 0\.8 s: timed out") as error:
        client.status()
    assert time.monotonic() - began >= 0.7
    assert error.value.silence == TIMED_OUT
    assert error.value.code == pb.ErrorReply.UNAVAILABLE
    held.clear()


def test_retrying_until_the_service_has_started_works(sessions):
    """As the benchmarks and tests do: retry on ClientError while the service starts."""
    server, client = sessions

    def reply(query: zenoh.Query) -> None:
        payload, encoding = codec.encode(pb.ServiceStatus(cell="late"))
        query.reply(query.key_expr, payload, encoding=encoding)

    starter = threading.Timer(1.0, server.declare_queryable, (client.keys.status, reply))
    starter.start()
    silences = []
    deadline = time.monotonic() + 10
    try:
        while True:
            try:
                status = client.status()
                break
            except ClientError as error:
                silences.append(error.silence)
                assert time.monotonic() < deadline, "never answered"
                time.sleep(0.1)
    finally:
        starter.join()
    assert status.cell == "late"
    assert silences and set(silences) == {NO_QUERYABLE}
