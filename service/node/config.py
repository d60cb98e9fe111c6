"""The service configuration: TOML file over defaults, one dataclass per section.

``skillcell config --default`` prints :func:`default_toml` and the components' extra sections.
Unknown keys in a known section are errors (typos must not pass silently); unknown top-level
sections are kept in :attr:`Config.extra` for components that bring their own section.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from skillcell.proto.keys import DEFAULT_CELL, ROOT, Keys, check_name

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


S = TypeVar("S")


class ConfigError(ValueError):
    """A configuration file or value that cannot be used."""


@dataclass
class ServiceSection:
    cell: str = DEFAULT_CELL
    # Key prefix; empty means "skillcell/<cell>".
    prefix: str = ""
    # Folder for the SQLite store; relative paths are relative to the working directory.
    data_dir: str = ".skillcell"


@dataclass
class ZenohSection:
    mode: str = "peer"
    listen: list[str] = field(default_factory=lambda: [DEFAULT_ENDPOINT])
    connect: list[str] = field(default_factory=list)
    multicast_scouting: bool = False
    # A full Zenoh json5 config (TLS, access control...). listen/connect above still apply
    # when set explicitly on the command line.
    config_file: str = ""
    # How long to wait for connect endpoints to come up before reporting it.
    connect_timeout_s: float = 3.0


@dataclass
class RecorderSection:
    # Tracker rate used to detect gaps (occlusions): dt > gap_factor / nominal_rate_hz.
    nominal_rate_hz: float = 100.0
    gap_factor: float = 3.0
    # A sample more than this after the previous valid one (a clock gone wrong, t = 1e308) is
    # rejected on its own, and the samples after it are checked against the clock as it was.
    # A demonstration paused longer than this ends: start a new recording.
    max_gap_s: float = 60.0
    # Samples with |position| at or above this (metres) are rejected as wrong units.
    max_position_m: float = 100.0
    # Samples reach SQLite at least this often, or every flush_samples samples per open
    # recording.
    flush_interval_s: float = 0.05
    flush_samples: int = 100
    # A STOP naming an end_time waits at most this long for samples still in flight.
    stop_grace_s: float = 0.5


LEARNER_SCHEDULERS = ("idle", "batch", "normal")


@dataclass
class LearnerSection:
    # LearnConfig preset ("painting", "peening") used when a LearnRequest names no task; empty:
    # LearnConfig() itself, whose key-point cluster count is chosen from the data.
    task: str = ""
    # Niceness added to the learning worker process (0 = same priority as the service).
    nice: int = 10
    # Linux scheduling class of the worker: "idle" (SCHED_IDLE: runs only on CPU time nothing
    # else wants, so the 1 kHz setpoint loop is not delayed by learning; see docs/execution.md),
    # "batch" (SCHED_BATCH) or "normal".
    scheduler: str = "idle"
    # CPUs kept free of learning while a robot motion runs (the lowest-numbered; at least one
    # CPU always stays with learning; 0: learning may use every CPU all the time).
    reserved_cpus: int = 1
    timeout_s: float = 600.0
    # Learning jobs that may run at once (each one a worker process).
    max_jobs: int = 1
    start_method: str = "spawn"
    # Keep a worker process between requests (imports done, numba's kernels loaded): a worker
    # started per request paid ~10 s of start, imports and cache load before learning.
    keep_worker: bool = True
    # Start and warm a worker when the service starts (compiles the kernels into numba's cache
    # on a fresh install, at idle priority, while demonstrations are recorded).
    warm_up: bool = True


@dataclass
class RobotSection:
    name: str = "ur5"
    # Cell calibration file (robot base in the tracker frame); empty: identity placement.
    calibration: str = ""
    control_rate_hz: float = 500.0
    stale_feedback_ms: float = 100.0
    # Default speed scale of an execution (0 < s <= 1).
    speed_scale: float = 0.5
    # SCHED_FIFO priority (1..99) of the control process, sim-robot and the service's Zenoh
    # threads, where allowed (root or CAP_SYS_NICE; else normal scheduling, and status says
    # why); 0: normal scheduling. Below the kernel's threaded interrupts (50), as ros2_control.
    realtime_priority: int = 40
    # The process signal's switches go out on <prefix>/robot/io this much ahead of their point
    # on the path (a spray gun's opening time, e.g. 40); 0: with the setpoint of that point.
    process_lead_ms: float = 0.0
    # Trust nothing on the wire (docs/security.md): the executor follows only the JointStates
    # of this driver (JointState.driver_id, liveliness token <prefix>/alive/driver/<id>); any
    # other publisher on robot/state is an ERROR Event, and no motion starts or goes on while
    # one was heard within foreign_hold_ms.
    driver_id: str = "sim"
    foreign_hold_ms: float = 1000.0
    # A state more than this from the previous one (any joint, per state) is refused.
    max_state_jump_rad: float = 0.2
    # A motion starts from this many consecutive states of the driver, within
    # start_tolerance_rad of the last state commanded or seen at rest.
    start_confirm_samples: int = 5
    start_tolerance_rad: float = 0.05
    # Measured minus commanded during a motion, any joint, above this: a jerk-limited stop.
    # Commanded: the nearest setpoint sent within stale_feedback_ms (the round trip's latency
    # is not an error). `skillcell demo` measured 0.0035 rad (idle) to 0.036 rad (load ~10).
    max_tracking_error_rad: float = 0.15


@dataclass
class LimitsSection:
    # Fractions of the model's joint limits used for setpoints (0 < f <= 1).
    position_margin_rad: float = 0.01
    velocity_scale: float = 0.5
    acceleration_scale: float = 0.5
    # Absolute limits (rad/s^2, rad/s^3) applied to every joint.
    max_acceleration: float = 5.0
    max_jerk: float = 50.0


@dataclass
class PreviewSection:
    enabled: bool = True
    host: str = "127.0.0.1"
    port: int = 7000


@dataclass
class RecordingSection:
    # Record every skill execution to an MCAP file in <data_dir>/<folder> (docs/recording.md).
    enabled: bool = True
    folder: str = "recordings"
    # Retention, at start and after each recording: files older than max_age_days go, then
    # the oldest until the folder holds at most max_total_mb.
    max_total_mb: float = 2048.0
    max_age_days: float = 30.0
    # One recording takes no more messages beyond this size (its metadata counts them).
    max_file_mb: float = 512.0
    # After an execution ends, messages still in flight are taken this long.
    linger_s: float = 0.3
    # `skillcell export --remote`: a file larger than this is refused with its size.
    max_export_mb: float = 64.0
    # Remote exports built at once; more are refused BUSY. Each is CPU and memory (up to
    # max_export_mb) in the service's process, beside the robot's feedback (docs/recording.md).
    max_parallel_exports: int = 2


@dataclass
class Ros2Section:
    # The ROS 2 bridge over rmw_zenoh (docs/ros2.md): off unless enabled.
    enabled: bool = False
    # ROS_DOMAIN_ID of the ROS 2 side (0..232).
    domain_id: int = 0
    # The bridge's ROS 2 node: name and namespace ("" or "/a/b"); topics not starting with "/"
    # are in that namespace.
    node_name: str = "skillcell"
    namespace: str = ""
    # sensor_msgs/msg/JointState: the executor's setpoints and the robot's executed states.
    setpoint_topic: str = "joint_setpoints"
    state_topic: str = "joint_states"
    # geometry_msgs/msg/PoseStamped in: recorded as tracker samples of pose_tool.
    pose_topic: str = "tracker_pose"
    pose_tool: str = "tool"
    # ROS names of the robot's joints, in the executor's order; empty: the executor's names.
    joint_names: list[str] = field(default_factory=list)
    # QoS of the bridge's publishers and subscription: "reliable" or "best_effort", KEEP_LAST
    # with this depth, VOLATILE.
    reliability: str = "reliable"
    depth: int = 10
    # JointState samples per topic and second at most (the 500 Hz streams are thinned to it);
    # 0: every sample.
    max_rate_hz: float = 100.0


@dataclass
class FoxgloveSection:
    # Foxglove's own schemas beside ours (docs/recording.md): in every execution recording and
    # export, and live over foxglove-sdk's WebSocket server (docs/recording.md).
    record: bool = True
    # Robot frames (/tf) and joints (/joints/*) per second at most in a recording (0: every
    # state; Foxglove interpolates between transforms; /robot/state keeps every state).
    record_rate_hz: float = 100.0
    # The live view: off unless enabled (it costs the service CPU for every connected
    # viewer's streams, and anyone who reaches the port sees the cell: docs/security.md).
    enabled: bool = False
    host: str = "127.0.0.1"
    port: int = 8765
    # Live robot frames and joints per second at most (events always).
    rate_hz: float = 30.0
    # Foxglove services a viewer may call: any of "stop", "pause", "resume"; empty: read-only.
    services: list[str] = field(default_factory=list)


FOXGLOVE_SERVICES = ("stop", "pause", "resume")


@dataclass
class Config:
    service: ServiceSection = field(default_factory=ServiceSection)
    zenoh: ZenohSection = field(default_factory=ZenohSection)
    recorder: RecorderSection = field(default_factory=RecorderSection)
    learner: LearnerSection = field(default_factory=LearnerSection)
    robot: RobotSection = field(default_factory=RobotSection)
    limits: LimitsSection = field(default_factory=LimitsSection)
    preview: PreviewSection = field(default_factory=PreviewSection)
    recording: RecordingSection = field(default_factory=RecordingSection)
    ros2: Ros2Section = field(default_factory=Ros2Section)
    foxglove: FoxgloveSection = field(default_factory=FoxgloveSection)
    # Sections this module does not know, as parsed.
    extra: dict[str, Any] = field(default_factory=dict)
    # Where the file came from (for messages); None for defaults.
    source: str | None = None

    @property
    def prefix(self) -> str:
        return self.service.prefix or f"{ROOT}/{self.service.cell}"

    @property
    def keys(self) -> Keys:
        return Keys(self.prefix)

    @property
    def data_dir(self) -> Path:
        return Path(self.service.data_dir).expanduser()

    @property
    def shown_data_dir(self) -> str:
        """The data folder as any client may see it (``status``, Events): as configured when
        relative to the service's working directory (``.skillcell``), else ``<data>``, as
        error replies show it; never the host's absolute path."""
        configured = self.service.data_dir
        if not configured or configured.startswith("~") or Path(configured).is_absolute():
            return "<data>"
        return configured

    def hide_paths(self, text: str) -> str:
        """``text`` with the data folder's path, in any form, shown as ``<data>`` (for a reply,
        an Event or status: nothing a client sees names a path of the host)."""
        data = self.data_dir
        # Longest first: a relative form replaced first would leave its parents in the text.
        for form in sorted({str(data.resolve()), str(data.absolute()), str(data)}, key=len)[::-1]:
            if len(form) > 1:
                text = text.replace(form, "<data>")
        return text

    def section(self, name: str) -> dict[str, Any]:
        """A section as a plain dict, known or extra (for components with their own section)."""
        if name in _SECTION_TYPES:
            return dataclasses.asdict(getattr(self, name))
        return dict(self.extra.get(name, {}))


