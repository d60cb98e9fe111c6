"""``skillcell tracker``: a motion-capture system's bodies as tracker streams, driving recording.

Three ways to drive recording (:mod:`skillcell.service.trackers.bridge`):

- ``--demos N --seconds S``: N demonstrations of S seconds each, ``--pause`` apart, starting
  once a frame held every body;
- ``--control stdin`` (the default on a terminal): one command a line, ``start [NOTE]``,
  ``stop``, ``discard``, ``quit`` (an empty line starts or stops);
- ``--control none``: stream only (someone else starts and stops), until SIGINT/SIGTERM.

A recording still open at the end (SIGINT, SIGTERM, ``quit``, end of input) is discarded.
"""

from __future__ import annotations

import argparse
import json
import queue
import signal
import sys
import threading
from collections.abc import Callable

from skillcell.proto import codec
from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.client.session import (
    ClientError,
    add_client_arguments,
    load_client_config,
    open_client,
    run_client_command,
)
from skillcell.service.trackers.settings import SECTION, SYSTEMS, TrackerSettings, settings_from


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "tracker",
        help="bridge a motion-capture system (Vicon, OptiTrack, Qualisys, VRPN, NOKOV, mock) "
        "to the tracker streams and drive recording",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--system", choices=SYSTEMS, help="the system (default: [tracker])")
    parser.add_argument("--host", help="the system's host or address")
    parser.add_argument(
        "--body",
        action="append",
        default=[],
        metavar="NAME[=TOOL]",
        help="a rigid body of the system, published as TOOL (default NAME); repeatable",
    )
    parser.add_argument("--axes", help="the system's axes onto the tracker frame, e.g. x,-z,y")
    parser.add_argument("--units", choices=("m", "cm", "mm"), help="what the system streams")
    parser.add_argument("--rate", type=float, dest="rate_hz", help="the system's frame rate")
    parser.add_argument("--name", help="bridge name in status (default: the system)")
    parser.add_argument(
        "--option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a libmotioncapture connect option (port_command, interface_ip, ...); repeatable",
    )
    parser.add_argument("--skill", default="", help="skill of the recorded demonstrations")
    parser.add_argument("--demos", type=int, help="record this many demos of --seconds each")
    parser.add_argument("--seconds", type=float, default=10.0, help="length of one demo")
    parser.add_argument("--pause", type=float, default=2.0, help="seconds between demos")
    parser.add_argument(
        "--control",
        choices=("auto", "stdin", "none"),
        default="auto",
        help="without --demos: commands from stdin, or none (auto: stdin on a terminal)",
    )
    parser.add_argument(
        "--wait-bodies", type=float, default=10.0, help="seconds to wait for every body"
    )
    add_client_arguments(parser)
    parser.set_defaults(handler=run_client_command(handle))


def _options(items: list[str]) -> dict[str, str]:
    options = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--option {item!r}: give KEY=VALUE")
        options[key] = value
    return options


