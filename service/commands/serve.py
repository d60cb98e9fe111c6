"""``skillcell serve``: run the long-lived service until SIGINT, SIGTERM or SIGHUP."""

from __future__ import annotations

import argparse
import logging
import sys

from skillcell.service.node import config as config_module
from skillcell.service.node.config import ConfigError
from skillcell.service.node.service import Service, StartupError
from skillcell.service.storage.store import StoreError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "serve",
        help="run the skillcell service (recording, skill library, learning, execution)",
        description=(
            "Run the skillcell Zenoh service until SIGINT, SIGTERM or SIGHUP (each ends its "
            "control process, learner workers and preview server)."
        ),
    )
    parser.add_argument("--config", help="TOML config file (see `skillcell config --default`)")
    parser.add_argument("--data", help="data folder (overrides service.data_dir)")
    parser.add_argument(
        "--listen", action="append", metavar="EP", help="Zenoh listen endpoint (repeatable)"
    )
    parser.add_argument(
        "--connect", action="append", metavar="EP", help="Zenoh connect endpoint (repeatable)"
    )
    parser.add_argument("--cell", help="cell id (overrides service.cell)")
    parser.add_argument("--quiet", action="store_true", help="log warnings and errors only")
    parser.set_defaults(handler=handle)


def handle(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=logging.WARNING if args.quiet else logging.INFO,
        format="%(asctime)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    try:
        config = config_module.load(args.config)
        if args.data:
            config.service.data_dir = args.data
        if args.cell:
            config.service.cell = args.cell
            config.service.prefix = ""
        config_module.validate(config)
        # Imported here, not at the top: the components load the learning and robot stacks.
        from skillcell.service.node.components import COMPONENTS

        service = Service(config, factories=COMPONENTS, listen=args.listen, connect=args.connect)
        service.install_signal_handlers()

        def ready(ctx: object) -> None:
            print(f"skillcell serve: ready on {config.prefix}", file=sys.stderr, flush=True)

        return service.run(ready=ready)
    except (ConfigError, StartupError, StoreError) as exc:
        print(f"skillcell serve: error: {exc}", file=sys.stderr)
        return 2