_SECTION_TYPES: dict[str, type] = {
    "service": ServiceSection,
    "zenoh": ZenohSection,
    "recorder": RecorderSection,
    "learner": LearnerSection,
    "robot": RobotSection,
    "limits": LimitsSection,
    "preview": PreviewSection,
    "recording": RecordingSection,
    "ros2": Ros2Section,
    "foxglove": FoxgloveSection,
}


def load(path: str | Path | None = None) -> Config:
    """Defaults, overlaid with the TOML file at ``path`` when given."""
    if path is None:
        return validate(Config())
    file = Path(path)
    try:
        with file.open("rb") as handle:
            data = tomllib.load(handle)
    except FileNotFoundError as exc:
        raise ConfigError(f"config file {file} not found") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {file} is not valid TOML: {exc}") from exc
    config = from_dict(data)
    config.source = str(file)
    return config


def from_dict(data: dict[str, Any]) -> Config:
    """Build a validated Config from parsed TOML."""
    config = Config()
    for name, values in data.items():
        section_type = _SECTION_TYPES.get(name)
        if section_type is None:
            config.extra[name] = values
            continue
        if not isinstance(values, dict):
            raise ConfigError(f"[{name}] must be a table")
        setattr(config, name, build_section(name, section_type, values))
    return validate(config)


