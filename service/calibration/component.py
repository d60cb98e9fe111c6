"""The cell calibration in the service: solved from measured poses, versioned in SQLite, served.

Keys (see proto/keys.py and docs/service.md):

- ``<prefix>/calibration/solve``: CalibrationRequest (joint positions at rest and the tracker's
  averaged marker pose, per pose) → CalibrationReply. The service solves ``A X = Y B``
  (:func:`skillcell.robot.handeye.solve_handeye`) with its own robot model (``A`` = the flange by
  forward kinematics of the reported joints), refuses a degenerate pose set or residuals above
  the ``[calibration]`` thresholds with the reason, and stores an accepted result as a new
  version (``dry_run`` stores nothing).
- ``<prefix>/calibration``: the newest stored Calibration (``?version=N`` another); NOT_FOUND
  while none is stored.

The executor plans with the newest stored calibration (its ``base_T_tracker`` replaces the
configured one; the TCP, tool and placement frames stay the configured ones) and says which
version in its ExecuteReply and Events: :func:`current_calibration`.

The table lives beside the store's own schema and is created with ``CREATE TABLE IF NOT
EXISTS`` when the component starts (:class:`CalibrationTable`): an older data folder gains it,
an older skillcell ignores it, and the store's ``user_version`` migrations are untouched.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from google.protobuf import json_format

from skillcell.proto import skillcell_pb2 as pb
from skillcell.proto.keys import PARAM_VERSION
from skillcell.service.node.context import bad_request, not_found
from skillcell.service.storage.store import ComponentTable, NotFoundError, Store

if TYPE_CHECKING:
    import pinocchio as pin

    from skillcell.robot.calibration import CellCalibration
    from skillcell.robot.handeye import HandEyeError, HandEyeResult
    from skillcell.service.node.context import Request, ServiceContext

SOURCE = "calibration"
MAX_POSES = 200  # a solve with leave-one-out is O(n²): bound what one query can ask

_SCHEMA = """
CREATE TABLE IF NOT EXISTS cell_calibrations (
    version INTEGER PRIMARY KEY AUTOINCREMENT,
    created REAL NOT NULL,
    robot TEXT NOT NULL,
    marker TEXT NOT NULL,
    calibration TEXT NOT NULL,
    poses TEXT NOT NULL
)
"""


@dataclass(frozen=True)
class CalibrationSettings:
    """The ``[calibration]`` config section's service part (an extra section).

    Attributes
    ----------
    max_position_residual_mm, max_rotation_residual_deg : float
        A solution with a pose above either is refused.
    """

    max_position_residual_mm: float = 1.0
    max_rotation_residual_deg: float = 0.5

    @classmethod
    def from_values(cls, values: dict[str, Any]) -> CalibrationSettings:
        """From the section's values (the command's keys there are ignored); ConfigError for a
        threshold that is not a positive number."""
        from skillcell.service.node.config import ConfigError

        settings = {}
        for name in ("max_position_residual_mm", "max_rotation_residual_deg"):
            if name not in values:
                continue
            value = values[name]
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
                raise ConfigError(f"calibration.{name} must be a positive number, got {value!r}")
            settings[name] = float(value)
        return cls(**settings)


class CalibrationTable(ComponentTable):
    """Versioned cell calibrations in the service's SQLite file: the Calibration message and the
    measured poses (a CalibrationRequest) in protobuf's JSON mapping, readable with ``sqlite3``.
    ``AUTOINCREMENT``: a version number is never reused."""

    table = "cell_calibrations"
    schema = _SCHEMA

    def add(self, message: pb.Calibration, poses: pb.CalibrationRequest) -> int:
        """Store ``message`` as the next version; return it."""
        stored = pb.Calibration()
        stored.CopyFrom(message)
        stored.version = 0
        with self._store.transaction() as con:
            cursor = con.execute(
                "INSERT INTO cell_calibrations (created, robot, marker, calibration, poses) "
                "VALUES (?, ?, ?, ?, ?)",
                (
                    message.created or time.time(),
                    message.robot,
                    message.marker,
                    json_format.MessageToJson(stored, indent=None),
                    json_format.MessageToJson(poses, indent=None),
                ),
            )
        return int(cursor.lastrowid)

    def get(self, version: int | None = None) -> pb.Calibration:
        """The newest calibration (or ``version``); NotFoundError if there is none."""
        con = self._store.connection()
        if version is None:
            row = con.execute(
                "SELECT version, calibration FROM cell_calibrations ORDER BY version DESC LIMIT 1"
            ).fetchone()
            if row is None:
                raise NotFoundError("no cell calibration stored yet (run skillcell calibrate)")
        else:
            row = con.execute(
                "SELECT version, calibration FROM cell_calibrations WHERE version = ?", (version,)
            ).fetchone()
            if row is None:
                raise NotFoundError(f"no cell calibration version {version}")
        message = json_format.Parse(row[1], pb.Calibration())
        message.version = int(row[0])
        return message

    def newest_version(self) -> int:
        """0 when none is stored."""
        row = self._store.connection().execute("SELECT max(version) FROM cell_calibrations")
        value = row.fetchone()[0]
        return int(value) if value is not None else 0


# ------------------------------------------------------------------------------ conversions


def pose_message(placement: pin.SE3) -> pb.Pose:
    import pinocchio as pin

    x, y, z, w = pin.Quaternion(placement.rotation).coeffs().tolist()
    px, py, pz = placement.translation.tolist()
    return pb.Pose(
        position=pb.Vector3(x=px, y=py, z=pz), orientation=pb.Quaternion(x=x, y=y, z=z, w=w)
    )


def pose_se3(message: pb.Pose) -> pin.SE3:
    """A Pose message as SE3; ValueError for a zero or non-finite quaternion."""
    import pinocchio as pin

    q = message.orientation
    quat = np.array([q.w, q.x, q.y, q.z], dtype=float)
    p = message.position
    position = np.array([p.x, p.y, p.z], dtype=float)
    norm = float(np.linalg.norm(quat))
    if not (np.all(np.isfinite(quat)) and np.all(np.isfinite(position))) or norm < 1e-9:
        raise ValueError("a pose needs a finite position and a non-zero quaternion")
    w, x, y, z = quat / norm
    return pin.SE3(pin.Quaternion(w, x, y, z).toRotationMatrix(), position)


def calibration_message(
    result: HandEyeResult, robot: str, marker: str, version: int = 0
) -> pb.Calibration:
    """A solved calibration as the wire message (version 0: not stored)."""
    loo = result.loo_position_mm.size > 0
    used = result.used  # the figures describe the solve; a left-out pose's residual stays below
    positions, rotations = result.position_residuals_mm[used], result.rotation_residuals_deg[used]
    message = pb.Calibration(
        version=version,
        created=time.time(),
        robot=robot,
        marker=marker,
        worst_pose=result.worst_pose,
        rms_position_mm=float(np.sqrt(np.mean(positions**2))),
        max_position_mm=float(positions.max()),
        max_rotation_deg=float(rotations.max()),
        loo_max_position_mm=float(result.loo_position_mm[used].max()) if loo else 0.0,
        loo_max_rotation_deg=float(result.loo_rotation_deg[used].max()) if loo else 0.0,
        axis_spread=result.axis_spread,
        n_poses=result.n_poses,
        left_out=list(result.left_out),
        left_out_reasons=list(result.left_out_reasons),
    )
    message.base_T_tracker.CopyFrom(pose_message(result.base_T_tracker))
    message.flange_T_marker.CopyFrom(pose_message(result.flange_T_marker))
    for i in range(result.n_poses):
        message.residuals.add(
            position_mm=float(result.position_residuals_mm[i]),
            rotation_deg=float(result.rotation_residuals_deg[i]),
            loo_position_mm=float(result.loo_position_mm[i]) if loo else 0.0,
            loo_rotation_deg=float(result.loo_rotation_deg[i]) if loo else 0.0,
        )
    return message


def apply_calibration(configured: CellCalibration, message: pb.Calibration) -> CellCalibration:
    """``configured`` with the stored ``base_T_tracker`` (the other frames stay)."""
    from dataclasses import replace

    from skillcell.robot.calibration import Frame

    return replace(configured, base_T_tracker=Frame.from_se3(pose_se3(message.base_T_tracker)))


def current_calibration(store: Store, configured: CellCalibration) -> tuple[CellCalibration, int]:
    """What planning uses now: the newest stored calibration over the configured one, and its
    version (0: none stored, the configured calibration as it is)."""
    table = CalibrationTable(store, create=False)  # planning only reads: no write lock
    if not table.exists():
        return configured, 0
    try:
        message = table.get()
    except NotFoundError:
        return configured, 0
    return apply_calibration(configured, message), int(message.version)


def calibration_toml(configured: CellCalibration, message: pb.Calibration) -> str:
    """The calibration file (``[robot] calibration``) with the stored ``base_T_tracker``."""
    calibration = apply_calibration(configured, message)
    lines = [
        f"# cell calibration version {message.version} ({message.robot}, marker "
        f"{message.marker or '-'}, {message.n_poses} poses, RMS {message.rms_position_mm:.3f} mm)"
    ]
    for name, frame in calibration.to_dict().items():
        lines.append(f"[{name}]")
        lines.append("position = [" + ", ".join(repr(float(v)) for v in frame["position"]) + "]")
        lines.append(
            "quaternion = [" + ", ".join(repr(float(v)) for v in frame["quaternion"]) + "]"
        )
        lines.append("")
    return "\n".join(lines)


# ------------------------------------------------------------------------------ the component


def solve_request(
    request: pb.CalibrationRequest,
    robot: Any,
    settings: CalibrationSettings,
) -> HandEyeResult | HandEyeError:
    """Solve a CalibrationRequest with ``robot`` (a RobotModel): ``A`` by forward kinematics of
    the flange (the robot's TCP frame must be the flange)."""
    from skillcell.robot.handeye import HandEyeError, HandEyeOptions, solve_handeye

    options = HandEyeOptions(
        max_position_residual_mm=(
            request.max_position_residual_mm
            if request.HasField("max_position_residual_mm")
            else settings.max_position_residual_mm
        ),
        max_rotation_residual_deg=(
            request.max_rotation_residual_deg
            if request.HasField("max_rotation_residual_deg")
            else settings.max_rotation_residual_deg
        ),
    )
    a_list, b_list = [], []
    data = robot.new_data()
    for i, pose in enumerate(request.poses):
        q = np.array(pose.q, dtype=float)
        if q.shape != (robot.n_joints,) or not np.all(np.isfinite(q)):
            return HandEyeError(
                "invalid_input",
                f"pose {i}: {robot.n_joints} finite joint values needed, got {q.shape[0]}",
                pose=i,
            )
        try:
            b_list.append(pose_se3(pose.tracker_T_marker))
        except ValueError as error:
            return HandEyeError("invalid_input", f"pose {i}: {error}", pose=i)
        a_list.append(robot.tcp_pose(q, data))
    return solve_handeye(a_list, b_list, options)


class Calibrator:
    """Component: the ``calibration`` and ``calibration/solve`` queryables."""

    name = "calibration"

    def start(self, ctx: ServiceContext) -> None:
        from skillcell.robot.model import RobotModel

        self._ctx = ctx
        self._lock = threading.Lock()  # one solve at a time
        self.table = CalibrationTable(ctx.store)
        self.settings = CalibrationSettings.from_values(ctx.config.section("calibration"))
        self.robot = RobotModel.load(ctx.config.robot.name)  # TCP = flange
        ctx.declare_queryable(ctx.keys.calibration, self._on_get, source=SOURCE)
        ctx.declare_queryable(ctx.keys.calibration_solve, self._on_solve, source=SOURCE)

    def close(self) -> None:
        """Nothing to stop: the context undeclares the queryables."""

    def _on_get(self, request: Request) -> pb.Calibration:
        try:
            return self.table.get(request.integer(PARAM_VERSION))
        except NotFoundError as error:
            raise not_found(str(error)) from error

    def _on_solve(self, request: Request) -> pb.CalibrationReply:
        from skillcell.robot.handeye import HandEyeError

        if not request.is_concrete:
            raise bad_request(f"{request.key}: solve needs the concrete key, no wildcards")
        message = request.message(pb.CalibrationRequest)
        if message.robot and message.robot != self.robot.name:
            raise bad_request(f"this cell drives robot {self.robot.name!r}, not {message.robot!r}")
        for name in ("max_position_residual_mm", "max_rotation_residual_deg"):
            value = getattr(message, name)
            if message.HasField(name) and not (math.isfinite(value) and value > 0):
                raise bad_request(f"{name} must be a positive number, got {value!r}")
        if len(message.poses) > MAX_POSES:
            raise bad_request(f"at most {MAX_POSES} poses, got {len(message.poses)}")
        with self._lock:
            result = solve_request(message, self.robot, self.settings)
            if isinstance(result, HandEyeError):
                reply = pb.CalibrationReply(accepted=False, reason=result.reason, kind=result.kind)
                if result.pose is not None:
                    reply.pose = result.pose
                if result.result is not None:
                    reply.calibration.CopyFrom(
                        calibration_message(result.result, self.robot.name, message.marker)
                    )
                self._ctx.events.warning(
                    SOURCE, "calibration.refused", result.reason, refusal=result.kind
                )
                return reply
            calibration = calibration_message(result, self.robot.name, message.marker)
            suspect = result.suspect_pose
            if message.remeasure_suspect and suspect is not None:
                reason = (
                    f"pose {suspect} stands out from the others "
                    f"({result.left_out_reasons[0]}): measure it again"
                )
                self._ctx.events.warning(SOURCE, "calibration.remeasure", reason, pose=suspect)
                return pb.CalibrationReply(
                    accepted=False,
                    kind="remeasure",
                    reason=reason,
                    calibration=calibration,
                    pose=suspect,
                )
            if not message.dry_run:
                calibration.version = self.table.add(calibration, message)
        self._ctx.events.info(
            SOURCE,
            "calibration.solved" if message.dry_run else "calibration.stored",
            f"cell calibration {'(dry run)' if message.dry_run else f'v{calibration.version}'}: "
            f"{calibration.n_poses} poses, RMS {calibration.rms_position_mm:.3f} mm, worst pose "
            f"{calibration.worst_pose}"
            + "".join(
                f"; pose {i} left out: {why}"
                for i, why in zip(calibration.left_out, calibration.left_out_reasons, strict=True)
            ),
            version=calibration.version,
            rms_position_mm=f"{calibration.rms_position_mm:.4f}",
            max_rotation_deg=f"{calibration.max_rotation_deg:.4f}",
        )
        return pb.CalibrationReply(accepted=True, calibration=calibration)

    def contribute_status(self, status: pb.ServiceStatus) -> None:
        component = status.components.add(name=self.name)
        version = self.table.newest_version()
        component.details["version"] = str(version) if version else "none (configured frames)"
