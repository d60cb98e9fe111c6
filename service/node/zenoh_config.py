"""The one place that builds ``zenoh.Config`` for the service and for client commands."""

from __future__ import annotations

import ipaddress
import json
import socket
from collections.abc import Sequence
from pathlib import Path

import zenoh

from skillcell.service.node.config import ConfigError, ZenohSection


def _insert(conf: zenoh.Config, key: str, value: object) -> None:
    conf.insert_json5(key, json.dumps(value))


def _base(settings: ZenohSection) -> zenoh.Config:
    if settings.config_file:
        path = Path(settings.config_file).expanduser()
        if not path.is_file():
            raise ConfigError(f"zenoh.config_file {path} not found")
        try:
            return zenoh.Config.from_file(str(path))
        except zenoh.ZError as exc:
            raise ConfigError(f"zenoh.config_file {path} is not a Zenoh config: {exc}") from exc
    conf = zenoh.Config()
    _insert(conf, "scouting/multicast/enabled", settings.multicast_scouting)
    return conf


def service_config(
    settings: ZenohSection,
    *,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
) -> zenoh.Config:
    """The service's session config: mode, listen and connect endpoints, scouting.

    ``listen``/``connect`` (command line) override the section; with a ``config_file`` the
    file's own endpoints stay unless overridden.
    """
    conf = _base(settings)
    from_file = bool(settings.config_file)
    if not from_file:
        _insert(conf, "mode", settings.mode)
    listen_eps = list(listen) if listen is not None else (None if from_file else settings.listen)
    connect_eps = (
        list(connect) if connect is not None else (None if from_file else settings.connect)
    )
    if listen_eps is not None:
        _insert(conf, "listen/endpoints", listen_eps)
    if connect_eps is not None:
        _insert(conf, "connect/endpoints", connect_eps)
    return conf


def router_config(settings: ZenohSection, *, listen: Sequence[str] | None = None) -> zenoh.Config:
    """The plant router's session (``skillcell router``): mode router on the listen endpoints.

    Built like :func:`service_config` (the same ``config_file`` for TLS, mutual TLS, user/password
    and access control; ``listen`` from the command line over the section); ``mode`` is always
    router, and a router opens no connect endpoints unless the file or ``settings.connect`` names
    them (another router: a plant of several sites). zenoh-python loads no plugins: the router
    routes, it stores nothing (docs/deployment.md).
    """
    conf = _base(settings)
    _insert(conf, "mode", "router")
    from_file = bool(settings.config_file)
    listen_eps = list(listen) if listen else (None if from_file else settings.listen)
    if listen_eps is not None:
        _insert(conf, "listen/endpoints", listen_eps)
    if not from_file:
        _insert(conf, "connect/endpoints", list(settings.connect))
    return conf


def client_config(
    settings: ZenohSection,
    *,
    connect: Sequence[str] | None = None,
    timeout_s: float | None = None,
) -> zenoh.Config:
    """A client command's session: a peer that opens no listener and connects to the service.

    By default it connects to the service's first listen endpoint. ``zenoh.open`` fails with a
    clear error when no endpoint answers within ``timeout_s``.
    """
    conf = _base(settings)
    if not settings.config_file:
        _insert(conf, "mode", "peer")
    # Precedence: the command line, the [zenoh] section, the config file's own connect
    # endpoints (a device's json5 names its service), then the service's listen endpoint.
    from_file = endpoints_of(conf, "connect") if settings.config_file else []
    endpoints = list(connect) if connect else (settings.connect or from_file or settings.listen)
    if not endpoints:
        raise ConfigError("no endpoint to connect to: pass --connect or set zenoh.listen")
    _insert(conf, "listen/endpoints", [])
    _insert(conf, "connect/endpoints", endpoints)
    timeout = settings.connect_timeout_s if timeout_s is None else timeout_s
    _insert(conf, "connect/timeout_ms", int(timeout * 1000))
    _insert(conf, "connect/exit_on_failure", True)
    return conf


def worker_config(
    settings: ZenohSection,
    connect: Sequence[str] | None = None,
    *,
    timeout_s: float | None = None,
) -> zenoh.Config:
    """A worker process's session (the executor's control process): a Zenoh *client* of the
    service, with the same transport settings as :func:`client_config`.

    As a client, everything it publishes or subscribes is routed by the service (a peer
    forwards for its clients, not between two peers): the robot driver receives setpoints over
    its one link to the service, TLS-only configs need no extra listener, and the service's
    access control sees every message. The worker itself runs no access control: loading the
    service's rules it would deny itself.
    """
    conf = client_config(settings, connect=connect, timeout_s=timeout_s)
    _insert(conf, "mode", "client")
    _insert(conf, "access_control/enabled", False)
    return conf


def endpoints_of(conf: zenoh.Config, what: str) -> list[str]:
    """The listen or connect endpoints a config holds (``what`` is "listen" or "connect")."""
    try:
        value = json.loads(conf.get_json(f"{what}/endpoints"))
    except (zenoh.ZError, ValueError):
        return []
    if isinstance(value, dict):  # per-mode form {"peer": [...], "router": [...]}
        value = value.get("peer", []) + value.get("router", []) + value.get("client", [])
    return [str(v) for v in value or []]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free now (for the demo's and the tests' endpoints)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def loopback_form(endpoint: str) -> str:
    """``proto/host:port[...]`` with an unspecified (all-interfaces) host replaced by loopback:
    a service listening on every interface is reachable on loopback."""
    proto, sep, rest = endpoint.partition("/")
    host, colon, tail = rest.rpartition(":")
    bare = host.strip("[]")
    try:
        unspecified = ipaddress.ip_address(bare).is_unspecified
    except ValueError:
        return endpoint
    if not (sep and colon and unspecified):
        return endpoint
    loopback = "[::1]" if ":" in bare else "127.0.0.1"
    return f"{proto}/{loopback}:{tail}"


def exposure_warning(conf: zenoh.Config) -> str:
    """Why this session is open to anyone on the network (a listener beyond loopback with
    neither TLS nor access control, as other servers' protected modes warn), or ''."""
    exposed = []
    for endpoint in endpoints_of(conf, "listen"):
        proto, _, rest = endpoint.partition("/")
        host = rest.split("?", 1)[0].split("#", 1)[0].rpartition(":")[0].strip("[]")
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = host == "localhost"
        if not loopback and proto not in ("tls", "quic", "unixsock-stream"):
            exposed.append(endpoint)
    if not exposed:
        return ""
    try:
        acl = json.loads(conf.get_json("access_control/enabled")) is True
    except (zenoh.ZError, ValueError):
        acl = False
    if acl:
        return ""
    return (
        f"listening on {', '.join(exposed)} without TLS or access control: anyone who reaches "
        "it can publish robot states and setpoints, execute and delete (docs/security.md)"
    )
