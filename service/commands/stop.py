"""``skillcell stop``: a jerk-limited stop (or pause / resume) of the running motion."""

from __future__ import annotations

import argparse
import json

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import add_client_arguments, open_client, run_client_command


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "stop",
        help="stop the robot's motion (jerk-limited), or pause / resume it",
        description="Stop any motion with a jerk-limited deceleration; --pause / --resume "
        "hold a running execution and continue it.",
    )
    action = parser.add_mutually_exclusive_group()
    action.add_argument("--pause", action="store_true", help="pause instead of stopping")
    action.add_argument("--resume", action="store_true", help="resume a paused execution")
    parser.add_argument("--reason", default="", help="why (shown in events)")
    add_client_arguments(parser)
    parser.set_defaults(handler=run_client_command(handle))


def handle(args: argparse.Namespace) -> int:
    with open_client(args) as client:
        keys = client.keys
        key = keys.robot_stop
        if args.pause:
            key = keys.robot_pause
        elif args.resume:
            key = keys.robot_resume
        reply = client.query(key, pb.StopReply, pb.StopRequest(reason=args.reason))
    if args.json:
        print(json.dumps(codec.to_json_dict(reply)))
    else:
        state = "accepted" if reply.accepted else "refused"
        extra = f", standstill in {reply.stop_duration:.2f} s" if reply.stop_duration else ""
        print(f"{state}{extra}" + (f": {reply.reason}" if reply.reason else ""))
    return 0 if reply.accepted else 3