def build_section(name: str, section_type: type[S], values: dict[str, Any]) -> S:
    """``values`` (a TOML table) over ``section_type``'s defaults; ConfigError for an unknown
    key or a value of the wrong type (the drivers' own tables are read the same way)."""
    defaults = section_type()
    known = {f.name: f for f in dataclasses.fields(section_type)}
    kwargs: dict[str, Any] = {}
    for key, value in values.items():
        if key not in known:
            raise ConfigError(f"unknown key {key!r} in [{name}]; known: {', '.join(sorted(known))}")
        expected = getattr(defaults, key)
        kwargs[key] = _coerce(f"{name}.{key}", value, expected)
    return dataclasses.replace(defaults, **kwargs)


def _coerce(label: str, value: Any, expected: Any) -> Any:
    if isinstance(expected, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{label} must be true or false, got {value!r}")
        return value
    if isinstance(expected, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{label} must be an integer, got {value!r}")
        return value
    if isinstance(expected, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{label} must be a number, got {value!r}")
        return float(value)
    if isinstance(expected, str):
        if not isinstance(value, str):
            raise ConfigError(f"{label} must be a string, got {value!r}")
        return value
    if isinstance(expected, list):
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{label} must be a list of strings, got {value!r}")
        return list(value)
    raise ConfigError(f"{label}: unsupported value {value!r}")


def validate(config: Config) -> Config:
    """Check values that would otherwise fail late; return ``config``."""
    try:
        check_name("cell", config.service.cell)
        Keys(config.prefix).alive_driver(config.robot.driver_id)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    if not config.robot.driver_id:
        raise ConfigError('robot.driver_id must name the robot\'s driver (e.g. "sim")')
    if config.zenoh.mode not in ("peer", "client", "router"):
        raise ConfigError(f"zenoh.mode must be peer, client or router, got {config.zenoh.mode!r}")
    positive = {
        "zenoh.connect_timeout_s": config.zenoh.connect_timeout_s,
        "recorder.nominal_rate_hz": config.recorder.nominal_rate_hz,
        "recorder.gap_factor": config.recorder.gap_factor,
        "recorder.max_gap_s": config.recorder.max_gap_s,
        "recorder.max_position_m": config.recorder.max_position_m,
        "recorder.flush_interval_s": config.recorder.flush_interval_s,
        "recorder.flush_samples": config.recorder.flush_samples,
        "recorder.stop_grace_s": config.recorder.stop_grace_s,
        "learner.timeout_s": config.learner.timeout_s,
        "learner.max_jobs": config.learner.max_jobs,
        "robot.control_rate_hz": config.robot.control_rate_hz,
        "robot.stale_feedback_ms": config.robot.stale_feedback_ms,
        "robot.foreign_hold_ms": config.robot.foreign_hold_ms,
        "robot.max_state_jump_rad": config.robot.max_state_jump_rad,
        "robot.start_confirm_samples": config.robot.start_confirm_samples,
        "robot.start_tolerance_rad": config.robot.start_tolerance_rad,
        "robot.max_tracking_error_rad": config.robot.max_tracking_error_rad,
        "limits.max_acceleration": config.limits.max_acceleration,
        "limits.max_jerk": config.limits.max_jerk,
        "recording.max_total_mb": config.recording.max_total_mb,
        "recording.max_age_days": config.recording.max_age_days,
        "recording.max_file_mb": config.recording.max_file_mb,
        "recording.max_export_mb": config.recording.max_export_mb,
        "recording.max_parallel_exports": config.recording.max_parallel_exports,
    }
    for label, value in positive.items():
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"{label} must be positive, got {value!r}")
    _validate_ranges(config)
    _validate_ros2(config.ros2)
    _validate_foxglove(config.foxglove)
    return config


def _validate_ranges(config: Config) -> None:
    """The settings with a range or a set of values (fractions, priorities, names)."""
    fractions = {
        "robot.speed_scale": config.robot.speed_scale,
        "limits.velocity_scale": config.limits.velocity_scale,
        "limits.acceleration_scale": config.limits.acceleration_scale,
    }
    for label, value in fractions.items():
        if not 0 < value <= 1:
            raise ConfigError(f"{label} must be in (0, 1], got {value!r}")
    if config.learner.start_method not in ("spawn", "forkserver"):
        raise ConfigError("learner.start_method must be spawn or forkserver")
    if not 0 <= config.learner.nice <= 19:
        raise ConfigError("learner.nice must be in 0..19")
    if config.learner.reserved_cpus < 0:
        raise ConfigError(f"learner.reserved_cpus must be >= 0, got {config.learner.reserved_cpus}")
    if config.learner.task not in ("", "painting", "peening"):
        raise ConfigError(
            f"learner.task must be painting, peening or empty, got {config.learner.task!r}"
        )
    if config.learner.scheduler not in LEARNER_SCHEDULERS:
        raise ConfigError(
            f"learner.scheduler must be one of {', '.join(LEARNER_SCHEDULERS)}, "
            f"got {config.learner.scheduler!r}"
        )
    lead = config.robot.process_lead_ms
    if not (math.isfinite(lead) and 0 <= lead <= 1000):
        raise ConfigError(f"robot.process_lead_ms must be in 0..1000, got {lead!r}")
    if not 0 <= config.robot.realtime_priority <= 99:
        raise ConfigError(
            f"robot.realtime_priority must be in 0..99, got {config.robot.realtime_priority}"
        )
    if not (math.isfinite(config.recording.linger_s) and config.recording.linger_s >= 0):
        raise ConfigError(f"recording.linger_s must be >= 0, got {config.recording.linger_s!r}")
    folder = config.recording.folder
    if not folder or Path(folder).is_absolute() or ".." in Path(folder).parts:
        raise ConfigError(
            f"recording.folder must be a folder name inside the data folder, got {folder!r}"
        )
    if not 0 < config.preview.port < 65536:
        raise ConfigError(f"preview.port must be a TCP port, got {config.preview.port}")


def _validate_foxglove(section: FoxgloveSection) -> None:
    if not 0 < section.port < 65536:
        raise ConfigError(f"foxglove.port must be a TCP port, got {section.port}")
    for label in ("record_rate_hz", "rate_hz"):
        value = getattr(section, label)
        if not (math.isfinite(value) and value >= 0):
            raise ConfigError(f"foxglove.{label} must be >= 0, got {value!r}")
    unknown = [s for s in section.services if s not in FOXGLOVE_SERVICES]
    if unknown:
        raise ConfigError(
            f"foxglove.services: unknown {unknown}; known: {', '.join(FOXGLOVE_SERVICES)}"
        )


# A ROS 2 name: tokens of letters, digits and '_' (not starting with a digit) joined by '/'.
_ROS_TOKEN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
ROS2_RELIABILITY = ("reliable", "best_effort")


def _ros_name(label: str, name: str, *, absolute: bool | None = None) -> None:
    """``name`` is a ROS 2 topic or namespace name (``absolute``: must / must not start with
    '/'; None: either); ConfigError naming ``label`` otherwise."""
    body = name[1:] if name.startswith("/") else name
    if absolute is True and not name.startswith("/"):
        raise ConfigError(f"{label} must start with '/', got {name!r}")
    if absolute is False and name.startswith("/"):
        raise ConfigError(f"{label} must not start with '/', got {name!r}")
    if not body or not all(_ROS_TOKEN.match(token) for token in body.split("/")):
        raise ConfigError(
            f"{label} must be a ROS 2 name (letters, digits, '_' between '/'), got {name!r}"
        )


def _validate_ros2(section: Ros2Section) -> None:
    if not 0 <= section.domain_id <= 232:
        raise ConfigError(f"ros2.domain_id must be in 0..232, got {section.domain_id}")
    if not _ROS_TOKEN.match(section.node_name):
        raise ConfigError(f"ros2.node_name must be a ROS 2 node name, got {section.node_name!r}")
    if section.namespace:
        _ros_name("ros2.namespace", section.namespace, absolute=True)
    for label in ("setpoint_topic", "state_topic", "pose_topic"):
        _ros_name(f"ros2.{label}", getattr(section, label))
    if section.setpoint_topic == section.state_topic:
        raise ConfigError(
            f"ros2.setpoint_topic and ros2.state_topic are both {section.state_topic!r}"
        )
    try:
        check_name("tool", section.pose_tool)
    except ValueError as exc:
        raise ConfigError(f"ros2.pose_tool: {exc}") from exc
    if any(not name for name in section.joint_names):
        raise ConfigError("ros2.joint_names must not hold empty names")
    if len(set(section.joint_names)) != len(section.joint_names):
        raise ConfigError(f"ros2.joint_names repeats a name: {section.joint_names}")
    if section.reliability not in ROS2_RELIABILITY:
        raise ConfigError(
            f"ros2.reliability must be reliable or best_effort, got {section.reliability!r}"
        )
    if section.depth < 1:
        raise ConfigError(f"ros2.depth must be >= 1, got {section.depth}")
    if not (math.isfinite(section.max_rate_hz) and section.max_rate_hz >= 0):
        raise ConfigError(f"ros2.max_rate_hz must be >= 0, got {section.max_rate_hz}")


def default_toml() -> str:
    """The known sections' defaults as commented TOML (``skillcell config --default`` adds
    the components' extra sections: :func:`skillcell.service.commands.config_cmd.
    default_config`)."""
    return to_toml(Config())


_COMMENTS = {
    "service": "Cell identity and where data lives.",
    "zenoh": "Zenoh session. config_file: a full json5 Zenoh config (TLS, access control).",
    "recorder": "Tracker sample validation and batching to disk.",
    "learner": "Learning worker processes.",
    "robot": "Robot and execution (read by the executor). driver_id: the only driver whose "
    "JointStates are followed (docs/security.md, trust nothing on the wire).",
    "limits": "Joint limits applied to setpoints (read by the executor).",
    "preview": "meshcat preview; binds loopback unless host says otherwise.",
    "recording": "MCAP recordings of executions, their retention, remote export size.",
    "ros2": "ROS 2 bridge over rmw_zenoh (docs/ros2.md); needs the ros2 extra.",
    "foxglove": "Foxglove schemas in recordings; the live view (docs/recording.md).",
    "calibration": "Hand-eye calibration: `skillcell calibrate`, and what a solution must meet.",
    "tracker": "The motion-capture bridge `skillcell tracker` (docs/trackers.md).",
}


def to_toml(config: Config) -> str:
    """Serialize ``config`` as TOML that :func:`load` reads back: the known sections, then the
    extra ones (components' own sections) as they were read."""
    lines: list[str] = []
    for name in _SECTION_TYPES:
        lines.extend(_table(name, dataclasses.asdict(getattr(config, name))))
    for name, values in config.extra.items():
        lines.extend(_table(name, values))
    return "\n".join(lines)


def _table(name: str, values: dict[str, Any]) -> list[str]:
    """A section's lines: its comment, its header, its keys, then its sub-tables."""
    lines = [f"# {_COMMENTS.get(name.split('.')[0], 'An extra section, read by its component.')}"]
    lines.append(f"[{name}]")
    tables = {k: v for k, v in values.items() if isinstance(v, dict)}
    lines.extend(f"{k} = {_toml_value(v)}" for k, v in values.items() if k not in tables)
    lines.append("")
    for key, table in tables.items():
        lines.extend(_table(f"{name}.{key}", table)[1:])  # one comment per section
    return lines


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        escaped = value.replace("\\", "\\\\").replace('"', '\\"')
        return f'"{escaped}"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")
