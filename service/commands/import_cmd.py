"""``skillcell import FILE.mcap|FILE.c3d``: recordings as demonstrations.

MCAP: our own ``TrackerSample`` channels, or ROS 2 ``PoseStamped`` / ``TransformStamped``
(:mod:`skillcell.service.files.mcap_import`). C3D (Vicon, Qualisys, OptiTrack exports): one
marker's position or a rigid body of three or more, split by the file's events or by time ranges
(:mod:`skillcell.service.files.c3d_import`). Every sample passes the recorder's checks, and a
rejected one refuses the file with the reason. Writes to the data folder's store (the service
may run: SQLite takes both).
"""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

from skillcell.service.client.session import load_client_config, run_client_command

if TYPE_CHECKING:
    from skillcell.service.files.pose_import import ImportedDemo
    from skillcell.service.node.config import Config
    from skillcell.service.storage.store import Store


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "import",
        help="import tracker poses from an MCAP or C3D file as demonstrations",
        description=(
            "Import the tracker-pose channels of an MCAP file (skillcell TrackerSample, ROS 2 "
            "geometry_msgs/msg/PoseStamped or TransformStamped in CDR) as demonstrations, one "
            "per channel, or the markers of a C3D file (--marker), checked like recorded samples."
        ),
    )
    parser.add_argument("file", help="the MCAP or C3D file (by its extension)")
    parser.add_argument(
        "--topic", action="append", default=[], help="import this channel only (repeatable)"
    )
    parser.add_argument("--skill", default="", help="skill of the demos (default: the file's)")
    parser.add_argument("--tool", default="", help="tool name (default: the file's, or imported)")
    parser.add_argument("--note", default="", help="the demos' note (default: file and topic)")
    c3d = parser.add_argument_group("C3D files")
    c3d.add_argument(
        "--marker",
        action="append",
        default=[],
        help="a marker (its position) or three or more (a rigid body); repeatable or A,B,C",
    )
    c3d.add_argument(
        "--events",
        metavar="START[,STOP]",
        help="split at the file's events: START..STOP pairs, or each START to the next",
    )
    c3d.add_argument(
        "--range",
        action="append",
        default=[],
        metavar="T0:T1",
        help="a demonstration from T0 to T1 seconds (file time); repeatable",
    )
    c3d.add_argument("--axes", default="", help="the file's axes onto Z up (default: the file's)")
    parser.add_argument("--config", help="service TOML config (data folder, recorder limits)")
    parser.add_argument("--data", help="data folder (default: the config's service.data_dir)")
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.set_defaults(handler=run_client_command(handle))


def _ranges(items: list[str]) -> tuple[tuple[float, float], ...]:
    ranges = []
    for item in items:
        start, sep, end = item.partition(":")
        try:
            ranges.append((float(start), float(end)))
        except ValueError as error:
            raise ValueError(f"--range {item!r}: give T0:T1 in seconds") from error
        if not sep:
            raise ValueError(f"--range {item!r}: give T0:T1 in seconds")
    return tuple(ranges)


def _import(store: Store, args: argparse.Namespace, config: Config) -> list[ImportedDemo]:
    if args.file.lower().endswith(".c3d"):
        from skillcell.service.files import c3d_import

        markers = tuple(m.strip() for item in args.marker for m in item.split(",") if m.strip())
        events = tuple(e.strip() for e in args.events.split(",")) if args.events else ()
        selection = c3d_import.C3dSelection(markers, _ranges(args.range), events, args.axes)
        return c3d_import.import_file(
            store, args.file, config.recorder, selection,
            skill=args.skill, tool=args.tool, note=args.note,
        )  # fmt: skip
    if args.marker or args.events or args.range or args.axes:
        raise ValueError("--marker, --events, --range and --axes are for C3D files")
    from skillcell.service.files.mcap_import import import_file

    return import_file(
        store,
        args.file,
        config.recorder,
        topics=args.topic,
        skill=args.skill,
        tool=args.tool,
        note=args.note,
    )


def handle(args: argparse.Namespace) -> int:
    from skillcell.service.storage.store import Store

    config = load_client_config(args)
    if args.data:
        config.service.data_dir = args.data
    config.data_dir.mkdir(parents=True, exist_ok=True)
    store = Store(config.data_dir / "skillcell.sqlite")
    try:
        imported = _import(store, args, config)
    finally:
        store.close()
    if args.json:
        print(json.dumps([vars(demo) for demo in imported], indent=2))
        return 0
    for demo in imported:
        print(
            f"demo {demo.demo_id}: {demo.topic} -> skill {demo.skill}, tool {demo.tool}, "
            f"{demo.n_samples} samples, {demo.duration:.2f} s"
        )
    return 0