def handle(args: argparse.Namespace) -> int:
    config = load_client_config(args)
    section = config.section(SECTION)
    overrides = {
        "system": args.system,
        "host": args.host,
        "bodies": args.body,
        "axes": args.axes,
        "units": args.units,
        "rate_hz": args.rate_hz,
        "name": args.name,
    }
    if args.option:
        overrides["options"] = {**section.get("options", {}), **_options(args.option)}
    settings = settings_from(section, overrides)
    scripted = args.demos is not None
    if scripted and (args.demos < 1 or not args.seconds > 0 or args.pause < 0):
        raise ValueError("--demos must be at least 1, --seconds positive, --pause >= 0")
    if (scripted or args.control == "stdin") and not args.skill:
        raise ValueError("name the skill the demonstrations are for: --skill NAME")
    control = args.control
    if control == "auto":
        control = "stdin" if sys.stdin.isatty() and args.skill else "none"
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _run(args, settings, control, scripted, stop)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def _run(
    args: argparse.Namespace,
    settings: TrackerSettings,
    control: str,
    scripted: bool,
    stop: threading.Event,
) -> int:
    from skillcell.service.trackers.bridge import Bridge, TrackerError, connect

    say = _printer(args.json)
    say({"connecting": settings.system, "host": settings.host})
    try:
        source = connect(settings)  # before the session: the library's connect holds the GIL
    except TrackerError as error:
        print(f"skillcell: error: {error}", file=sys.stderr)
        return 1
    with open_client(args) as client, Bridge(client, settings, source, skill=args.skill) as bridge:
        say({"streaming": [b.tool for b in settings.bodies], "frame": settings.frame,
             "axes": settings.frames.axes, "units": settings.frames.units})  # fmt: skip
        if scripted:
            code = _scripted(bridge, args, stop, say)
        elif control == "stdin":
            code = _from_stdin(bridge, stop, say)
        else:
            while bridge.wait(3600.0, stop):
                pass
            code = 0
        if bridge.recording:
            _said(say, "discarded", bridge.discard_recording())
        status = bridge.status()
    say({"status": dict(status.details)})
    if bridge.error:
        print(f"skillcell: error: {bridge.error}", file=sys.stderr)
        return 1
    return code


def _printer(as_json: bool) -> Callable[[dict], None]:
    def say(message: dict) -> None:
        if as_json:
            print(json.dumps(message), flush=True)
        else:
            print("tracker: " + ", ".join(f"{k} {v}" for k, v in message.items()), flush=True)

    return say


def _said(say: Callable[[dict], None], what: str, replies: list[pb.RecordReply]) -> None:
    for reply in replies:
        say({what: codec.to_json_dict(reply)})


def _stop(bridge, say: Callable[[dict], None]) -> None:
    for tool, seconds in bridge.unseen_s().items():
        warning = f"{tool}: body not seen for the last {seconds:.2f} s of the demo; the demo"
        say({"warning": warning + " ends at its last pose (no sample follows, so no gap)"})
    _said(say, "stopped", bridge.stop_recording())


def _scripted(bridge, args: argparse.Namespace, stop: threading.Event, say) -> int:
    if not bridge.wait_for_bodies(args.wait_bodies):
        missing = [k for k, v in bridge.stats.lost_by_tool.items() if v] or "every body"
        raise ValueError(
            f"no frame with every body within {args.wait_bodies:g} s "
            f"({bridge.stats.frames} frames; missing {missing})"
        )
    for index in range(args.demos):
        _said(say, "started", bridge.start_recording(f"demo {index + 1} of {args.demos}"))
        completed = bridge.wait(args.seconds, stop)
        if not completed:
            return 130 if stop.is_set() else 1
        _stop(bridge, say)
        if index + 1 < args.demos and not bridge.wait(args.pause, stop):
            return 130 if stop.is_set() else 1
    return 0


def _from_stdin(bridge, stop: threading.Event, say) -> int:
    lines: queue.SimpleQueue[str | None] = queue.SimpleQueue()

    def read() -> None:
        for line in sys.stdin:
            lines.put(line.strip())
        lines.put(None)

    threading.Thread(target=read, name="tracker-stdin", daemon=True).start()
    while not stop.is_set() and not bridge.failed:
        bridge.publish_status()
        try:
            line = lines.get(timeout=bridge.settings.status_interval_s)
        except queue.Empty:
            continue
        if line is None or line == "quit":
            return 0
        command, _, note = line.partition(" ")
        try:
            if (command == "" and not bridge.recording) or command == "start":
                _said(say, "started", bridge.start_recording(note))
            elif command in ("", "stop"):
                _stop(bridge, say)
            elif command == "discard":
                _said(say, "discarded", bridge.discard_recording())
            else:
                say({"unknown command": line, "commands": "start [NOTE], stop, discard, quit"})
        except ClientError as error:  # refused (already recording, unknown skill...): say why
            say({"refused": str(error)})
    return 130 if stop.is_set() else 1
