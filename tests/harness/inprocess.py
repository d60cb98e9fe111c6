"""The real Service in a thread of this process, with a client session and an event log.

:class:`InProcessService` runs :class:`skillcell.service.node.service.Service` listening on a random
127.0.0.1 port (multicast scouting off) with a real SQLite store; :func:`loopback_config` makes
its config.
"""

from __future__ import annotations

import contextlib
import threading
import time
from pathlib import Path

import zenoh

from harness.answers import Answer, collect
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import ClientError, ServiceClient
from skillcell.service.node.config import Config
from skillcell.service.node.context import ComponentFactory, ServiceContext
from skillcell.service.node.service import Service
from skillcell.service.node.zenoh_config import client_config, free_port
from watchers import EventLog


def loopback_config(data_dir: Path, **sections: dict[str, object]) -> Config:
    """Defaults with the data folder, a random loopback port and the given section overrides."""
    config = Config()
    config.service.data_dir = str(data_dir)
    config.zenoh.listen = [f"tcp/127.0.0.1:{free_port()}"]
    config.preview.enabled = False
    for section, values in sections.items():
        target = getattr(config, section)
        for key, value in values.items():
            if not hasattr(target, key):
                raise AttributeError(f"[{section}] has no {key}")
            setattr(target, key, value)
    return config


class InProcessService:
    """The real Service in a thread, a client session on loopback, and an event log."""

    def __init__(self, config: Config, factories: list[ComponentFactory]) -> None:
        self.config = config
        self.service = Service(config, factories=factories)
        self._ready: list[ServiceContext] = []
        self._thread = threading.Thread(target=self._run, name="service-under-test", daemon=True)
        self.failure: BaseException | None = None
        self.events = EventLog()
        self._stack = contextlib.ExitStack()

    def _run(self) -> None:
        try:
            self.service.run(ready=self._ready.append)
        except BaseException as exc:  # reported by alive()
            self.failure = exc

    def __enter__(self) -> InProcessService:
        self._thread.start()
        deadline = time.monotonic() + 60
        while not self._ready and time.monotonic() < deadline:
            if self.failure is not None:
                raise RuntimeError(f"service failed to start: {self.failure!r}")
            time.sleep(0.02)
        if not self._ready:
            self.service.request_stop()
            raise RuntimeError("service did not start within 60 s")
        self.ctx = self._ready[0]
        self.session = self._stack.enter_context(
            zenoh.open(client_config(self.config.zenoh, timeout_s=5.0))
        )
        self.keys = self.ctx.keys
        self._stack.callback(
            self.session.declare_subscriber(self.keys.events, self.events.on_sample).undeclare
        )
        self.client = ServiceClient(self.session, self.keys, timeout_s=10.0)
        return self

    def __exit__(self, *exc_info: object) -> None:
        try:
            self._stack.close()
        finally:
            self.service.request_stop()
            self._thread.join(timeout=10)
        if self._thread.is_alive():
            raise RuntimeError("service did not stop within 10 s")

    @property
    def store_path(self) -> Path:
        return self.ctx.store.path

    def alive(self) -> bool:
        """Thread running and the status queryable answering."""
        if not self._thread.is_alive() or self.failure is not None:
            return False
        try:
            self.client.query(self.keys.status, pb.ServiceStatus, timeout_s=5.0)
        except ClientError:
            return False
        return True

    def get(
        self,
        selector: str,
        payload: bytes | None = None,
        encoding: str | None = None,
        timeout: float = 5.0,
    ) -> list[Answer]:
        kwargs: dict[str, object] = {}
        if payload is not None:
            kwargs["payload"] = payload
        if encoding is not None:
            kwargs["encoding"] = encoding
        return collect(self.session.get(selector, timeout=timeout, **kwargs))
