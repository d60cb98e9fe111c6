"""The ``skillcell`` entry point: one argparse parser, one module per subcommand.

Only the module of the command being run is imported: the command modules pull in numba,
Pinocchio and Zenoh, and a client command such as ``skillcell status`` should start in a fraction
of a second. ``skillcell --help`` imports them all to list them.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from skillcell.service import commands

# Command name -> module in service/commands (each has ``register(subparsers)``).
COMMAND_MODULES: dict[str, str] = {
    "calibrate": "calibrate",
    "config": "config_cmd",
    "demo": "showcase",  # the one-command showcase (service/sim/showcase.py)
    "demos": "demos",
    "driver": "driver",
    "execute": "execute",
    "export": "export",
    "import": "import_cmd",
    "learn": "learn",
    "learn-remote": "learn_remote",
    "reproduce": "reproduce",
    "router": "router",
    "serve": "serve",
    "sim-robot": "sim_robot",
    "sim-tracker": "sim_tracker",
    "skills": "skills",
    "status": "status",
    "stop": "stop",
    "tracker": "tracker",
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser with every subcommand, or with only ``command``'s when it is a known one."""
    parser = argparse.ArgumentParser(
        prog="skillcell",
        description="Learn robot skills from demonstrations and execute them over Zenoh.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    names = [command] if command in COMMAND_MODULES else sorted(COMMAND_MODULES)
    for name in names:
        module = importlib.import_module(f"{commands.__name__}.{COMMAND_MODULES[name]}")
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser(argv[0] if argv else None).parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
