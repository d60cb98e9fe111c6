"""Two hosts in network namespaces, joined by a veth link the test makes and removes (root only).

:class:`NetLab` creates namespaces ``<tag>s`` (the service) and ``<tag>d`` (the robot driver) with
``10.<x>.<y>.1`` and ``.2`` on the two ends of one veth pair, loopback up in both. Faults on the
driver's end: :meth:`loss` (an nftables rule dropping a share of the TCP packets in both
directions, ``numgen random``: this kernel has no ``netem``), :meth:`link` (``ip link set DEV
down``/``up``). Delay and jitter come from ``tests/harness/delay_relay.py`` run in the driver's
namespace. Processes started with :meth:`start` run under ``ip netns exec`` (which execs: the PID
is the command's) and are killed by PID in :meth:`close`, before the namespaces are deleted.

:class:`LoopbackNamespace` is one namespace with nothing but its own loopback, for a program
that binds every interface (libmotioncapture's NatNet client binds 0.0.0.0 and has no option
for another address): inside it, 0.0.0.0 is that loopback alone. It reaches the test's Zenoh
through a Unix socket (``unixsock-stream/<file>``), which a network namespace does not separate.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

from harness.processes import ProcessGroup

NFT_TABLE = "skillcell_faults"


def available(tools: tuple[str, ...] = ("ip", "nft")) -> str:
    """Empty when namespaces (and ``tools``) can be used here, else why not."""
    if os.geteuid() != 0:
        return f"needs root (ip netns{', nftables' if 'nft' in tools else ''})"
    for tool in tools:
        if shutil.which(tool) is None:
            return f"needs {tool} (Debian packages iproute2, nftables)"
    return ""


def _run(*argv: str) -> None:
    subprocess.run(argv, check=True, capture_output=True, text=True, timeout=20)


class NetLab:
    """Service and driver namespaces with one veth link between them."""

    def __init__(self, root: Path) -> None:
        number = os.getpid() % 250 + 1
        self.tag = f"sc{os.getpid()}"
        self.service_ns = f"{self.tag}s"
        self.driver_ns = f"{self.tag}d"
        self.service_dev = f"{self.tag}vs"[:15]
        self.driver_dev = f"{self.tag}vd"[:15]
        self.service_ip = f"10.213.{number}.1"
        self.driver_ip = f"10.213.{number}.2"
        self.root = root
        self.group = ProcessGroup()
        self._made: list[str] = []

    def __enter__(self) -> NetLab:
        try:
            for ns in (self.service_ns, self.driver_ns):
                _run("ip", "netns", "add", ns)
                self._made.append(ns)
                _run("ip", "-n", ns, "link", "set", "lo", "up")
            _run(
                "ip", "link", "add", self.service_dev, "netns", self.service_ns,
                "type", "veth", "peer", "name", self.driver_dev, "netns", self.driver_ns,
            )  # fmt: skip
            for ns, dev, ip in (
                (self.service_ns, self.service_dev, self.service_ip),
                (self.driver_ns, self.driver_dev, self.driver_ip),
            ):
                _run("ip", "-n", ns, "addr", "add", f"{ip}/30", "dev", dev)
                _run("ip", "-n", ns, "link", "set", dev, "up")
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self, ns: str, argv: list[str], log: str) -> subprocess.Popen:
        """``argv`` inside namespace ``ns``, its output in ``root/log``."""
        return self.group.start(["ip", "netns", "exec", ns, *argv], self.root / log)

    def run(self, ns: str, argv: list[str], timeout: float = 60.0) -> subprocess.CompletedProcess:
        return subprocess.run(
            ["ip", "netns", "exec", ns, *argv],
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
            cwd=self.root,
        )

    def loss(self, percent: int) -> None:
        """Drop ``percent`` % of the TCP packets leaving and entering the driver's veth end."""
        ns, dev = self.driver_ns, self.driver_dev
        rules = (
            f"table inet {NFT_TABLE} {{\n"
            f'  chain out {{ type filter hook output priority 0; oifname "{dev}" '
            f"meta l4proto tcp numgen random mod 100 < {percent} counter drop; }}\n"
            f'  chain in {{ type filter hook input priority 0; iifname "{dev}" '
            f"meta l4proto tcp numgen random mod 100 < {percent} counter drop; }}\n"
            "}\n"
        )
        subprocess.run(
            ["ip", "netns", "exec", ns, "nft", "-f", "-"],
            input=rules, check=True, capture_output=True, text=True, timeout=20,
        )  # fmt: skip

    def dropped(self) -> int:
        """Packets the loss rules dropped so far."""
        out = subprocess.run(
            ["ip", "netns", "exec", self.driver_ns, "nft", "-j", "list", "table", "inet",
             NFT_TABLE],
            check=True, capture_output=True, text=True, timeout=20,
        )  # fmt: skip
        import json

        total = 0
        for item in json.loads(out.stdout)["nftables"]:
            for expr in item.get("rule", {}).get("expr", []):
                if "counter" in expr:
                    total += int(expr["counter"]["packets"])
        return total

    def link(self, up: bool) -> None:
        """The driver's end of the link up or down."""
        _run("ip", "-n", self.driver_ns, "link", "set", self.driver_dev, "up" if up else "down")

    def close(self) -> None:
        self.group.close()
        for ns in reversed(self._made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=20, check=False)
        self._made.clear()


class LoopbackNamespace:
    """A network namespace ``sc<pid>l<n>`` with only its loopback, up; deleted on close.

    :meth:`argv` prefixes a command with ``ip netns exec`` (which execs: the PID the caller's
    Popen gets is the command's, to end by PID before :meth:`close`).
    """

    _count = 0

    def __init__(self) -> None:
        LoopbackNamespace._count += 1
        self.name = f"sc{os.getpid()}l{LoopbackNamespace._count}"
        self._made = False

    def __enter__(self) -> LoopbackNamespace:
        try:
            _run("ip", "netns", "add", self.name)
            self._made = True
            _run("ip", "-n", self.name, "link", "set", "lo", "up")
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def argv(self, command: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.name, *command]

    def close(self) -> None:
        if self._made:
            subprocess.run(
                ["ip", "netns", "del", self.name], capture_output=True, timeout=20, check=False
            )
            self._made = False
