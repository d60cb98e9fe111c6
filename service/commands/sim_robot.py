"""``skillcell sim-robot``: the ``sim`` driver kind over Zenoh (``skillcell driver sim``, with
the Events and flags this command always had)."""

from __future__ import annotations

import argparse

from skillcell.service.commands.driver import add_driver_arguments, add_sim_arguments, run_kind


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "sim-robot",
        help="a simulated robot driver: consumes setpoints, publishes joint states",
        description=(
            "Consume JointSetpoints on <prefix>/robot/setpoint, publish JointState on "
            "<prefix>/robot/state at the control rate, flag every setpoint that violates the "
            "robot's position, velocity, acceleration or jerk limits (by differencing), and hold "
            "when the setpoint stream goes stale during motion. Runs until SIGINT/SIGTERM, then "
            "prints what it saw. The same as 'skillcell driver sim'."
        ),
    )
    add_sim_arguments(parser)
    add_driver_arguments(parser)
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    args.kind = "sim"
    return run_kind(args, "sim", "sim-robot", event_source="sim_robot")
