"""``skillcell import FILE.mcap``: tracker-pose channels of an MCAP file as demonstrations.

Our own ``TrackerSample`` channels, or ROS 2 ``PoseStamped`` / ``TransformStamped``; every
sample passes the recorder's checks, and a rejected one refuses the file with the reason
(:mod:`skillcell.service.files.mcap_import`). Writes to the data folder's store (the service may
run: SQLite takes both).
"""

from __future__ import annotations

import argparse
import json

from skillcell.service.client.session import load_client_config, run_client_command


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "import",
        help="import tracker poses from an MCAP file as demonstrations",
        description=(
            "Import the tracker-pose channels of an MCAP file (skillcell TrackerSample, ROS 2 "
            "geometry_msgs/msg/PoseStamped or TransformStamped in CDR) as demonstrations, one "
            "per channel, checked like recorded samples."
        ),
    )
    parser.add_argument("file", help="the MCAP file")
    parser.add_argument(
        "--topic", action="append", default=[], help="import this channel only (repeatable)"
    )
    parser.add_argument("--skill", default="", help="skill of the demos (default: the file's)")
    parser.add_argument("--tool", default="", help="tool name (default: the file's, or imported)")
    parser.add_argument("--note", default="", help="the demos' note (default: file and topic)")
    parser.add_argument("--config", help="service TOML config (data folder, recorder limits)")
    parser.add_argument("--data", help="data folder (default: the config's service.data_dir)")
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.set_defaults(handler=run_client_command(handle))


def handle(args: argparse.Namespace) -> int:
    from skillcell.service.files.mcap_import import import_file
    from skillcell.service.storage.store import Store

    config = load_client_config(args)
    if args.data:
        config.service.data_dir = args.data
    config.data_dir.mkdir(parents=True, exist_ok=True)
    store = Store(config.data_dir / "skillcell.sqlite")
    try:
        imported = import_file(
            store,
            args.file,
            config.recorder,
            topics=args.topic,
            skill=args.skill,
            tool=args.tool,
            note=args.note,
        )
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
