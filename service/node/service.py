"""The service node: one Zenoh session, the components its caller lists, until SIGINT/SIGTERM.

A :class:`Service` opens the session (in a ``with`` block), builds the
:class:`~skillcell.service.node.context.ServiceContext`, starts the components made by the
factories it was given, in order (``skillcell serve`` passes
:data:`skillcell.service.node.components.COMPONENTS`; tests pass their own), answers
``<prefix>/status`` and runs until :meth:`Service.request_stop`, then closes the components in
reverse order. The component protocol, the context and the query helpers are in
:mod:`skillcell.service.node.context`.
"""

from __future__ import annotations

import logging
import signal
import socket
import sqlite3
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import zenoh
from google.protobuf.message import Message

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.node.config import Config
from skillcell.service.node.context import (
    Component,
    ComponentFactory,
    Handler,
    Request,
    ServiceContext,
)
from skillcell.service.node.events import EventPublisher
from skillcell.service.node.zenoh_config import endpoints_of, exposure_warning, service_config
from skillcell.service.runtime.scheduling import CpuReservation, realtime_zenoh_threads
from skillcell.service.storage.store import Store
from skillcell.service.version import package_version

log = logging.getLogger("skillcell")

# ------------------------------------------------------------------------------------ service


class StartupError(RuntimeError):
    """The service cannot start (port taken, bad Zenoh config...): message for stderr."""


