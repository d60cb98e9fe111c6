"""Helpers for the security integration tests: certificates, example configs, zenoh probe processes.

The probes are plain zenoh-python sessions in their own OS processes (this file is also their
entry point), so a test sees exactly what a device with a given json5 config can do:

    python tests/integration/_security_support.py listen CONFIG --sub 'demo/**' --queryable 'q/**'
    python tests/integration/_security_support.py talk CONFIG --do put:demo/x=6869 --do get:q/1

Each probe prints one JSON object per line (``ready``, ``sample``, ``query``, ``reply``,
``connected``, ``done``...), and every wait is bounded.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import queue
import re
import secrets
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "configs" / "security"
CERT_TOOL = REPO / "tools" / "make_test_certs.py"
# The example configs name these; tests rewrite them to a tmp PKI folder and a free port.
EXAMPLE_PKI_DIR = "/etc/skillcell/pki/"
EXAMPLE_SECRETS_DIR = "/etc/skillcell/secrets/"
EXAMPLE_ETC_DIR = "/etc/skillcell/"
EXAMPLE_DATA_DIR = "/var/lib/skillcell"
EXAMPLE_PORT = "7447"
EXAMPLE_PASSWORD = re.compile(r"CHANGE-ME-[A-Za-z0-9-]+")


def make_pki(
    out_dir: Path, rogue: tuple[str, ...] = ("operator1",), devices: tuple[str, ...] = ()
) -> Path:
    """Run the documented certificate tool into out_dir (``devices``: instead of the tool's
    default cell devices); returns out_dir."""
    command = [sys.executable, str(CERT_TOOL), str(out_dir)]
    for name in devices:
        command += ["--device", name]
    for name in rogue:
        command += ["--rogue", name]
    subprocess.run(command, check=True, capture_output=True, timeout=60)
    return out_dir


@dataclass
class Deployment:
    """The example configs of configs/security/ instantiated for one test run."""

    root: Path
    pki: Path
    port: int
    passwords: dict[str, str] = field(default_factory=dict)
    made: int = 0

    @property
    def etc(self) -> Path:
        """Where :meth:`install` puts the examples (the test's /etc/skillcell)."""
        return self.root / "etc"

    @property
    def data(self) -> Path:
        return self.root / "data"

    def substitute(self, text: str) -> str:
        """Example text with this run's folders, port and passwords."""
        text = text.replace(EXAMPLE_PKI_DIR, f"{self.pki}/")
        text = text.replace(EXAMPLE_SECRETS_DIR, f"{self.root}/secrets/")
        text = text.replace(EXAMPLE_ETC_DIR, f"{self.etc}/")
        text = text.replace(EXAMPLE_DATA_DIR, str(self.data))
        text = text.replace(f"127.0.0.1:{EXAMPLE_PORT}", f"127.0.0.1:{self.port}")
        text = text.replace(f"localhost:{EXAMPLE_PORT}", f"localhost:{self.port}")
        return EXAMPLE_PASSWORD.sub(lambda m: self.password_for(m.group(0)), text)

    def install(self) -> Path:
        """Every example of configs/security/ into :attr:`etc`, plus the password dictionary."""
        self.etc.mkdir(parents=True, exist_ok=True)
        for example in CONFIGS.iterdir():
            (self.etc / example.name).write_text(self.substitute(example.read_text()))
        self.write_dictionary()
        return self.etc

    def config(self, name: str, **replace: str) -> Path:
        """A variant of configs/security/<name>: ``replace`` maps literal strings of the
        example to substitutes (e.g. another certificate), then :meth:`substitute` applies.
        """
        text = (CONFIGS / name).read_text()
        for old, new in replace.items():
            assert old in text, f"{old!r} not in {name}"
            text = text.replace(old, new)
        # A fresh file per call: variants of one example must not overwrite each other.
        self.made += 1
        out = self.root / "run" / f"{self.made:02d}-{name}"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(self.substitute(text))
        return out

    def password_for(self, placeholder: str) -> str:
        # One fresh random password per placeholder and run, shared by dictionary and client.
        return self.passwords.setdefault(placeholder, secrets.token_urlsafe(18))

    def write_dictionary(self, example: str = "usrpwd-dictionary.example") -> Path:
        """The service's user/password dictionary with this run's passwords."""
        text = EXAMPLE_PASSWORD.sub(
            lambda m: self.password_for(m.group(0)), (CONFIGS / example).read_text()
        )
        out = self.root / "secrets" / "usrpwd-dictionary.txt"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        out.chmod(0o600)
        return out


class Probe:
    """A child process printing JSON lines; read with ``wait_for``; killed by PID on close."""

    def __init__(self, argv: list[str], env: dict[str, str] | None = None) -> None:
        self.argv = argv
        self.process = subprocess.Popen(
            argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, **(env or {})},
            start_new_session=True,
        )
        self.events: list[dict] = []
        self.lines: list[str] = []
        self.stderr_lines: list[str] = []
        self._queue: queue.Queue[dict] = queue.Queue()
        threading.Thread(target=self._read_stdout, daemon=True).start()
        threading.Thread(target=self._read_stderr, daemon=True).start()

    def _read_stdout(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.lines.append(line.rstrip("\n"))
            with contextlib.suppress(json.JSONDecodeError):
                event = json.loads(line)
                if isinstance(event, dict):
                    self.events.append(event)
                    self._queue.put(event)

    def _read_stderr(self) -> None:
        assert self.process.stderr is not None
        for line in self.process.stderr:
            self.stderr_lines.append(line.rstrip("\n"))

    def wait_for(self, event: str, timeout: float = 15.0) -> dict:
        """Next event named ``event`` (earlier ones of other names stay in ``events``)."""
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(
                    f"no {event!r} from {self.argv[2:4]} within {timeout} s: {self.output()}"
                )
            try:
                got = self._queue.get(timeout=min(remaining, 0.2))
            except queue.Empty:
                if self.process.poll() is not None and self._queue.empty():
                    time.sleep(0.1)  # let the reader threads drain
                    if self._queue.empty():
                        raise TimeoutError(
                            f"{self.argv[2:4]} exited ({self.process.returncode}) "
                            f"before {event!r}: "
                            f"{self.output()}"
                        ) from None
                continue
            if got.get("event") == event:
                return got

    def named(self, event: str) -> list[dict]:
        return [e for e in self.events if e.get("event") == event]

    def output(self) -> str:
        return "\n".join([*self.lines[-30:], "-- stderr --", *self.stderr_lines[-30:]])

    def wait_exit(self, timeout: float = 20.0) -> int:
        return self.process.wait(timeout=timeout)

    def close(self) -> None:
        if self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.process.pid, signal.SIGTERM)
            try:
                self.process.wait(timeout=3)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(self.process.pid, signal.SIGKILL)
                self.process.wait(timeout=3)


