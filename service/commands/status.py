"""``skillcell status``: what the running service reports."""

from __future__ import annotations

import argparse
import json
import time

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import (
    ClientError,
    add_client_arguments,
    all_cells,
    open_client,
    print_json,
    run_client_command,
)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "status", help="show the running service's status; --cell '*': every cell alive"
    )
    add_client_arguments(parser)
    parser.set_defaults(handler=run_client_command(handle))


def activity(status: pb.ServiceStatus) -> str:
    """What a cell is doing, in one line: recording, learning, executing, or idle."""
    doing = [f"recording {r.skill} (demo {r.demo_id}, tool {r.tool})" for r in status.recordings]
    doing += [f"learning {job.skill} ({job.stage or 'started'})" for job in status.learning]
    for component in status.components:
        if component.name == "executor":
            state = component.details.get("state", "idle")
            if state != "idle":
                doing.append(f"executing {state}")
    return "; ".join(doing) or "idle"


def _fleet(args: argparse.Namespace) -> int:
    """``--cell '*'``: the cells alive (liveliness tokens) and one status query on all."""
    with open_client(args, fleet_wide=True) as client:
        alive = client.alive_cells()
        replies = client.query_cells("status", pb.ServiceStatus)
    statuses = {c: r for c, r in replies.items() if isinstance(r, pb.ServiceStatus)}
    errors = {c: str(r) for c, r in replies.items() if isinstance(r, ClientError)}
    cells = sorted(set(alive) | set(statuses))
    if args.json:
        out = {
            "cells": [
                {
                    "cell": cell,
                    "alive": cell in alive,
                    "activity": activity(statuses[cell]) if cell in statuses else "",
                    "status": codec.to_json_dict(statuses[cell]) if cell in statuses else None,
                }
                for cell in cells
            ],
            "errors": errors,
        }
        print(json.dumps(out, indent=2))
        return 1 if errors else 0
    if not cells:
        print("no cell alive")
    for cell in cells:
        status = statuses.get(cell)
        if status is None:
            print(f"{cell:<12} alive, no status reply")
            continue
        print(
            f"{cell:<12} {'alive' if cell in alive else 'no token'}  up {status.uptime:6.0f} s  "
            f"{status.n_skills} skills  {status.n_demos} demos  {activity(status)}"
        )
    for cell, error in sorted(errors.items()):
        print(f"{cell:<12} error: {error}")
    return 1 if errors else 0


def handle(args: argparse.Namespace) -> int:
    if all_cells(args):
        return _fleet(args)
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
