"""``skillcell router``: a Zenoh router for a plant of cells, until SIGINT, SIGTERM or SIGHUP.

A thin launcher of a zenoh-python session in router mode (``zenoh_config.router_config``): the
cells (``skillcell serve`` peers) and the operators' client commands (``--router EP``) connect to
it. What it does and does not do, and zenohd as the production choice, are in
docs/deployment.md.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time

from skillcell.service.node import config as config_module
from skillcell.service.node.config import ConfigError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "router",
        help="run a Zenoh router the cells and clients of a plant connect to",
        description=(
            "Run a Zenoh router (a zenoh-python session in router mode) until SIGINT, SIGTERM "
            "or SIGHUP. Its [zenoh] section: listen endpoints, multicast_scouting and "
            "config_file (a json5 Zenoh config: TLS, mutual TLS, access control), as for serve."
        ),
    )
    parser.add_argument("--config", help="TOML config file; its [zenoh] section is used")
    parser.add_argument(
        "--listen", action="append", metavar="EP", help="listen endpoint (repeatable)"
    )
    parser.add_argument(
        "--zenoh-config", metavar="FILE", help="a json5 Zenoh config (overrides zenoh.config_file)"
    )
    parser.add_argument("--json", action="store_true", help="print the ready line as JSON")
    parser.set_defaults(handler=handle)


def handle(args: argparse.Namespace) -> int:
    import zenoh

    from skillcell.service.node.zenoh_config import endpoints_of, router_config

    try:
        config = config_module.load(args.config)
        if args.zenoh_config:
            config.zenoh.config_file = args.zenoh_config
        conf = router_config(config.zenoh, listen=args.listen)
    except ConfigError as exc:
        print(f"skillcell router: error: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    for number in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(number, lambda *_: stop.set())
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        print(f"skillcell router: error: cannot open the router session: {exc}", file=sys.stderr)
        return 2
    with session:
        listen = endpoints_of(conf, "listen")
        zid = str(session.info.zid())
        if args.json:
            print(json.dumps({"ready": True, "zid": zid, "listen": listen}), flush=True)
        else:
            print(f"skillcell router: ready on {', '.join(listen)} (zid {zid})", flush=True)
        started = time.monotonic()
        while not stop.wait(1.0):
            pass
        print(
            f"skillcell router: stopping after {time.monotonic() - started:.0f} s",
            file=sys.stderr,
        )
    return 0
