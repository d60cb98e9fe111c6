"""``skillcell export``: an MCAP file of demonstrations, a skill or a recorded execution.

From the data folder (``--data`` or the config's), or with ``--remote`` from the running
service's ``<prefix>/export`` queryable (:mod:`skillcell.service.library.export`). What goes in:
:mod:`skillcell.service.files.mcap_export`; docs/recording.md.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from skillcell.service.client.session import (
    add_client_arguments,
    load_client_config,
    run_client_command,
)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "export",
        help="write an MCAP file (Foxglove) of demos, a skill or an execution",
        description=(
            "Write an MCAP file of demonstrations (--demo, --demos), a skill with its learned "
            "trajectory, key points and demos (--skill), or a recorded execution "
            "(--execution), from the data folder or, with --remote, from the service."
        ),
    )
    parser.add_argument("-o", "--out", help="the MCAP file to write")
    parser.add_argument(
        "--demo", action="append", type=int, default=[], metavar="ID", help="a demo (repeatable)"
    )
    parser.add_argument("--demos", metavar="SKILL", default="", help="every demo of a skill")
    parser.add_argument(
        "--state",
        default="complete",
        choices=("recording", "complete", "incomplete", "discarded"),
        help="with --demos: the demos in this state (default complete)",
    )
    parser.add_argument("--skill", default="", help="a skill: trajectory, key points, its demos")
    parser.add_argument("--version", type=int, default=None, help="with --skill (default latest)")
    parser.add_argument(
        "--no-demos", action="store_true", help="with --skill: leave out its demonstrations"
    )
    parser.add_argument(
        "--execution", default="", metavar="NAME", help="a recorded execution, or latest"
    )
    parser.add_argument(
        "--list-executions", action="store_true", help="list the recorded executions (local)"
    )
    parser.add_argument("--data", help="data folder (default: the config's service.data_dir)")
    parser.add_argument(
        "--remote", action="store_true", help="ask the running service (--connect, --cell)"
    )
    add_client_arguments(parser)
    parser.set_defaults(handler=run_client_command(handle))


def _request(args: argparse.Namespace):
    from skillcell.service.files.mcap_export import ExportRequest

    return ExportRequest(
        demo_ids=tuple(args.demo),
        demos_of=args.demos,
        state=args.state,
        skill=args.skill,
        version=args.version,
        with_demos=not args.no_demos,
        execution=args.execution,
    )


def _parameters(args: argparse.Namespace) -> dict[str, object]:
    """The selector parameters of the remote export (skillcell.service.library.export.PARAMS)."""
    params: dict[str, object] = {}
    if args.demo:
        params["demo"] = ",".join(str(i) for i in args.demo)
    if args.demos:
        params["demos"] = args.demos
        params["state"] = args.state
    if args.skill:
        params["skill"] = args.skill
        if args.version is not None:
            params["version"] = args.version
        if args.no_demos:
            params["with_demos"] = "false"
    if args.execution:
        params["execution"] = args.execution
    return params


def file_summary(path: Path) -> dict[str, object]:
    """What the written file holds, read back from its summary: messages per topic."""
    from mcap.reader import make_reader

    with path.open("rb") as handle:
        summary = make_reader(handle).get_summary()
    topics: dict[str, int] = {}
    if summary is not None and summary.statistics is not None:
        counts = summary.statistics.channel_message_counts
        for channel_id, channel in summary.channels.items():
            topics[channel.topic] = counts.get(channel_id, 0)
    return {"file": str(path), "bytes": path.stat().st_size, "topics": topics}


def handle(args: argparse.Namespace) -> int:
    config = load_client_config(args)
    if args.data:
        config.service.data_dir = args.data
    recordings = config.data_dir / config.recording.folder
    if args.list_executions:
        return _list(recordings, args.json)
    if not args.out:
        raise ValueError("name the file to write: --out FILE.mcap")
    if not (args.demo or args.demos or args.skill or args.execution):
        raise ValueError("name what to export: --demo ID, --demos SKILL, --skill NAME or "
                         "--execution NAME|latest")  # fmt: skip
    out = Path(args.out)
    if args.remote:
        from skillcell.service.client.session import open_client

        with open_client(args) as client:
            sample = client.get(client.keys.export, params=_parameters(args))
            out.write_bytes(sample.payload.to_bytes())
        notes: list[str] = []
    elif args.execution:
        from skillcell.service.files.recordings import copy_recording

        notes = [f"recording {copy_recording(recordings, args.execution, out)}"]
    else:
        notes = _export_local(config, _request(args), out)
    result = {**file_summary(out), "notes": notes}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    topics = result["topics"]
    print(f"wrote {out}: {sum(topics.values())} messages on {len(topics)} topics, "
          f"{result['bytes'] / 1e6:.2f} MB")  # fmt: skip
    for topic, n in topics.items():
        print(f"  {topic:<40} {n:>7}")
    for note in notes:
        print(f"  note: {note}")
    return 0


def _export_local(config, request, out: Path) -> list[str]:
    from skillcell.service.files.mcap_export import ExportError, export
    from skillcell.service.storage.store import NotFoundError, Store

    database = config.data_dir / "skillcell.sqlite"
    if not database.exists():
        raise ValueError(f"no skillcell data in {config.data_dir} (no {database.name})")
    store = Store(database)
    try:
        scene = None
        if config.foxglove.record and not request.execution:
            from skillcell.service.executor.foxglove_live import cell_scene

            scene = cell_scene(config, store)
        summary = export(store, request, out, scene)
    except (ExportError, NotFoundError) as error:
        out.unlink(missing_ok=True)
        raise ValueError(str(error)) from error
    finally:
        store.close()
    return summary.notes


def _list(recordings: Path, as_json: bool) -> int:
    from skillcell.service.files.recordings import list_recordings

    found = list_recordings(recordings)
    if as_json:
        print(json.dumps([{"name": r.name, "bytes": r.size} for r in found], indent=2))
    elif not found:
        print(f"no execution recordings in {recordings}")
    for info in [] if as_json else found:
        print(f"{info.name:<50} {info.size / 1e6:8.2f} MB")
    return 0
