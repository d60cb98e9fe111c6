"""Query helpers for the client commands (skills, demos, status, learn-remote, sim-tracker)."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Iterator, Mapping
from typing import TypeVar

import zenoh
from google.protobuf.message import Message

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import ALL_CELLS, Keys, cell_of_key, fleet_key
from skillcell.service.node import config as config_module
from skillcell.service.node.config import Config, ConfigError
from skillcell.service.node.zenoh_config import client_config, endpoints_of, worker_config

M = TypeVar("M", bound=Message)

DEFAULT_TIMEOUT_S = 10.0
LEARN_TIMEOUT_S = 600.0


NO_QUERYABLE = "no_queryable"  # nothing answers the key (not running, unreachable, starting)
TIMED_OUT = "timed_out"  # a queryable took the query but did not answer in time


class ClientError(RuntimeError):
    """The service answered with an error, or did not answer (``silence`` says how)."""

    def __init__(
        self, message: str, code: int = pb.ErrorReply.CODE_UNSPECIFIED, silence: str = ""
    ) -> None:
        super().__init__(message)
        self.code = code
        self.silence = silence  # NO_QUERYABLE, TIMED_OUT, or "" for an error reply

    @property
    def code_name(self) -> str:
        return pb.ErrorReply.Code.Name(self.code)


ZENOH_TIMEOUT = "Timeout"  # the text of Zenoh's own error reply when a query times out


def error_from_reply(error: zenoh.ReplyError, key: str = "", timeout_s: float = 0.0) -> ClientError:
    payload = error.payload.to_bytes()
    encoding = str(error.encoding)
    try:
        reply = codec.decode(payload, encoding, pb.ErrorReply)
    except codec.CodecError:  # Zenoh's own errors (timeout...) are text
        text = payload.decode("utf-8", errors="replace")
        if text == ZENOH_TIMEOUT:
            return ClientError(
                f"no reply from {key or 'the service'} within {timeout_s:g} s: timed out (a "
                "queryable took the query but did not answer: busy, or the request takes "
                "longer: raise the timeout)",
                pb.ErrorReply.UNAVAILABLE,
                TIMED_OUT,
            )
        return ClientError(text or "error without payload")
    return ClientError(reply.message or "error without message", reply.code)


class ServiceClient:
    """Typed queries to one service over an open session."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        *,
        fmt: codec.WireFormat = codec.WireFormat.PROTOBUF,
        timeout_s: float = DEFAULT_TIMEOUT_S,
    ) -> None:
        self.session = session
        self.keys = keys
        self.fmt = fmt
        self.timeout_s = timeout_s

    def query(
        self,
        key: str,
        reply_type: type[M],
        request: Message | None = None,
        *,
        params: Mapping[str, object] | None = None,
        timeout_s: float | None = None,
    ) -> M:
        """One query, one reply of ``reply_type``; ClientError for errors or silence."""
        sample = self.get(key, request, params=params, timeout_s=timeout_s)
        try:
            return codec.decode(sample.payload.to_bytes(), str(sample.encoding), reply_type)
        except codec.CodecError as exc:
            raise ClientError(f"unreadable reply from {key}: {exc}") from exc

    def get(
        self,
        key: str,
        request: Message | None = None,
        *,
        params: Mapping[str, object] | None = None,
        timeout_s: float | None = None,
    ) -> zenoh.Sample:
        """One query, its one reply sample as it came; ClientError for errors or silence."""
        selector = key
        parameters = {k: str(v) for k, v in (params or {}).items()}
        if request is None and self.fmt is codec.WireFormat.JSON:
            parameters.setdefault("encoding", "json")
        if parameters:
            selector += "?" + ";".join(f"{k}={v}" for k, v in parameters.items())
        kwargs: dict[str, object] = {}
        if request is not None:
            payload, encoding = codec.encode(request, self.fmt)
            kwargs = {"payload": payload, "encoding": encoding}
        timeout = self.timeout_s if timeout_s is None else timeout_s
        replies = self.session.get(selector, timeout=timeout, **kwargs)
        for reply in replies:
            if reply.ok is not None:
                return reply.ok
            raise error_from_reply(reply.err, key, timeout)
        # Zenoh ends a query at once when no queryable matches (a timeout is an error reply).
        raise ClientError(
            f"no reply from {key}: no queryable matched (the service is not running, not "
            "reachable, or still starting: its queryables appear once its components have "
            "started; or access control, at the service or at the router, denies this client "
            "that key: a denied query ends unanswered)",
            pb.ErrorReply.UNAVAILABLE,
            NO_QUERYABLE,
        )

    def query_cells(
        self,
        suffix: str,
        reply_type: type[M],
        *,
        params: Mapping[str, object] | None = None,
        timeout_s: float | None = None,
    ) -> dict[str, M | ClientError]:
        """One query on ``skillcell/*/<suffix>``: every cell's reply (or error) by cell name.

        Each cell answers on its own key (``skillcell/<cell>/<suffix>``), no consolidation: the
        query ends when every matching queryable has answered or ``timeout_s`` passed.
        """
        key = fleet_key(suffix)
        parameters = {k: str(v) for k, v in (params or {}).items()}
        if self.fmt is codec.WireFormat.JSON:
            parameters.setdefault("encoding", "json")
        selector = key + (
            "?" + ";".join(f"{k}={v}" for k, v in parameters.items()) if parameters else ""
        )
        timeout = self.timeout_s if timeout_s is None else timeout_s
        found: dict[str, M | ClientError] = {}
        replies = self.session.get(
            selector, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE
        )
        for number, reply in enumerate(replies):
            if reply.ok is not None:
                sample = reply.ok
                cell = cell_of_key(str(sample.key_expr)) or f"?{number}"
                try:
                    found[cell] = codec.decode(
                        sample.payload.to_bytes(), str(sample.encoding), reply_type
                    )
                except codec.CodecError as exc:
                    found[cell] = ClientError(f"unreadable reply from {sample.key_expr}: {exc}")
                continue
            error = error_from_reply(reply.err, key, timeout)
            # An error reply carries no key expression; ErrorReply.key names the query's.
            found[f"?{number}"] = error
        return found

    def alive_cells(self, timeout_s: float | None = None) -> list[str]:
        """The cells whose service liveliness token is declared (``skillcell/*/alive/service``)."""
        timeout = self.timeout_s if timeout_s is None else timeout_s
        cells = []
        for reply in self.session.liveliness().get(fleet_key("alive/service"), timeout=timeout):
            if reply.ok is not None:
                cell = cell_of_key(str(reply.ok.key_expr))
                if cell is not None:
                    cells.append(cell)
        return sorted(set(cells))

    # --- typed helpers ----------------------------------------------------------------------
    def record(
        self, action: int, tool: str, skill: str = "", note: str = "", end_time: float = 0.0
    ) -> pb.RecordReply:
        request = pb.RecordRequest(
            action=action, skill=skill, tool=tool, note=note, end_time=end_time
        )
        return self.query(self.keys.record, pb.RecordReply, request)

    def skills(self, all_versions: bool = False) -> pb.SkillList:
        params = {"all": "true"} if all_versions else None
        return self.query(self.keys.skills, pb.SkillList, params=params)

    def skill(self, name: str, version: int | None = None, trajectory: bool = False) -> pb.Skill:
        params: dict[str, object] = {}
        if version is not None:
            params["version"] = version
        if trajectory:
            params["trajectory"] = "true"
        return self.query(self.keys.skill(name), pb.Skill, params=params)

    def delete_skill(self, name: str, version: int) -> pb.Skill:
        return self.query(self.keys.skill(name), pb.Skill, params={"delete": version})

    def demos(self, skill: str | None = None, state: str | None = None) -> pb.DemoList:
        key = self.keys.demos if skill is None else self.keys.demos_of(skill)
        return self.query(key, pb.DemoList, params={"state": state} if state else None)

    def delete_demo(self, demo_id: int) -> pb.DemoList:
        return self.query(self.keys.demos, pb.DemoList, params={"delete": demo_id})

    def learn(
        self,
        name: str,
        request: pb.LearnRequest | None = None,
        timeout_s: float = LEARN_TIMEOUT_S,
    ) -> pb.LearnReport:
        return self.query(
            self.keys.learn(name),
            pb.LearnReport,
            request or pb.LearnRequest(),
            timeout_s=timeout_s,
        )

    def status(self) -> pb.ServiceStatus:
        return self.query(self.keys.status, pb.ServiceStatus)

    def copy_skill(
        self, name: str, request: pb.SkillCopyRequest, timeout_s: float | None = None
    ) -> pb.SkillCopyReply:
        return self.query(self.keys.copy(name), pb.SkillCopyReply, request, timeout_s=timeout_s)

    def for_cell(self, cell: str) -> ServiceClient:
        """A client of another cell over the same session (through the router)."""
        return ServiceClient(
            self.session, Keys.for_cell(cell), fmt=self.fmt, timeout_s=self.timeout_s
        )


