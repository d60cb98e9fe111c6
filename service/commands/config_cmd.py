"""``skillcell config``: print the default configuration, or check a file."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

from skillcell.service.node import config as config_module
from skillcell.service.node.config import ConfigError


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "config",
        help="print the default service configuration (TOML) or check a config file",
        description="Print the default TOML (--default) or the effective configuration of FILE.",
    )
    parser.add_argument("file", nargs="?", help="config file to check and print")
    parser.add_argument("--default", action="store_true", help="print the default TOML")
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.set_defaults(handler=handle)


def default_config() -> config_module.Config:
    """The defaults of every section, the components' extra ones included (what
    ``skillcell config --default`` prints)."""
    from skillcell.service.calibration.procedure import calibration_section_defaults

    return config_module.Config(extra={"calibration": calibration_section_defaults()})


def handle(args: argparse.Namespace) -> int:
    try:
        config = default_config() if args.default else config_module.load(args.file)
    except ConfigError as exc:
        print(f"skillcell config: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        data = {
            f.name: dataclasses.asdict(getattr(config, f.name))
            for f in dataclasses.fields(config)
            if f.name not in ("extra", "source")
        }
        data.update(config.extra)
        print(json.dumps(data, indent=2))
    else:
        print(config_module.to_toml(config), end="")
    return 0
