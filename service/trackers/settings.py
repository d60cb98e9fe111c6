"""The ``[tracker]`` config section of ``skillcell tracker`` and its command-line overrides.

::

    [tracker]
    system = "optitrack"          # vicon, optitrack, qualisys, vrpn, nokov, mock
    host = "192.168.1.20"
    bodies = ["wand=tool1"]       # NAME (the system's rigid body) [=TOOL (our key chunk)]
    axes = ""                     # the system's axes onto the tracker frame; "" = its default
    units = "m"                   # what the system streams (libmotioncapture gives metres)
    frame = "tracker"             # the frame the samples are in (Z up, metres), for people
    rate_hz = 0.0                 # the system's frame rate; 0: measured from the stream
    latency_ms = 0.0              # the system's latency, subtracted from the arrival stamps
    status_interval_s = 1.0
    name = ""                     # bridge name (status key chunk); "" = the system
    repeated_poses = ""           # "lost": a bit-identical repeat is a held pose; "keep"; "" =
                                  # lost, but keep for the mock (its bodies never move)
    [tracker.options]             # more libmotioncapture connect options, as strings
    port_command = "1510"

The section is the bridge's own (the service reads none of it); ``skillcell config FILE``
keeps it as an extra section.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from skillcell.proto.keys import InvalidNameError, check_name
from skillcell.service.trackers.frames import FrameConvention

SYSTEMS = ("vicon", "optitrack", "qualisys", "vrpn", "nokov", "mock")
#: The axes each system streams, onto Z up: Motive (OptiTrack) streams Y up by default; Vicon,
#: Qualisys and NOKOV are Z up; a VRPN server's frame is its own (give ``axes``).
DEFAULT_AXES = {"optitrack": "x,-z,y"}
SECTION = "tracker"


@dataclass(frozen=True)
class Body:
    """A rigid body of the system (``name``) published as our tool ``tool``."""

    name: str
    tool: str


def parse_body(spec: str) -> Body:
    """``NAME`` or ``NAME=TOOL`` (TOOL defaults to NAME, which must then be a key chunk)."""
    name, _, tool = spec.partition("=")
    name, tool = name.strip(), (tool or name).strip()
    if not name:
        raise ValueError(f"body {spec!r}: give NAME or NAME=TOOL")
    try:
        check_name("tool", tool)
    except InvalidNameError as error:
        raise ValueError(f"body {spec!r}: {error} (map it: NAME=TOOL)") from error
    return Body(name, tool)


@dataclass(frozen=True)
class TrackerSettings:
    system: str
    host: str = "127.0.0.1"
    bodies: tuple[Body, ...] = ()
    frames: FrameConvention = field(default_factory=FrameConvention)
    frame: str = "tracker"
    rate_hz: float = 0.0
    latency_s: float = 0.0
    status_interval_s: float = 1.0
    name: str = ""
    options: dict[str, str] = field(default_factory=dict)
    repeated_poses: str = "lost"

    @property
    def bridge(self) -> str:
        return self.name or self.system

    def connect_options(self) -> dict[str, str]:
        """What ``motioncapture.connect`` takes: the host and the extra options."""
        options = {"hostname": self.host, **self.options}
        if self.system == "mock":
            options.setdefault("rigid_bodies", mock_bodies(self.bodies))
            if self.rate_hz > 0:
                options.setdefault("frequency", str(round(self.rate_hz)))
        return options


def mock_bodies(bodies: tuple[Body, ...]) -> str:
    """libmotioncapture's mock syntax for still bodies 0.1 m apart at 0.5 m height:
    ``name(x,y,z,qw,qx,qy,qz);...``."""
    return ";".join(f"{b.name}({0.1 * i:g},0,0.5,1,0,0,0)" for i, b in enumerate(bodies))


def settings_from(
    section: dict[str, Any], overrides: dict[str, Any] | None = None
) -> TrackerSettings:
    """The section's values under ``overrides`` (command-line values; None = not given)."""
    known = {
        "system", "host", "bodies", "axes", "units", "frame", "rate_hz", "latency_ms",
        "status_interval_s", "name", "options", "repeated_poses",
    }  # fmt: skip
    unknown = set(section) - known
    if unknown:
        raise ValueError(
            f"unknown key(s) {', '.join(sorted(unknown))} in [{SECTION}]; "
            f"known: {', '.join(sorted(known))}"
        )
    values = {**section, **{k: v for k, v in (overrides or {}).items() if v not in (None, [])}}
    system = str(values.get("system", ""))
    if system not in SYSTEMS:
        raise ValueError(f"tracker system {system!r}: one of {', '.join(SYSTEMS)}")
    bodies = values.get("bodies", [])
    if isinstance(bodies, str):
        bodies = [bodies]
    parsed = tuple(parse_body(str(b)) for b in bodies)
    if not parsed:
        raise ValueError("name at least one body: --body NAME[=TOOL] or [tracker] bodies")
    tools = [b.tool for b in parsed]
    if len(set(tools)) != len(tools):
        raise ValueError(f"two bodies publish as the same tool: {', '.join(tools)}")
    rate_hz, latency_ms = float(values.get("rate_hz", 0.0)), float(values.get("latency_ms", 0.0))
    interval = float(values.get("status_interval_s", 1.0))
    if rate_hz < 0 or latency_ms < 0 or not interval > 0:
        raise ValueError("rate_hz and latency_ms must be >= 0, status_interval_s positive")
    name = str(values.get("name", ""))
    if name:
        check_name("tracker bridge", name)
    options = values.get("options", {})
    if not isinstance(options, dict):
        raise ValueError(f"[{SECTION}.options] must be a table")
    axes = str(values.get("axes", "")) or DEFAULT_AXES.get(system, "x,y,z")
    repeated = str(values.get("repeated_poses", "")) or ("keep" if system == "mock" else "lost")
    if repeated not in ("lost", "keep"):
        raise ValueError(f"repeated_poses {repeated!r}: 'lost' or 'keep'")
    return TrackerSettings(
        system=system,
        host=str(values.get("host", "127.0.0.1")),
        bodies=parsed,
        frames=FrameConvention(axes, str(values.get("units", "m"))),
        frame=str(values.get("frame", "tracker")),
        rate_hz=rate_hz,
        latency_s=latency_ms / 1e3,
        status_interval_s=interval,
        name=name,
        options={str(k): str(v) for k, v in options.items()},
        repeated_poses=repeated,
    )