# ------------------------------------------------------------------------------------ CLI glue


def add_client_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="service TOML config (cell, endpoints)")
    parser.add_argument(
        "--connect",
        action="append",
        metavar="EP",
        help="Zenoh endpoint of the service (default: the config's listen endpoint, "
        "tcp/127.0.0.1:7447)",
    )
    parser.add_argument(
        "--router",
        action="append",
        metavar="EP",
        help="connect through the plant's Zenoh router at EP (as a Zenoh client) instead of to "
        "one cell; any cell is then reachable by --cell",
    )
    parser.add_argument(
        "--cell",
        help="cell id (default: the config's, cell1); '*' for every cell where the command "
        "takes it (skills list, status)",
    )
    parser.add_argument("--timeout", type=float, default=None, help="query timeout in seconds")
    parser.add_argument("--json", action="store_true", help="print JSON")


def all_cells(args: argparse.Namespace) -> bool:
    """Whether the command was given ``--cell '*'`` (every cell)."""
    return getattr(args, "cell", None) == ALL_CELLS


def load_client_config(args: argparse.Namespace, fleet_wide: bool = False) -> Config:
    """The config with ``--cell`` applied; ``--cell '*'`` only where ``fleet_wide``."""
    config = config_module.load(getattr(args, "config", None))
    if all_cells(args):
        if not fleet_wide:
            raise ConfigError(
                "--cell '*' is for skills list and status; name one cell for this command"
            )
        return config
    if getattr(args, "cell", None):
        config.service.cell = args.cell
        config.service.prefix = ""
        config_module.validate(config)
    return config


