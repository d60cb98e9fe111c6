"""The skillcell service node and its component protocol.

A :class:`Service` opens one Zenoh session (in a ``with`` block), builds a
:class:`ServiceContext`, starts every component listed in ``service/components.py`` in order and
runs until SIGINT/SIGTERM, then closes them in reverse order.

Component protocol (what the recorder, library, learner and the executor implement)::

    class MyComponent:
        name = "mine"
        def start(self, ctx: ServiceContext) -> None: ...   # declare queryables, start threads
        def close(self) -> None: ...                         # stop threads; quick (< 0.5 s)
        # optional:
        def contribute_status(self, status: pb.ServiceStatus) -> None: ...

Declare Zenoh entities through the context (``ctx.declare_queryable``,
``ctx.declare_subscriber``, ``ctx.declare_publisher``): the context undeclares them after the
components are closed. ``ctx.declare_queryable`` wraps the handler so that it never crashes a
Zenoh callback: see :class:`Request`.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import socket
import sqlite3
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any, Protocol, TypeVar, runtime_checkable

import zenoh
from google.protobuf.message import Message

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import Keys
from skillcell.service.config import Config
from skillcell.service.control_loop import realtime_zenoh_threads
from skillcell.service.cpu_reservation import CpuReservation
from skillcell.service.events import EventPublisher
from skillcell.service.store import Store
from skillcell.service.zenoh_config import endpoints_of, service_config

log = logging.getLogger("skillcell")

M = TypeVar("M", bound=Message)
ErrorCode = pb.ErrorReply.Code
MAX_INTEGER = 2**63 - 1  # SQLite's INTEGER range: larger ids and versions cannot exist


# ------------------------------------------------------------------------------------ protocol


@runtime_checkable
class Component(Protocol):
    """A part of the service with a life cycle bound to the session."""

    name: str

    def start(self, ctx: ServiceContext) -> None: ...

    def close(self) -> None: ...


ComponentFactory = Callable[[], Component]


class ServiceError(Exception):
    """Raised by a handler to send an :class:`ErrorReply` with ``code``."""

    def __init__(self, code: int, message: str, **details: object) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.details = {k: str(v) for k, v in details.items()}


def bad_request(message: str, **details: object) -> ServiceError:
    return ServiceError(pb.ErrorReply.BAD_REQUEST, message, **details)


def not_found(message: str, **details: object) -> ServiceError:
    return ServiceError(pb.ErrorReply.NOT_FOUND, message, **details)


# ------------------------------------------------------------------------------------ requests


class Request:
    """One query, as handlers see it: parsed selector, request payload, reply helpers.

    The reply goes out in the request's encoding: the payload's encoding when the query has one,
    else the ``?encoding=json|protobuf`` selector parameter, else protobuf. ``reply`` and
    ``error`` send the single reply and finalize the query; a handler that answers later (from
    another thread) calls :meth:`defer` first and keeps the Request.
    """

    def __init__(self, query: zenoh.Query) -> None:
        self._query = query
        self.key = str(query.key_expr)
        self.parameters: dict[str, str] = {k: v for k, v in query.parameters}
        payload = query.payload
        self.payload: bytes = payload.to_bytes() if payload is not None else b""
        self.encoding: str = str(query.encoding) if query.encoding is not None else ""
        self.deferred = False
        self.answered = False
        self._lock = threading.Lock()
        # An unsupported encoding is reported when the handler reads the payload or replies
        # (a handler may ignore a query that is not for it); errors then go out as JSON.
        self.format_error: codec.CodecError | None = None
        try:
            self.format = self._reply_format()
        except codec.CodecError as exc:
            self.format = codec.WireFormat.JSON
            self.format_error = exc

    def _reply_format(self) -> codec.WireFormat:
        mime, _ = codec.split_encoding(self.encoding)
        if mime and mime != "zenoh/bytes":
            return codec.wire_format(self.encoding)  # CodecError for unsupported encodings
        name = self.parameters.get("encoding")
        return codec.parse_format_name(name) if name else codec.WireFormat.PROTOBUF

    @property
    def is_concrete(self) -> bool:
        """Whether the query names one key (no wildcard): required for actions."""
        return "*" not in self.key and "$" not in self.key

    def message(self, message_type: type[M]) -> M:
        """The payload as ``message_type`` (default message when empty)."""
        if self.format_error is not None:
            raise self.format_error
        try:
            return codec.decode(self.payload, self.encoding, message_type)
        except codec.CodecError as exc:
            raise bad_request(str(exc)) from exc

    def flag(self, name: str) -> bool:
        """A boolean selector parameter (``?trajectory``, ``?trajectory=true``)."""
        value = self.parameters.get(name)
        if value is None:
            return False
        lowered = value.strip().lower()
        if lowered in ("", "1", "true", "yes", "on"):
            return True
        if lowered in ("0", "false", "no", "off"):
            return False
        raise bad_request(f"selector parameter {name}={value!r} is not a boolean")

    def integer(self, name: str) -> int | None:
        """A non-negative integer selector parameter: ASCII digits only, below 2**63 (SQLite)."""
        value = self.parameters.get(name)
        if value is None or value == "":
            return None
        if value.startswith("-") and value[1:].isascii() and value[1:].isdigit():
            raise bad_request(f"selector parameter {name}={value!r} must not be negative")
        # int() would also take " 1", "1_0" and non-ASCII digits ("١"): refuse them.
        if not (value.isascii() and value.isdigit()):
            raise bad_request(f"selector parameter {name}={value!r} is not an integer")
        number = int(value)
        if number > MAX_INTEGER:
            raise bad_request(
                f"selector parameter {name}={value!r} is too large (at most {MAX_INTEGER})"
            )
        return number

    def defer(self) -> Request:
        """Keep the query open after the handler returns; answer it later."""
        self.deferred = True
        return self

    def reply(self, message: Message) -> None:
        if self.format_error is not None:
            raise self.format_error
        payload, encoding = codec.encode(message, self.format)
        self._send(lambda: self._query.reply(self.key, payload, encoding=encoding))

    def error(self, code: int, message: str, **details: object) -> None:
        err = pb.ErrorReply(code=code, message=message, key=self.key)
        for k, v in details.items():
            err.details[k] = str(v)
        payload, encoding = codec.encode(err, self.format)
        self._send(lambda: self._query.reply_err(payload, encoding=encoding))

    def ignore(self) -> None:
        """Finalize without a reply (the query is not for this queryable)."""
        self._send(lambda: None)

    def _send(self, action: Callable[[], None]) -> None:
        with self._lock:
            if self.answered:
                return
            self.answered = True
            try:
                action()
            except zenoh.ZError as exc:  # the querier went away or the session closes
                log.debug("reply to %s not sent: %s", self.key, exc)
            finally:
                with contextlib.suppress(zenoh.ZError):
                    self._query.drop()


Handler = Callable[[Request], Message | None]


# ------------------------------------------------------------------------------------ context


class Counters:
    """Thread-safe named counters reported in ServiceStatus."""

    def __init__(self) -> None:
        self._values: dict[str, int] = {}
        self._lock = threading.Lock()

    def add(self, name: str, amount: int = 1) -> None:
        with self._lock:
            self._values[name] = self._values.get(name, 0) + amount

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._values)


@dataclass
class ServiceContext:
    """Everything a component needs; shared by all components of one service."""

    session: zenoh.Session
    config: Config
    keys: Keys
    store: Store
    events: EventPublisher
    counters: Counters = field(default_factory=Counters)
    shutting_down: threading.Event = field(default_factory=threading.Event)
    started: float = field(default_factory=time.time)
    # The session's effective listen endpoints (command line, config file or section), for
    # components whose workers connect back to the service.
    listen_endpoints: list[str] = field(default_factory=list)
    # CPUs the executor keeps free of learning workers while a motion runs.
    cpu_reservation: CpuReservation = field(default_factory=lambda: CpuReservation(0))
    _declared: list[Any] = field(default_factory=list)

    def declare_queryable(self, key: str, handler: Handler, *, source: str) -> Any:
        """Declare a queryable whose handler can never crash the callback.

        ``handler(request)`` returns the reply message, or None after answering (or deferring)
        itself; it raises :class:`ServiceError` for a clear error reply. Any other exception
        becomes an INTERNAL error reply and an error Event.
        """
        guarded = self.guard(handler, source=source)
        queryable = self.session.declare_queryable(key, guarded)
        self._declared.append(queryable)
        return queryable

    def guard(self, handler: Handler, *, source: str) -> Callable[[zenoh.Query], None]:
        def callback(query: zenoh.Query) -> None:
            request: Request | None = None
            key = "?"
            try:
                key = str(query.key_expr)
                request = Request(query)
                if self.shutting_down.is_set():
                    raise ServiceError(pb.ErrorReply.UNAVAILABLE, "the service is shutting down")
                result = handler(request)
                if result is not None:
                    request.reply(result)
            except ServiceError as exc:
                self.counters.add("queries_refused")
                if request is not None:
                    request.error(exc.code, exc.message, **exc.details)
            except codec.CodecError as exc:  # unsupported encoding: Request answers in JSON
                self.counters.add("queries_refused")
                if request is not None:
                    request.error(pb.ErrorReply.BAD_REQUEST, str(exc))
                self.events.warning(source, "query.bad_encoding", str(exc), key=key)
            except Exception as exc:  # a callback must never raise
                self.counters.add("queries_failed")
                message = f"internal error: {type(exc).__name__}: {exc}"
                log.exception("query %s failed", key)
                self.events.error(source, "query.internal_error", message, key=key)
                if request is not None:
                    request.error(pb.ErrorReply.INTERNAL, message)
            finally:
                if request is not None and not request.deferred:
                    request.ignore()  # finalize: no-op when already answered

        return callback

    def declare_subscriber(self, key: str, callback: Callable[[zenoh.Sample], None]) -> Any:
        subscriber = self.session.declare_subscriber(key, callback)
        self._declared.append(subscriber)
        return subscriber

    def declare_publisher(self, key: str, **options: Any) -> Any:
        publisher = self.session.declare_publisher(key, **options)
        self._declared.append(publisher)
        return publisher

    def undeclare_all(self) -> None:
        while self._declared:
            entity = self._declared.pop()
            with contextlib.suppress(zenoh.ZError):
                entity.undeclare()


# ------------------------------------------------------------------------------------ service


def package_version() -> str:
    try:
        return metadata.version("skillcell")
    except metadata.PackageNotFoundError:
        return "0+unknown"


class StartupError(RuntimeError):
    """The service cannot start (port taken, bad Zenoh config...): message for stderr."""


class Service:
    """Opens the session, starts the components, runs until stopped."""

    def __init__(
        self,
        config: Config,
        *,
        listen: list[str] | None = None,
        connect: list[str] | None = None,
        factories: list[ComponentFactory] | None = None,
    ) -> None:
        self.config = config
        self.listen_override = listen
        self.connect_override = connect
        self._factories = factories
        self.stop_requested = threading.Event()
        self.components: list[Component] = []

    def request_stop(self, *_args: object) -> None:
        self.stop_requested.set()

    def install_signal_handlers(self) -> None:
        signal.signal(signal.SIGINT, self.request_stop)
        signal.signal(signal.SIGTERM, self.request_stop)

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
                    data_dir=str(data_dir),
                    zenoh_scheduler=zenoh_scheduler,
                )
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
        factories = self._factories
        if factories is None:
            from skillcell.service.components import COMPONENTS

            factories = list(COMPONENTS)
        for factory in factories:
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
            data_dir=str(self.config.data_dir.resolve()),
            listen=endpoints_of(conf, "listen"),
            connect=endpoints_of(conf, "connect"),
            peers=[str(z) for z in info.peers_zid()],
            routers=[str(z) for z in info.routers_zid()],
            n_demos=n_demos,
            n_skills=n_skills,
        )
        for name, value in ctx.counters.snapshot().items():
            status.counters[name] = value
        for component in self.components:
            contribute = getattr(component, "contribute_status", None)
            if contribute is not None:
                contribute(status)
            elif not any(c.name == component.name for c in status.components):
                status.components.add(name=component.name)
        return status


def details_of(mapping: Mapping[str, object]) -> dict[str, str]:
    return {str(k): str(v) for k, v in mapping.items()}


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