class Service:
    """Opens the session, starts the components, runs until stopped.

    Parameters
    ----------
    config : Config
    factories : sequence of callables ``() -> Component``
        The components to start, in order (closed in reverse); ``skillcell serve`` passes
        :data:`skillcell.service.node.components.COMPONENTS`.
    listen, connect : list of str, optional
        Zenoh endpoints replacing the configured ones (command line).
    """

    def __init__(
        self,
        config: Config,
        *,
        factories: Sequence[ComponentFactory],
        listen: list[str] | None = None,
        connect: list[str] | None = None,
    ) -> None:
        self.config = config
        self.listen_override = listen
        self.connect_override = connect
        self._factories = list(factories)
        self.stop_requested = threading.Event()
        self.components: list[Component] = []

    def request_stop(self, *_args: object) -> None:
        self.stop_requested.set()

    def install_signal_handlers(self) -> None:
        """SIGINT, SIGTERM and SIGHUP (a closed terminal) end the service in order: the
        components close (the executor stops a moving robot jerk-limited and ends the control
        process, the learner its workers, the preview its server)."""
        for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(signum, self.request_stop)

    def run(self, ready: Callable[[ServiceContext], None] | None = None) -> int:
        """Serve until :meth:`request_stop`; return an exit status."""
        keys = self.config.keys
        data_dir = self.config.data_dir
        store = self._open_store(data_dir)
        try:
            interrupted = store.recover_interrupted()
        except sqlite3.Error as exc:
            store.close()
            raise StartupError(f"cannot use the store in {data_dir}: {exc}") from exc
        conf = service_config(
            self.config.zenoh, listen=self.listen_override, connect=self.connect_override
        )
        try:
            session = zenoh.open(conf)
        except zenoh.ZError as exc:
            store.close()
            raise StartupError(f"cannot open the Zenoh session: {exc}") from exc
        with session:
            events = EventPublisher(session, keys.events)
            ctx = ServiceContext(
                session=session,
                config=self.config,
                keys=keys,
                store=store,
                events=events,
                listen_endpoints=endpoints_of(conf, "listen"),
                cpu_reservation=CpuReservation(self.config.learner.reserved_cpus),
            )
            token = session.liveliness().declare_token(keys.alive_service)
            try:
                self._start_components(ctx)
                ctx.declare_queryable(keys.status, self._status_handler(ctx, conf), source="node")
                for demo_id in interrupted:
                    events.warning(
                        "node",
                        "demo.incomplete",
                        f"demo {demo_id} was recording when the service stopped; marked incomplete",
                        demo_id=demo_id,
                    )
                self._check_connect(ctx, conf)
                priority = self.config.robot.realtime_priority
                # The setpoints pass through this session's threads: real-time like the loops.
                zenoh_scheduler = realtime_zenoh_threads(priority).label
                events.info(
                    "node",
                    "service.started",
                    f"serving {keys.prefix} on {', '.join(endpoints_of(conf, 'listen')) or '-'}",
                    zid=str(session.zid()),
                    data_dir=self.config.shown_data_dir,
                    zenoh_scheduler=zenoh_scheduler,
                )
                exposed = exposure_warning(conf)
                if exposed:
                    events.warning("node", "service.unprotected", exposed)
                if ready is not None:
                    ready(ctx)
                while not self.stop_requested.wait(1.0):
                    realtime_zenoh_threads(priority)  # the runtime starts threads as links come up
                events.info("node", "service.stopping", "shutting down")
            finally:
                ctx.shutting_down.set()
                for component in reversed(self.components):
                    try:
                        component.close()
                    except Exception:  # close the others anyway
                        log.exception("closing %s failed", getattr(component, "name", component))
                ctx.undeclare_all()
                token.undeclare()
                events.close()
                store.close()
        return 0

    @staticmethod
    def _open_store(data_dir: Path) -> Store:
        """The store in ``data_dir``; StartupError (a message, no traceback) if unusable."""
        try:
            data_dir.mkdir(parents=True, exist_ok=True)
            return Store(data_dir / "skillcell.sqlite")
        except (OSError, sqlite3.Error) as exc:
            raise StartupError(f"cannot use the data folder {data_dir}: {exc}") from exc

    def _start_components(self, ctx: ServiceContext) -> None:
        for factory in self._factories:
            component = factory()
            component.start(ctx)
            self.components.append(component)

    def _check_connect(self, ctx: ServiceContext, conf: zenoh.Config) -> None:
        """In peer mode ``zenoh.open`` succeeds with no link: name every connect endpoint that
        has no link after the timeout (bad certificate, wrong port), not only the all-down case."""
        endpoints = endpoints_of(conf, "connect")
        if not endpoints:
            return
        deadline = time.monotonic() + self.config.zenoh.connect_timeout_s
        wanted = {ep: _locator_key(ep) for ep in endpoints}  # resolve host names once
        down = endpoints
        while True:
            linked = [_locator_key(str(link.dst)) for link in ctx.session.info.links()]
            down = [ep for ep, key in wanted.items() if not _endpoint_linked(key, linked)]
            if not down or time.monotonic() >= deadline:
                break
            time.sleep(0.05)
        if not down:
            return
        message = (
            f"no link to {', '.join(down)} after {self.config.zenoh.connect_timeout_s:g} s "
            f"(still retrying; {len(endpoints) - len(down)} of {len(endpoints)} connect "
            "endpoints up)"
        )
        print(f"skillcell serve: warning: {message}", file=sys.stderr)
        ctx.events.warning("node", "zenoh.connect_failed", message, endpoints=", ".join(down))

    def _status_handler(self, ctx: ServiceContext, conf: zenoh.Config) -> Handler:
        def handle(request: Request) -> Message:
            return self.status(ctx, conf)

        return handle

    def status(self, ctx: ServiceContext, conf: zenoh.Config) -> pb.ServiceStatus:
        info = ctx.session.info
        n_demos, n_skills = ctx.store.counts()
        status = pb.ServiceStatus(
            cell=self.config.service.cell,
            prefix=ctx.keys.prefix,
            version=package_version(),
            zid=str(info.zid()),
            started=ctx.started,
            uptime=time.time() - ctx.started,
            data_dir=self.config.shown_data_dir,
            listen=endpoints_of(conf, "listen"),
            connect=endpoints_of(conf, "connect"),
            peers=[str(z) for z in info.peers_zid()],
            routers=[str(z) for z in info.routers_zid()],
            n_demos=n_demos,
            n_skills=n_skills,
        )
        for name, value in ctx.counters.snapshot().items():
            status.counters[name] = value
        exposed = exposure_warning(conf)
        if exposed:
            status.components.add(name="security").details["warning"] = exposed
        for component in self.components:
            contribute = getattr(component, "contribute_status", None)
            if contribute is not None:
                contribute(status)
            elif not any(c.name == component.name for c in status.components):
                status.components.add(name=component.name)
        return status


def _locator_key(locator: str) -> tuple[str, set[str], str]:
    """(protocol, resolved host addresses, port) of ``proto/host:port[?...][#...]``."""
    proto, _, rest = locator.partition("/")
    address = rest.split("?", 1)[0].split("#", 1)[0]
    host, _, port = address.rpartition(":")
    host = host.strip("[]")
    try:
        hosts = {info[4][0] for info in socket.getaddrinfo(host, None)}
    except (OSError, UnicodeError):
        hosts = set()
    return proto, hosts | {host}, port


def _endpoint_linked(
    endpoint: tuple[str, set[str], str], linked: list[tuple[str, set[str], str]]
) -> bool:
    proto, hosts, port = endpoint
    return any(
        proto == l_proto and port == l_port and hosts & l_hosts
        for l_proto, l_hosts, l_port in linked
    )
