"""``skillcell execute``: run a skill on the robot through the service."""

from __future__ import annotations

import argparse
import json
import threading

import zenoh

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import add_client_arguments, open_client, run_client_command

END_KINDS = ("execution.finished", "execution.stopped", "execution.failed")
PLANNING_TIMEOUT_S = 30.0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "execute",
        help="execute a learned skill on the robot",
        description=(
            "Ask the service to plan and execute a skill: IK of the whole path, an approach "
            "motion from the robot's current state, then the skill as jerk-limited setpoints. "
            "With --wait, follow the execution's events until it ends."
        ),
    )
    parser.add_argument("skill", help="skill name")
    parser.add_argument("--version", type=int, help="skill version (default: the latest)")
    parser.add_argument(
        "--speed", type=float, default=0.0, help="speed scale in (0, 1] (default: the service's)"
    )
    parser.add_argument("--robot", default="", help="robot name (default: the service's)")
    parser.add_argument("--wait", action="store_true", help="wait until the motion ends")
    add_client_arguments(parser)
    parser.set_defaults(handler=run_client_command(handle))


def handle(args: argparse.Namespace) -> int:
    request = pb.ExecuteRequest(skill=args.skill, speed_scale=args.speed, robot=args.robot)
    if args.version is not None:
        request.version = args.version
    ended: list[pb.Event] = []
    done = threading.Event()

    def on_event(sample: zenoh.Sample) -> None:
        event = pb.Event()
        event.ParseFromString(sample.payload.to_bytes())
        if event.kind in END_KINDS:
            ended.append(event)
            done.set()

    with open_client(args, default_timeout_s=PLANNING_TIMEOUT_S) as client:
        if args.wait:
            client.session.declare_subscriber(client.keys.events, on_event)
        reply = client.query(client.keys.execute(args.skill), pb.ExecuteReply, request)
        if reply.accepted and args.wait:
            done.wait(timeout=reply.planned_duration * 3 + 30)
    if args.json:
        result = {"reply": codec.to_json_dict(reply)}
        if ended:
            result["outcome"] = codec.to_json_dict(ended[-1])
        print(json.dumps(result))
    elif reply.accepted:
        calibration = (
            f"cell calibration v{reply.calibration_version}"
            if reply.calibration_version
            else "the configured calibration"
        )
        print(
            f"accepted: skill {args.skill} v{reply.version}, {reply.planned_duration:.2f} s, "
            f"planned with {calibration}"
        )
        if ended:
            print(ended[-1].message)
    else:
        where = (
            f" (waypoint {reply.failing_waypoint})" if reply.HasField("failing_waypoint") else ""
        )
        print(f"rejected: {reply.reason}{where}")
    if not reply.accepted:
        return 3
    if args.wait:
        return 0 if ended and ended[-1].kind == "execution.finished" else 4
    return 0