@contextlib.contextmanager
def open_client(
    args: argparse.Namespace,
    default_timeout_s: float = DEFAULT_TIMEOUT_S,
    routed: bool = False,
    fleet_wide: bool = False,
) -> Iterator[ServiceClient]:
    """Session + ServiceClient for a command; raises ClientError when unreachable.

    ``routed``: a Zenoh *client* of the service (``zenoh_config.worker_config``) instead of a
    peer, for commands that subscribe to streams other peers publish (the robot's JointState,
    the tracker's samples): a peer forwards them to its clients, not to other peers.
    ``--router EP`` makes it a Zenoh client of the router: a router routes between its clients
    and the cells (peers), not between two peers (docs/deployment.md). ``fleet_wide``: the
    command takes ``--cell '*'``.
    """
    config = load_client_config(args, fleet_wide=fleet_wide)
    router = getattr(args, "router", None)
    if router and getattr(args, "connect", None):
        raise ConfigError("give --router or --connect, not both")
    make = worker_config if (routed or router) else client_config
    conf = make(config.zenoh, connect=router or getattr(args, "connect", None))
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        raise ClientError(_unreachable(conf, router, exc), pb.ErrorReply.UNAVAILABLE) from exc
    timeout = args.timeout if getattr(args, "timeout", None) else default_timeout_s
    fmt = codec.WireFormat.JSON if getattr(args, "json", False) else codec.WireFormat.PROTOBUF
    with session:
        yield ServiceClient(session, config.keys, fmt=fmt, timeout_s=timeout)


def _unreachable(conf: zenoh.Config, router: list[str] | None, error: zenoh.ZError) -> str:
    """Why a client session did not open: what it dialled, and over TLS what else it can be.

    Zenoh reports a refused TLS handshake (a certificate the other end does not trust, or none
    where mutual TLS wants one) as a connect timeout, like an endpoint nobody listens on.
    """
    target = f"the router at {', '.join(router)}" if router else "the service"
    message = f"cannot reach {target}: {error}"
    if any(ep.startswith(("tls/", "quic/")) for ep in endpoints_of(conf, "connect")):
        message += (
            " (over TLS this is also a refused handshake: a certificate not signed by the CA the "
            "other end trusts, or none where it requires mutual TLS; check config_file's "
            "transport/link/tls)"
        )
    return message


def print_json(message: Message) -> None:
    print(json.dumps(codec.to_json_dict(message), indent=2))


def run_client_command(handler: object) -> object:
    """Wrap a command body: ClientError / ConfigError → message on stderr, exit status 1/2."""

    def wrapped(args: argparse.Namespace) -> int:
        try:
            return int(handler(args) or 0)  # type: ignore[operator]
        except ClientError as exc:
            print(f"skillcell: error: {exc}", file=sys.stderr)
            return 1
        except (ConfigError, ValueError) as exc:
            print(f"skillcell: error: {exc}", file=sys.stderr)
            return 2

    return wrapped
