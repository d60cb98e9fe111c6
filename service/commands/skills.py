"""``skillcell skills list|show|delete``: the skill library."""

from __future__ import annotations

import argparse
import json
import sys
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
from skillcell.service.storage.records import process_summary


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("skills", help="list and show the skills the service knows")
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    listing = actions.add_parser(
        "list", help="list skills (latest version of each); --cell '*': every cell's"
    )
    listing.add_argument("--all", action="store_true", help="every version")
    add_client_arguments(listing)
    listing.set_defaults(handler=run_client_command(handle_list))
    show = actions.add_parser("show", help="one skill: summary, learn report, trajectory")
    show.add_argument("name")
    show.add_argument("--version", type=int, default=None, help="default: the latest")
    show.add_argument("--trajectory", action="store_true", help="include the trajectory")
    add_client_arguments(show)
    show.set_defaults(handler=run_client_command(handle_show))
    delete = actions.add_parser("delete", help="delete one version of a skill")
    delete.add_argument("name")
    delete.add_argument("--version", type=int, required=True)
    add_client_arguments(delete)
    delete.set_defaults(handler=run_client_command(handle_delete))
    copy = actions.add_parser(
        "copy",
        help="copy a skill version to another cell's library (planned there before it is kept)",
    )
    copy.add_argument("name")
    copy.add_argument("--from", dest="source", required=True, metavar="CELL_A")
    copy.add_argument("--to", dest="target", required=True, metavar="CELL_B")
    copy.add_argument("--version", type=int, default=None, help="default: the latest")
    copy.add_argument("--dry-run", action="store_true", help="plan on the target, store nothing")
    add_client_arguments(copy)
    copy.set_defaults(handler=run_client_command(handle_copy))


def _summary_line(summary: pb.SkillSummary) -> str:
    created = time.strftime("%Y-%m-%d %H:%M", time.localtime(summary.created))
    copied = f"  copied from {summary.copied_from}" if summary.copied_from else ""
    return (
        f"{summary.name:<16} v{summary.version:<3} {created}  {len(summary.demo_ids):>3} demos  "
        f"CR {100 * summary.crf_mean:5.1f} ± {100 * summary.crf_std:4.1f} %  "
        f"{summary.features:<14} {summary.duration:6.1f} s  {summary.n_versions} version(s)"
        f"{copied}"
    )


def print_exclusions(report: pb.LearnReport) -> None:
    """One line per demo left out of learning, with the reason."""
    for excluded in report.excluded_demos:
        print(
            f"  excluded demo {excluded.demo_id} ({excluded.name}, distance "
            f"{excluded.distance:.3g}): {excluded.reason}"
        )


def print_warnings(report: pb.LearnReport) -> None:
    """The report's warnings but the exclusions (:func:`print_exclusions` names those)."""
    for warning in report.warnings:
        if not (report.excluded_demos and warning.startswith("excluded ")):
            print(f"  warning: {warning}")


def handle_list(args: argparse.Namespace) -> int:
    if all_cells(args):
        return _list_fleet(args)
    with open_client(args) as client:
        skills = client.skills(all_versions=args.all)
    if args.json:
        print_json(skills)
    elif not skills.skills:
        print("no skills yet")
    else:
        for summary in skills.skills:
            print(_summary_line(summary))
    return 0


def _list_fleet(args: argparse.Namespace) -> int:
    """``--cell '*'``: one query on ``skillcell/*/skills``, every cell's skills with its cell."""
    with open_client(args, fleet_wide=True) as client:
        replies = client.query_cells(
            "skills", pb.SkillList, params={"all": "true"} if args.all else None
        )
    errors = {cell: str(r) for cell, r in replies.items() if isinstance(r, ClientError)}
    lists = {cell: r for cell, r in replies.items() if not isinstance(r, ClientError)}
    if args.json:
        out = {
            "cells": [{"cell": cell, **codec.to_json_dict(lists[cell])} for cell in sorted(lists)],
            "errors": errors,
        }
        print(json.dumps(out, indent=2))
    elif not replies:
        print("no cell answered")
    else:
        for cell in sorted(lists):
            if not lists[cell].skills:
                print(f"{cell:<12} (no skills)")
            for summary in lists[cell].skills:
                print(f"{cell:<12} {_summary_line(summary)}")
        for cell, error in sorted(errors.items()):
            print(f"{cell:<12} error: {error}")
    return 1 if errors else 0


def handle_show(args: argparse.Namespace) -> int:
    with open_client(args) as client:
        skill = client.skill(args.name, version=args.version, trajectory=args.trajectory)
    if args.json:
        print_json(skill)
        return 0
    report = skill.report
    print(_summary_line(skill.summary))
    print(
        f"  demos {', '.join(map(str, report.demo_ids))}; learned from "
        f"{', '.join(map(str, report.used_demo_ids))}; reference demo "
        f"{report.reference_demo_id}; {report.n_keypoints} key points, {report.n_states} "
        f"states, {report.n_clusters} key-point clusters, {report.placed_keypoints} placed"
    )
    if skill.HasField("provenance"):
        print("  " + provenance_line(skill.provenance))
    print_exclusions(report)
    if report.process_switches:
        print(f"  {process_summary(report)}")
    print(
        "  CRF CR per demo: "
        + " ".join(
            f"{demo_id}: {100 * c:.1f}"
            for demo_id, c in zip(report.used_demo_ids, report.crf.per_demo, strict=False)
        )
    )
    if report.HasField("hmm"):
        print(f"  HMM CR {100 * report.hmm.mean:.1f} ± {100 * report.hmm.std:.1f} %")
    if report.seconds:
        print("  seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in report.seconds.items()))
    print_warnings(report)
    if args.trajectory:
        n = len(skill.trajectory.times)
        print(
            f"  trajectory: {n} samples; key points at "
            + " ".join(f"{t:.2f}" for t in skill.keypoints.times)
        )
    return 0


def handle_delete(args: argparse.Namespace) -> int:
    with open_client(args) as client:
        deleted = client.delete_skill(args.name, args.version)
    if args.json:
        print_json(deleted)
    else:
        print(f"deleted {deleted.summary.name} version {deleted.summary.version}")
    return 0


def provenance_line(provenance: pb.SkillProvenance) -> str:
    """Where a copied skill came from, for people."""
    copied = time.strftime("%Y-%m-%d %H:%M", time.localtime(provenance.copied))
    calibration = (
        f"calibration v{provenance.source_calibration_version}"
        if provenance.source_calibration_version
        else "configured frames"
    )
    return (
        f"copied {copied} from cell {provenance.source_cell}: {provenance.source_name} "
        f"v{provenance.source_version} ({calibration} there)"
    )


def handle_copy(args: argparse.Namespace) -> int:
    """Read the skill with its trajectory on the source cell, ask the target cell to take it."""
    from skillcell.service.client.skill_copy import copy_between

    with open_client(args) as client:
        reply, provenance = copy_between(
            client, args.name, args.source, args.target, args.version, dry_run=args.dry_run
        )
    if args.json:
        print_json(reply)
    elif reply.accepted:
        what = "would be" if args.dry_run else f"is {args.name} v{reply.version}"
        print(
            f"copied {args.name} v{provenance.source_version} from {args.source} to "
            f"{args.target}: {what} there (planned {reply.planned_duration:.2f} s with "
            f"calibration {reply.calibration_version or 'configured frames'})"
        )
    else:
        print(f"{args.target} refused the copy: {reply.reason}", file=sys.stderr)
    return 0 if reply.accepted else 1
