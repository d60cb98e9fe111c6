"""The service's core: the component protocol, the context components share, queries, errors.

Every component (recorder, library, learner, executor) depends on this module only, and this
module imports no component: the node (:mod:`.service`) receives its component factories from its
caller, so there is no edge back from the core to what plugs into it.

Component protocol::

    class MyComponent:
        name = "mine"
        def start(self, ctx: ServiceContext) -> None: ...   # declare queryables, start threads
        def close(self) -> None: ...                         # stop threads; quick (< 0.5 s)
        # optional:
        def contribute_status(self, status: pb.ServiceStatus) -> None: ...

Declare Zenoh entities through the context (``ctx.declare_queryable``,
``ctx.declare_subscriber``, ``ctx.declare_publisher``): the context undeclares them after the
components are closed; a subscriber's callback runs on a thread of its own that never holds up
Zenoh (:mod:`.streams`). ``ctx.declare_queryable`` wraps the handler so that it never crashes a
Zenoh callback: see :class:`Request`.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar, runtime_checkable

import zenoh
from google.protobuf.message import Message

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import Keys
from skillcell.service.node.config import Config
from skillcell.service.node.events import EventPublisher, RateLimiter
from skillcell.service.node.streams import Stream
from skillcell.service.runtime.scheduling import CpuReservation
from skillcell.service.storage.store import Store

log = logging.getLogger("skillcell")

M = TypeVar("M", bound=Message)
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
    """Raised by a handler to send an :class:`skillcell.proto.skillcell_pb2.ErrorReply` with
    ``code``."""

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
    else the ``?encoding=json|protobuf`` selector parameter, else protobuf. A payload without
    an encoding (what generic tools such as zenoh-cli send) is read in the selector's format
    when it names one (``?encoding=json``), else as protobuf; an error to a request that names
    no encoding at all goes out as JSON, readable as text. ``reply`` and ``error`` send the
    single reply and finalize the query; a handler that answers later (from another thread)
    calls :meth:`defer` first and keeps the Request. Each error reply sent is counted in
    ``counters`` by its code (``error_replies_BAD_REQUEST``...: status shows every refusal).
    """

    def __init__(
        self, query: zenoh.Query, reply_key: str | None = None, counters: Counters | None = None
    ) -> None:
        self._query = query
        self._counters = counters
        self.key = str(query.key_expr)
        # Replies go out on the queryable's own key when it is concrete: a fleet-wide query
        # (``skillcell/*/skills``) then gets one reply per cell, each on its cell's key (on the
        # query's wildcard key, Zenoh's consolidation would keep one of them).
        self.reply_key = reply_key or self.key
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
        # No payload encoding and no selector parameter: a generic tool that reads text.
        self.error_format = (
            codec.WireFormat.JSON
            if codec.is_unspecified(self.encoding) and "encoding" not in self.parameters
            else self.format
        )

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
        encoding = self.encoding
        if codec.is_unspecified(encoding) and self.format is codec.WireFormat.JSON:
            encoding = codec.JSON  # an encoding-less payload, ?encoding=json
        try:
            return codec.decode(self.payload, encoding, message_type)
        except codec.CodecError as exc:
            hint = ""
            if codec.is_unspecified(encoding) and self.payload.lstrip()[:1] in (b"{", b"["):
                hint = " (a JSON payload needs the encoding application/json or ?encoding=json)"
            raise bad_request(f"{exc}{hint}") from exc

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
        self._send(lambda: self._query.reply(self.reply_key, payload, encoding=encoding))

    def reply_bytes(self, payload: bytes, encoding: str) -> None:
        """A reply that is no message (an exported file), with its own encoding."""
        self._send(lambda: self._query.reply(self.key, payload, encoding=encoding))

    def error(self, code: int, message: str, **details: object) -> None:
        err = pb.ErrorReply(code=code, message=message, key=self.key)
        for k, v in details.items():
            err.details[k] = str(v)
        payload, encoding = codec.encode(err, self.error_format)
        self._send(
            lambda: self._query.reply_err(payload, encoding=encoding),
            counted=f"error_replies_{pb.ErrorReply.Code.Name(code)}",
        )

    def ignore(self) -> None:
        """Finalize without a reply (the query is not for this queryable)."""
        self._send(lambda: None)

    def _send(self, action: Callable[[], None], counted: str = "") -> None:
        with self._lock:
            if self.answered:
                return
            self.answered = True
            # Counted before it goes: a status query right after the reply sees it.
            counters = self._counters if counted else None
            if counters is not None:
                counters.add(counted)
            try:
                action()
            except zenoh.ZError as exc:  # the querier went away or the session closes
                log.debug("reply to %s not sent: %s", self.key, exc)
                if counters is not None:
                    counters.add(counted, -1)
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


