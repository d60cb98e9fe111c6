"""One Service in a thread of this process with Recorder, Library and Learner, and a client.

The ``running`` fixture of tests/service/conftest.py; the service listens on a random 127.0.0.1
port (multicast scouting off) with a real SQLite store, the client is a second session.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import zenoh

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ServiceClient
from skillcell.service.ingest.recorder import Recorder
from skillcell.service.learner.component import Learner
from skillcell.service.library.component import Library
from skillcell.service.node.config import Config
from skillcell.service.node.context import ServiceContext
from skillcell.service.node.service import Service
from skillcell.service.node.zenoh_config import client_config, free_port


class Running:
    def __init__(self, service: Service, ctx: ServiceContext, session: zenoh.Session) -> None:
        self.service = service
        self.ctx = ctx
        self.session = session
        self.client = ServiceClient(session, ctx.keys, timeout_s=5.0)
        self.json_client = ServiceClient(
            session, ctx.keys, fmt=codec.WireFormat.JSON, timeout_s=5.0
        )

    def raw(self, selector: str, payload: bytes | None = None, encoding: str | None = None):
        kwargs = {} if payload is None else {"payload": payload, "encoding": encoding}
        replies = list(self.session.get(selector, timeout=5.0, **kwargs))
        assert len(replies) == 1, f"expected one reply, got {len(replies)}"
        return replies[0]


@contextlib.contextmanager
def running_service(
    tmp_path: Path,
    factories: list | None = None,
    config: Config | None = None,
    also_listen: Sequence[str] = (),
) -> Iterator[Running]:
    """The service (Recorder, Library, Learner unless ``factories`` says otherwise), listening on
    a free loopback TCP port and on ``also_listen`` (e.g. a Unix socket for a process in a
    network namespace)."""
    config = config or Config()
    config.service.data_dir = str(tmp_path / "data")
    config.zenoh.listen = [f"tcp/127.0.0.1:{free_port()}", *also_listen]
    config.recorder.stop_grace_s = 0.3
    service = Service(config, factories=factories or [Recorder, Library, Learner])
    ready: list[ServiceContext] = []
    thread = threading.Thread(target=service.run, kwargs={"ready": ready.append}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10
    while not ready and time.monotonic() < deadline:
        time.sleep(0.02)
    assert ready, "service did not start"
    try:
        # The first endpoint only: a client told to connect to two endpoints of one peer fails
        # with exit_on_failure (zenoh 1.10: the second link to the same peer is refused).
        first = config.zenoh.listen[:1]
        with zenoh.open(client_config(config.zenoh, connect=first, timeout_s=5.0)) as session:
            yield Running(service, ready[0], session)
    finally:
        service.request_stop()
        thread.join(timeout=5)
        assert not thread.is_alive(), "service did not stop"


def error_of(reply: zenoh.Reply, fmt: codec.WireFormat = codec.WireFormat.PROTOBUF):
    assert reply.err is not None, "expected an error reply"
    encoding = str(reply.err.encoding)
    if fmt is codec.WireFormat.JSON:
        assert encoding == codec.JSON
    else:
        assert encoding == codec.encoding_for(pb.ErrorReply)
    return codec.decode(reply.err.payload.to_bytes(), encoding, pb.ErrorReply)


def publish(session: zenoh.Session, key: str, payloads: list[bytes]) -> None:
    publisher = session.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )
    for payload in payloads:
        publisher.put(payload)
    publisher.undeclare()


def sample(t: float, x: float = 0.1, **fields) -> bytes:
    message = pb.TrackerSample(time=t, position=pb.Vector3(x=x, y=0.2, z=0.3), **fields)
    return message.SerializeToString()
