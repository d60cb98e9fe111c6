"""``skillcell learn-remote NAME``: learn a skill on the running service from its demos."""

from __future__ import annotations

import argparse

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import (
    LEARN_TIMEOUT_S,
    add_client_arguments,
    open_client,
    print_json,
    run_client_command,
)
from skillcell.service.commands.skills import print_exclusions, print_warnings
from skillcell.service.storage.records import process_summary


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "learn-remote", help="ask the service to learn a skill from its complete demos"
    )
    parser.add_argument("name", help="skill name")
    parser.add_argument("--features", default="", help='e.g. "pos,vel" (default: the preset)')
    parser.add_argument(
        "--task",
        default="",
        help="painting or peening preset (default: the service's [learner] task; none: the "
        "key-point cluster count is chosen from the data)",
    )
    parser.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="LearnConfig field override, VALUE as JSON (repeatable), e.g. run_hmm=false",
    )
    parser.add_argument(
        "--demo",
        action="append",
        type=int,
        default=[],
        metavar="ID",
        help="learn from these demo ids only (repeatable)",
    )
    add_client_arguments(parser)
    parser.set_defaults(handler=run_client_command(handle))


def handle(args: argparse.Namespace) -> int:
    request = pb.LearnRequest(features=args.features, task=args.task, demo_ids=args.demo)
    for option in args.option:
        key, sep, value = option.partition("=")
        if not sep or not key:
            raise ValueError(f"--option {option!r}: expected KEY=VALUE")
        request.options[key] = value
    with open_client(args, default_timeout_s=LEARN_TIMEOUT_S) as client:
        report = client.learn(args.name, request, timeout_s=client.timeout_s)
    if args.json:
        print_json(report)
        return 0
    print(
        f"learned {report.skill} version {report.version} from {len(report.used_demo_ids)} of "
        f"{len(report.demo_ids)} demos ({report.features}) in {report.elapsed:.1f} s"
    )
    print_exclusions(report)
    print(f"  CRF CR {100 * report.crf.mean:.2f} ± {100 * report.crf.std:.2f} %", end="")
    if report.HasField("hmm"):
        print(f"; HMM CR {100 * report.hmm.mean:.2f} ± {100 * report.hmm.std:.2f} %", end="")
    print(f"; {report.n_keypoints} key points")
    if report.process_switches:
        print(f"  {process_summary(report)}")
    print_warnings(report)
    return 0