class InUse:
    """Thread-safe multiset of things a component is using now (a skill version under
    execution, a demo being learned from), that another must not delete under it; each hold
    names its holder ("the running learn of paint") for the refusal."""

    def __init__(self) -> None:
        self._held: dict[object, list[str]] = {}
        self._lock = threading.Lock()

    def hold(self, item: object, holder: str = "") -> None:
        with self._lock:
            self._held.setdefault(item, []).append(holder)

    def release(self, item: object, holder: str = "") -> None:
        with self._lock:
            holders = self._held.get(item, [])
            if holder in holders:
                holders.remove(holder)
            elif holders:
                holders.pop()
            if not holders:
                self._held.pop(item, None)

    def holders(self, item: object) -> list[str]:
        """Who holds ``item`` now (empty: nobody, or holders that gave no name)."""
        with self._lock:
            return [h for h in self._held.get(item, []) if h]

    def __contains__(self, item: object) -> bool:
        with self._lock:
            return item in self._held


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
    # Skill versions being executed: the library refuses to delete them.
    skills_in_use: InUse = field(default_factory=InUse)
    # Demos a learn job is reading: the library refuses to delete them.
    demos_in_use: InUse = field(default_factory=InUse)
    _declared: list[Any] = field(default_factory=list)
    _stream_errors: RateLimiter = field(default_factory=RateLimiter)

    def declare_queryable(self, key: str, handler: Handler, *, source: str) -> Any:
        """Declare a queryable whose handler can never crash the callback.

        ``handler(request)`` returns the reply message, or None after answering (or deferring)
        itself; it raises :class:`ServiceError` for a clear error reply. Any other exception
        becomes an INTERNAL error reply and an error Event.
        """
        concrete = "*" not in key and "$" not in key
        guarded = self.guard(handler, source=source, reply_key=key if concrete else None)
        queryable = self.session.declare_queryable(key, guarded)
        self._declared.append(queryable)
        return queryable

    def guard(
        self, handler: Handler, *, source: str, reply_key: str | None = None
    ) -> Callable[[zenoh.Query], None]:
        def callback(query: zenoh.Query) -> None:
            request: Request | None = None
            key = "?"
            try:
                key = str(query.key_expr)
                request = Request(query, reply_key, self.counters)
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
                message = self.hide_paths(f"internal error: {type(exc).__name__}: {exc}")
                log.exception("query %s failed", key)
                self.events.error(source, "query.internal_error", message, key=key)
                if request is not None:
                    request.error(pb.ErrorReply.INTERNAL, message)
            finally:
                if request is not None and not request.deferred:
                    request.ignore()  # finalize: no-op when already answered

        return callback

    def hide_paths(self, text: str) -> str:
        """``text`` for a reply, an Event or status, the data folder as ``<data>``
        (:meth:`~skillcell.service.node.config.Config.hide_paths`)."""
        return self.config.hide_paths(text)

    def declare_subscriber(
        self,
        key: str,
        handler: Any,
        *,
        source: str = "service",
        channel: Any = None,
        name: str = "",
    ) -> Any:
        """A subscriber, undeclared with the rest.

        ``handler`` a zenoh channel: the subscriber, for the caller to drain. A callable: a
        :class:`~skillcell.service.node.streams.Stream`, the callable on a thread of its own fed
        by a ring channel, so that it never holds up Zenoh's receiving thread, which routes the
        same samples on to the service's clients; an exception of it is logged and published
        as an ERROR Event (``<source>.internal_error``, at most one a second). ``channel``
        replaces the ring for a callable (a ``FifoChannel``: back-pressure, nothing dropped);
        ``name`` names its thread (default ``<source>:<last key chunk>``).
        """
        if callable(handler):
            name = name or f"{source}:{key.rsplit('/', 1)[-1]}"
            subscriber: Any = Stream(
                self.session,
                key,
                handler,
                name=name,
                channel=channel,
                on_error=self._stream_failed(source),
            )
        else:
            subscriber = self.session.declare_subscriber(key, handler)
        self._declared.append(subscriber)
        return subscriber

    def _stream_failed(self, source: str) -> Callable[[Exception], None]:
        def report(error: Exception) -> None:
            allowed, held = self._stream_errors.allow(source)
            if allowed:
                self.events.error(
                    source,
                    f"{source}.internal_error",
                    self.hide_paths(f"{type(error).__name__}: {error}"),
                    not_reported_since_last=held,
                )

        return report

    def declare_publisher(self, key: str, **options: Any) -> Any:
        publisher = self.session.declare_publisher(key, **options)
        self._declared.append(publisher)
        return publisher

    def undeclare_all(self) -> None:
        while self._declared:
            entity = self._declared.pop()
            with contextlib.suppress(zenoh.ZError):
                entity.undeclare()