def serve_probe(started: list[Probe], config: Path, queryables: list[str]) -> Probe:
    """A listener probe answering ``queryables``, ready, closed with ``started``."""
    probe = Probe(listener(config, [], queryables))
    started.append(probe)
    probe.wait_for("ready")
    return probe


def skillcell(*args: str) -> list[str]:
    """argv of a skillcell command run by this interpreter."""
    return [sys.executable, "-m", "skillcell.service.cli", *args]


def stop(process: subprocess.Popen, timeout: float = 10.0) -> None:
    """SIGINT (a clean shutdown), then SIGKILL by PID if it lingers."""
    if process.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(process.pid, signal.SIGINT)
        try:
            process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.kill(process.pid, signal.SIGKILL)
            process.wait(timeout=5)


def wait_for_line(log: Path, text: str, process: subprocess.Popen, timeout: float) -> str:
    """The log once it contains ``text``; fails if the process exits or time runs out."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        content = log.read_text() if log.exists() else ""
        if text in content:
            return content
        assert process.poll() is None, f"exited ({process.returncode}): {content[-3000:]}"
        time.sleep(0.1)
    raise AssertionError(f"no {text!r} within {timeout} s: {log.read_text()[-3000:]}")


@contextlib.contextmanager
def probes() -> Iterator[list[Probe]]:
    """Collects probes started in the block and closes every one of them, whatever happens."""
    started: list[Probe] = []
    try:
        yield started
    finally:
        for probe in reversed(started):
            probe.close()


def listener(
    config: Path,
    subs: list[str],
    queryables: list[str],
    publish: tuple[str, ...] = (),
    tokens: tuple[str, ...] = (),
    alive_subs: tuple[str, ...] = (),
    seconds: float = 30.0,
) -> list[str]:
    """argv of a probe that serves like the service: subscribers, queryables, publications."""
    argv = [sys.executable, __file__, "listen", str(config), "--seconds", str(seconds)]
    for flag, keys in (
        ("--sub", subs),
        ("--queryable", queryables),
        ("--publish", publish),
        ("--token", tokens),
        ("--alive-sub", alive_subs),
    ):
        for key in keys:
            argv += [flag, key]
    return argv


def talker(
    config: Path,
    *actions: str,
    connect_timeout: float = 5.0,
    settings: dict[str, object] | None = None,
) -> list[str]:
    """argv of a probe that connects, then runs actions in order.

    Actions: ``put:KEY=HEX``, ``delete:KEY``, ``get:SELECTOR[@HEX payload]``, ``sub:KEY``,
    ``token:KEY`` (liveliness), ``alive:KEY`` (liveliness query), ``sleep:SECONDS``.
    """
    argv = [
        sys.executable,
        __file__,
        "talk",
        str(config),
        "--connect-timeout",
        str(connect_timeout),
    ]
    for action in actions:
        argv += ["--do", action]
    for key, value in (settings or {}).items():
        argv += ["--set", f"{key}={json.dumps(value)}"]
    return argv


# ---------------------------------------------------------------- probe processes


_EMIT_LOCK = threading.Lock()


def _emit(**event: object) -> None:
    # Zenoh calls back from several threads: one whole line at a time.
    line = json.dumps(event) + "\n"
    with _EMIT_LOCK:
        sys.stdout.write(line)
        sys.stdout.flush()


def _connected_zids(session) -> list[str]:
    return [str(z) for z in session.info.peers_zid()] + [str(z) for z in session.info.routers_zid()]


def _run_listen(args: argparse.Namespace) -> int:
    import zenoh

    def on_sample(sample: zenoh.Sample) -> None:
        _emit(
            event="sample",
            key=str(sample.key_expr),
            kind=str(sample.kind).rsplit(".", 1)[-1].lower(),
            payload=sample.payload.to_bytes().hex(),
        )

    def on_token(sample: zenoh.Sample) -> None:
        kind = str(sample.kind).rsplit(".", 1)[-1].lower()
        _emit(event="token", key=str(sample.key_expr), kind=kind)

    def on_query(query: zenoh.Query) -> None:
        _emit(event="query", selector=str(query.selector))
        query.reply(query.key_expr, f"reply:{query.key_expr}")

    with zenoh.open(zenoh.Config.from_file(args.config)) as session:
        subs = [session.declare_subscriber(key, on_sample) for key in args.sub]
        queryables = [session.declare_queryable(key, on_query) for key in args.queryable]
        publishers = [session.declare_publisher(key) for key in args.publish]
        tokens = [session.liveliness().declare_token(key) for key in args.token]
        alive_subs = [
            session.liveliness().declare_subscriber(key, on_token) for key in args.alive_sub
        ]
        _emit(
            event="ready", zid=str(session.info.zid()), subs=len(subs), queryables=len(queryables)
        )
        deadline = time.monotonic() + args.seconds
        last: list[str] = []
        count = 0
        while time.monotonic() < deadline:
            zids = _connected_zids(session)
            if zids != last:
                _emit(event="peers", zids=zids)
                last = zids
            count += 1
            for publisher in publishers:
                publisher.put(str(count))
            time.sleep(0.05)
        del tokens, alive_subs
    return 0


def _run_talk(args: argparse.Namespace) -> int:
    import zenoh

    conf = zenoh.Config.from_file(args.config)
    for setting in args.set:
        key, _, value = setting.partition("=")
        conf.insert_json5(key, value)
    try:
        session_cm = zenoh.open(conf)
    except zenoh.ZError as error:
        _emit(event="open_failed", error=str(error))
        return 3
    with session_cm as session:
        deadline = time.monotonic() + args.connect_timeout
        while not _connected_zids(session) and time.monotonic() < deadline:
            time.sleep(0.05)
        zids = _connected_zids(session)
        _emit(event="connected" if zids else "not_connected", zids=zids)
        received: list[dict] = []
        subs = []
        for action in args.do:
            verb, _, rest = action.partition(":")
            if verb == "sleep":
                time.sleep(float(rest))
            elif verb == "put":
                key, _, payload = rest.partition("=")
                session.put(
                    key, bytes.fromhex(payload), congestion_control=zenoh.CongestionControl.BLOCK
                )
                _emit(event="put", key=key)
            elif verb == "delete":
                session.delete(rest)
                _emit(event="delete", key=rest)
            elif verb == "get":
                selector, _, payload = rest.partition("@")
                n = 0
                kwargs = {"payload": bytes.fromhex(payload)} if payload else {}
                for reply in session.get(selector, timeout=3.0, **kwargs):
                    n += 1
                    if reply.ok is not None:
                        _emit(event="reply", ok=True, key=str(reply.ok.key_expr),
                              payload=reply.ok.payload.to_bytes().hex())  # fmt: skip
                    else:
                        _emit(event="reply", ok=False, payload=reply.err.payload.to_bytes().hex())
                _emit(event="get_done", selector=selector, replies=n)
            elif verb == "token":
                subs.append(session.liveliness().declare_token(rest))
                _emit(event="token", key=rest)
            elif verb == "alive":
                n = sum(1 for reply in session.liveliness().get(rest, timeout=2.0) if reply.ok)
                _emit(event="alive", key=rest, tokens=n)
            elif verb == "sub":

                def on_sample(sample: zenoh.Sample) -> None:
                    received.append({"key": str(sample.key_expr)})
                    _emit(event="sample", key=str(sample.key_expr),
                          payload=sample.payload.to_bytes().hex())  # fmt: skip

                subs.append(session.declare_subscriber(rest, on_sample))
                _emit(event="subscribed", key=rest)
            else:
                _emit(event="bad_action", action=action)
                return 2
        _emit(event="done", received=len(received))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="zenoh probe for the security tests")
    sub = parser.add_subparsers(dest="role", required=True)
    listen = sub.add_parser("listen")
    listen.add_argument("config")
    listen.add_argument("--sub", action="append", default=[])
    listen.add_argument("--queryable", action="append", default=[])
    listen.add_argument("--publish", action="append", default=[])
    listen.add_argument("--token", action="append", default=[])
    listen.add_argument("--alive-sub", action="append", default=[])
    listen.add_argument("--seconds", type=float, default=30.0)
    talk = sub.add_parser("talk")
    talk.add_argument("config")
    talk.add_argument("--connect-timeout", type=float, default=5.0)
    talk.add_argument("--do", action="append", default=[])
    talk.add_argument("--set", action="append", default=[], help="KEY=JSON5 config override")
    args = parser.parse_args(argv)
    return _run_listen(args) if args.role == "listen" else _run_talk(args)


if __name__ == "__main__":
    sys.exit(main())
