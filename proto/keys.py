"""Every Zenoh key expression skillcell uses, built from the configured prefix.

The prefix is ``skillcell/<cell>`` (default cell ``cell1``). Names that become one key chunk
(cell, tool, skill) must be plain identifiers so that they can never act as wildcards or add
chunks; :func:`check_name` enforces it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

DEFAULT_CELL = "cell1"
ROOT = "skillcell"

# A chunk name: letters, digits, '_', '-', '.', not starting with '.' or '-'.
_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}$")

# Chunks under <prefix>/demos that are not skill names.
RESERVED_DEMO_CHUNKS = frozenset({"record"})

# Selector parameters understood by the library queryables (documented in docs/service.md).
PARAM_ENCODING = "encoding"  # "json" | "protobuf": reply encoding for payload-less gets
PARAM_VERSION = "version"  # skills/<name>: which version (default latest)
PARAM_TRAJECTORY = "trajectory"  # skills/<name>: "true" adds trajectory and key points
PARAM_ALL_VERSIONS = "all"  # skills: "true" lists every version, not only the latest
PARAM_DELETE = "delete"  # skills/<name>?delete=<version>, demos?delete=<demo id>
PARAM_STATE = "state"  # demos: filter by state name (complete, incomplete, ...)


# ``--cell '*'``: every cell. Fleet-wide keys replace the cell chunk with this wildcard.
ALL_CELLS = "*"


def fleet_key(suffix: str) -> str:
    """``skillcell/*/<suffix>``: the same key on every cell (``skills``, ``status``...)."""
    return f"{ROOT}/{ALL_CELLS}/{suffix}"


def cell_of_key(key: str) -> str | None:
    """The cell chunk of a concrete ``skillcell/<cell>/...`` key, or None."""
    chunks = key.split("/")
    if len(chunks) < 2 or chunks[0] != ROOT or not _NAME.match(chunks[1]):
        return None
    return chunks[1]


class InvalidNameError(ValueError):
    """A cell, tool or skill name that cannot be one key-expression chunk."""


def check_name(kind: str, name: str) -> str:
    """Return ``name`` if it is a valid single key chunk, else raise InvalidNameError."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise InvalidNameError(
            f"invalid {kind} name {name!r}: use 1-64 letters, digits, '_', '-' or '.', "
            "starting with a letter, digit or '_'"
        )
    return name


def check_skill_name(name: str) -> str:
    """Like :func:`check_name`, also refusing chunks reserved under ``<prefix>/demos``."""
    check_name("skill", name)
    if name in RESERVED_DEMO_CHUNKS:
        raise InvalidNameError(f"invalid skill name {name!r}: reserved")
    return name


@dataclass(frozen=True)
class Keys:
    """The key space of one cell. Build with ``Keys.for_cell("cell1")`` or ``Keys(prefix)``."""

    prefix: str = f"{ROOT}/{DEFAULT_CELL}"

    @classmethod
    def for_cell(cls, cell: str = DEFAULT_CELL) -> Keys:
        return cls(f"{ROOT}/{check_name('cell', cell)}")

    def __post_init__(self) -> None:
        chunks = self.prefix.split("/")
        if not self.prefix or any(not c or "*" in c or "$" in c for c in chunks):
            raise InvalidNameError(f"invalid key prefix {self.prefix!r}")

    # --- tracker ------------------------------------------------------------------------
    def tracker_pose(self, tool: str) -> str:
        """Stream of TrackerSample for one tool."""
        return f"{self.prefix}/tracker/{check_name('tool', tool)}/pose"

    @property
    def tracker_pose_all(self) -> str:
        """Subscription matching every tool's pose stream."""
        return f"{self.prefix}/tracker/*/pose"

    def tool_of_tracker_key(self, key: str) -> str | None:
        """The tool chunk of a concrete tracker key, or None if ``key`` is not one."""
        head = f"{self.prefix}/tracker/"
        if not key.startswith(head) or not key.endswith("/pose"):
            return None
        tool = key[len(head) : -len("/pose")]
        return tool if tool and "/" not in tool else None

    def tracker_status(self, bridge: str) -> str:
        """Published by a tracker bridge (``skillcell tracker``): its ComponentStatus. Under
        ``tracker/``, so a tracker device's access-control rights (``tracker/**``) cover it."""
        return f"{self.prefix}/tracker/{check_name('tracker bridge', bridge)}/status"

    @property
    def tracker_status_all(self) -> str:
        """Subscription matching every tracker bridge's status."""
        return f"{self.prefix}/tracker/*/status"

    # --- demonstrations -----------------------------------------------------------------
    @property
    def record(self) -> str:
        """Queryable: RecordRequest -> RecordReply."""
        return f"{self.prefix}/demos/record"

    @property
    def demos(self) -> str:
        """Queryable: DemoList of every demonstration (``?delete=<id>`` deletes one)."""
        return f"{self.prefix}/demos"

    def demos_of(self, skill: str) -> str:
        """Queryable: DemoList of one skill's demonstrations."""
        return f"{self.prefix}/demos/{check_skill_name(skill)}"

    @property
    def demos_of_any(self) -> str:
        return f"{self.prefix}/demos/*"

    # --- skill library ------------------------------------------------------------------
    @property
    def skills(self) -> str:
        """Queryable: SkillList (latest version of each skill; ``?all=true`` every version)."""
        return f"{self.prefix}/skills"

    def skill(self, name: str) -> str:
        """Queryable: Skill (``?version=N``, ``?trajectory=true``, ``?delete=<version>``)."""
        return f"{self.prefix}/skills/{check_skill_name(name)}"

    @property
    def skill_any(self) -> str:
        return f"{self.prefix}/skills/*"

    def learn(self, name: str) -> str:
        """Queryable: LearnRequest -> LearnReport."""
        return f"{self.prefix}/skills/{check_skill_name(name)}/learn"

    @property
    def learn_any(self) -> str:
        return f"{self.prefix}/skills/*/learn"

    def copy(self, name: str) -> str:
        """Queryable (skill copy): SkillCopyRequest -> SkillCopyReply, on the target cell."""
        return f"{self.prefix}/skills/{check_skill_name(name)}/copy"

    @property
    def copy_any(self) -> str:
        return f"{self.prefix}/skills/*/copy"

    def execute(self, name: str) -> str:
        """Queryable (executor): ExecuteRequest -> ExecuteReply."""
        return f"{self.prefix}/skills/{check_skill_name(name)}/execute"

    @property
    def execute_any(self) -> str:
        return f"{self.prefix}/skills/*/execute"

    def skill_of_key(self, key: str, suffix: str = "") -> str | None:
        """The skill chunk of ``<prefix>/skills/<name>[/suffix]``, or None."""
        head = f"{self.prefix}/skills/"
        tail = f"/{suffix}" if suffix else ""
        if not key.startswith(head) or (tail and not key.endswith(tail)):
            return None
        name = key[len(head) : len(key) - len(tail)]
        return name if name and "/" not in name else None

    def skill_of_demos_key(self, key: str) -> str | None:
        """The skill chunk of ``<prefix>/demos/<skill>``, or None (also for ``demos/record``)."""
        head = f"{self.prefix}/demos/"
        if not key.startswith(head):
            return None
        name = key[len(head) :]
        if not name or "/" in name or name in RESERVED_DEMO_CHUNKS:
            return None
        return name

    # --- robot (executor) ---------------------------------------------------------------
    @property
    def robot_stop(self) -> str:
        """Queryable (executor): StopRequest -> StopReply, a jerk-limited stop."""
        return f"{self.prefix}/robot/stop"

    @property
    def robot_pause(self) -> str:
        """Queryable (executor): StopRequest -> StopReply, pause the running motion
        (jerk-limited, to rest on the path)."""
        return f"{self.prefix}/robot/pause"

    @property
    def robot_resume(self) -> str:
        """Queryable (executor): StopRequest -> StopReply, resume a paused motion."""
        return f"{self.prefix}/robot/resume"

    @property
    def robot_move(self) -> str:
        """Queryable (executor): MoveRequest -> ExecuteReply, a point-to-point joint move."""
        return f"{self.prefix}/robot/move"

    @property
    def robot_setpoint(self) -> str:
        """Published stream (executor): JointSetpoint."""
        return f"{self.prefix}/robot/setpoint"

    @property
    def robot_io(self) -> str:
        """Published stream (executor, to the tool's I/O): ProcessCommand."""
        return f"{self.prefix}/robot/io"

    @property
    def robot_state(self) -> str:
        """Subscribed stream (executor, from the robot driver): JointState."""
        return f"{self.prefix}/robot/state"

    # --- cell calibration ---------------------------------------------------------------
    @property
    def calibration(self) -> str:
        """Queryable (calibration): Calibration, the newest stored one (``?version=N``)."""
        return f"{self.prefix}/calibration"

    @property
    def calibration_solve(self) -> str:
        """Queryable (calibration): CalibrationRequest -> CalibrationReply (solve, store)."""
        return f"{self.prefix}/calibration/solve"

    # --- recordings ---------------------------------------------------------------------
    @property
    def export(self) -> str:
        """Queryable (exporter): an MCAP file of demos, a skill or an execution (selector
        parameters; docs/recording.md), reply encoding ``application/mcap``."""
        return f"{self.prefix}/export"

    # --- service ------------------------------------------------------------------------
    @property
    def events(self) -> str:
        """Published: Event."""
        return f"{self.prefix}/events"

    @property
    def status(self) -> str:
        """Queryable: ServiceStatus."""
        return f"{self.prefix}/status"

    @property
    def alive_service(self) -> str:
        """Liveliness token of the running service."""
        return f"{self.prefix}/alive/service"

    def alive(self, name: str) -> str:
        """Liveliness token of another participant (``sim-robot``, ``tracker``...)."""
        return f"{self.prefix}/alive/{check_name('participant', name)}"

    def alive_driver(self, driver_id: str) -> str:
        """Liveliness token of the robot driver ``driver_id`` while it runs (its JointStates
        carry the same id)."""
        return f"{self.prefix}/alive/driver/{check_name('driver id', driver_id)}"
