"""``skillcell demos list|delete``: recorded demonstrations."""

from __future__ import annotations

import argparse

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import (
    add_client_arguments,
    open_client,
    print_json,
    run_client_command,
)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("demos", help="list or delete recorded demonstrations")
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    listing = actions.add_parser("list", help="list demonstrations (all, or one skill's)")
    listing.add_argument("skill", nargs="?")
    listing.add_argument(
        "--state", choices=("recording", "complete", "incomplete", "discarded"), default=None
    )
    add_client_arguments(listing)
    listing.set_defaults(handler=run_client_command(handle_list))
    delete = actions.add_parser("delete", help="delete a finished demonstration")
    delete.add_argument("id", type=int)
    add_client_arguments(delete)
    delete.set_defaults(handler=run_client_command(handle_delete))


def demo_line(demo: pb.Demo) -> str:
    q = demo.quality
    rejected = q.n_invalid + q.n_duplicate + q.n_out_of_order
    state = pb.DemoState.Name(demo.state).lower()
    return (
        f"{demo.id:>5}  {demo.skill:<14} {demo.tool:<10} {state:<11}"
        f" {demo.n_samples:>6} samples {demo.duration:7.2f} s  {rejected} rejected, "
        f"{q.n_gaps} gaps" + (f"  ({q.note})" if q.note else "")
    )


def handle_list(args: argparse.Namespace) -> int:
    with open_client(args) as client:
        demos = client.demos(args.skill, state=args.state)
    if args.json:
        print_json(demos)
    elif not demos.demos:
        print("no demonstrations")
    else:
        for demo in demos.demos:
            print(demo_line(demo))
    return 0


def handle_delete(args: argparse.Namespace) -> int:
    with open_client(args) as client:
        deleted = client.delete_demo(args.id)
    if args.json:
        print_json(deleted)
    else:
        for demo in deleted.demos:
            print("deleted " + demo_line(demo))
    return 0
