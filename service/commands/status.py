"""``skillcell status``: what the running service reports."""

from __future__ import annotations

import argparse
import time

from skillcell.service.client import (
    add_client_arguments,
    open_client,
    print_json,
    run_client_command,
)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("status", help="show the running service's status")
    add_client_arguments(parser)
    parser.set_defaults(handler=run_client_command(handle))


def handle(args: argparse.Namespace) -> int:
    with open_client(args) as client:
        status = client.status()
    if args.json:
        print_json(status)
        return 0
    started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(status.started))
    print(f"service {status.prefix} (skillcell {status.version}, zid {status.zid})")
    print(f"  up {status.uptime:.0f} s since {started}; data {status.data_dir}")
    print(f"  listen {', '.join(status.listen) or '-'}; connect {', '.join(status.connect) or '-'}")
    print(f"  peers {len(status.peers)}, routers {len(status.routers)}")
    print(f"  {status.n_demos} demos, {status.n_skills} skills")
    for rec in status.recordings:
        print(
            f"  recording: tool {rec.tool} → {rec.skill} demo {rec.demo_id}: "
            f"{rec.n_samples} samples, {rec.n_rejected} rejected"
        )
    for job in status.learning:
        print(f"  learning: {job.skill} for {time.time() - job.started:.0f} s ({job.stage})")
    for component in status.components:
        details = ", ".join(f"{k}={v}" for k, v in sorted(component.details.items()))
        print(f"  component {component.name}" + (f": {details}" if details else ""))
    if status.counters:
        print("  counters: " + ", ".join(f"{k}={v}" for k, v in sorted(status.counters.items())))
    return 0
