"""``skillcell sim-tracker``: publish synthetic demonstrations and drive recording."""

from __future__ import annotations

import argparse
import json

from skillcell.proto import codec
from skillcell.service.client import add_client_arguments, open_client, run_client_command
from skillcell.service.sim import tracker as sim_tracker


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "sim-tracker",
        help="publish synthetic demonstrations like a tracker, starting/stopping recordings",
        description=sim_tracker.__doc__,
    )
    parser.add_argument("--task", choices=("painting", "peening"), required=True)
    parser.add_argument("--demos", type=int, default=None, help="how many (default: the task's)")
    parser.add_argument("--skill", default=None, help="skill name (default: the task name)")
    parser.add_argument("--tool", default="tool1", help="tool name (key chunk)")
    parser.add_argument("--speed", type=float, default=1.0, help="publishing speed-up factor")
    parser.add_argument("--seed", type=int, default=0, help="synthetic data seed")
    add_client_arguments(parser)
    parser.set_defaults(handler=run_client_command(handle))


def handle(args: argparse.Namespace) -> int:
    from skillcell.learning.synthetic import generate

    if args.speed <= 0:
        raise ValueError("--speed must be positive")
    if args.demos is not None and args.demos < 1:
        raise ValueError("--demos must be at least 1")
    demos = generate(args.task, n_demos=args.demos, seed=args.seed).demos
    skill = args.skill or args.task

    def report(outcome: sim_tracker.DemoOutcome) -> None:
        demo = outcome.stop.demo
        if args.json:
            print(
                json.dumps(
                    {
                        "index": outcome.index,
                        "published": outcome.published,
                        "seconds": round(outcome.seconds, 3),
                        "reply": codec.to_json_dict(outcome.stop),
                    }
                ),
                flush=True,
            )
        else:
            print(
                f"demo {outcome.index + 1}/{len(demos)}: id {demo.id} "
                f"{codec.to_json_dict(outcome.stop)['state'].lower()}, "
                f"{demo.n_samples}/{outcome.published} samples recorded, "
                f"{demo.quality.n_invalid + demo.quality.n_duplicate + demo.quality.n_out_of_order}"
                f" rejected, {demo.quality.n_gaps} gaps ({outcome.seconds:.1f} s)",
                flush=True,
            )

    with open_client(args) as client:
        sim_tracker.run(
            client, demos, skill=skill, tool=args.tool, speed=args.speed, on_outcome=report
        )
    return 0
