"""The calibration procedure a client runs against the service (``skillcell calibrate``).

1. Read where the robot is (``<prefix>/robot/state``) and the prior frames: the newest stored
   calibration, else the configured ``base_T_tracker`` (and the marker at the flange).
2. Generate the poses (:func:`skillcell.robot.calibration_poses.generate_calibration_poses`):
   reachable, inside the tracker's working volume, well conditioned.
3. For each pose: ask the executor for a point-to-point joint move (``<prefix>/robot/move``,
   jerk-limited, within the limits), wait until the robot's JointState is at rest at the target,
   wait ``settle_s`` more (the tracker's latency, the arm's ringing), then average the tracker's
   samples of the marker (``<prefix>/tracker/<marker>/pose``) over ``average_s``: the mean
   position and the mean rotation (the rotation whose log6-average deviation is zero), the
   measured joints averaged likewise. A pose where the robot moved while averaging, or where the
   tracker sent too few samples, is reported as an error.
4. Send the poses to ``<prefix>/calibration/solve``: the service solves, checks and stores.
   When one pose stands out from the others (a marker half occluded, a reflection), the
   service answers ``remeasure`` naming it instead of storing: the procedure moves there and
   measures it once more, then asks again; a pose that still stands out is left out and the
   calibration solved on the rest (``Calibration.left_out`` says which and why).

The procedure is a client so that an integrator can run it from any machine on the cell's
network, and the service keeps one owner of the robot (the executor) and of the store.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np
import pinocchio as pin
import zenoh
from google.protobuf.message import DecodeError, Message

from skillcell.proto import skillcell_pb2 as pb
from skillcell.robot.calibration import CellCalibration
from skillcell.robot.calibration_poses import (
    CalibrationPoses,
    PoseGenerationError,
    PoseOptions,
    WorkingVolume,
    generate_calibration_poses,
)
from skillcell.robot.model import RobotModel
from skillcell.service.calibration.component import pose_message, pose_se3
from skillcell.service.client.session import ClientError, ServiceClient

MOVE_ATTEMPTS = 3
M = TypeVar("M", bound=Message)


class CalibrationRunError(RuntimeError):
    """The procedure cannot go on (no robot state, a move refused, no marker samples)."""


@dataclass(frozen=True)
class RunOptions:
    """Settings of the procedure (the ``[calibration]`` section's client part).

    Attributes
    ----------
    marker : str
        The marker's tool name on the tracker.
    speed_fraction : float
        Share of the limits a move uses.
    settle_s, average_s : float
        Wait after the robot is at rest; then average the tracker's samples this long.
    rest_tolerance : float
        At rest: every joint within this of the target (rad) and slower than 1e-3 rad/s.
    min_samples : int
        Fewer marker samples in the averaging window is an error.
    volume : WorkingVolume
    poses : PoseOptions
    """

    marker: str = "marker1"
    speed_fraction: float = 0.3
    settle_s: float = 0.3
    average_s: float = 0.5
    rest_tolerance: float = 1e-4
    min_samples: int = 10
    volume: WorkingVolume = field(default_factory=WorkingVolume)
    poses: PoseOptions = field(default_factory=PoseOptions)


def calibration_section_defaults() -> dict[str, object]:
    """The ``[calibration]`` config section's keys with their defaults: the procedure's
    (:class:`RunOptions`, read by ``skillcell calibrate``) and the solution's thresholds
    (``CalibrationSettings``, read by the service's calibration component)."""
    from skillcell.service.calibration.component import CalibrationSettings

    options, thresholds = RunOptions(), CalibrationSettings()
    return {
        "marker": options.marker,
        "poses": options.poses.n_poses,
        "seed": options.poses.seed,
        "speed_fraction": options.speed_fraction,
        "settle_s": options.settle_s,
        "average_s": options.average_s,
        "volume_center": list(options.volume.center),
        "volume_radius_m": options.volume.radius,
        "max_tilt_deg": options.poses.max_tilt_deg,
        "max_twist_deg": options.poses.max_twist_deg,
        "max_position_residual_mm": thresholds.max_position_residual_mm,
        "max_rotation_residual_deg": thresholds.max_rotation_residual_deg,
    }


@dataclass(frozen=True)
class MeasuredPose:
    index: int
    message: pb.CalibrationPose
    move_s: float


def average_pose(poses: list[pin.SE3]) -> tuple[pin.SE3, float]:
    """The mean of nearby poses on SE(3) (Gauss–Newton on log6 about the first), and the RMS
    position spread about it (m)."""
    mean = poses[0]
    for _ in range(5):
        step = np.mean([pin.log6(mean.actInv(p)).vector for p in poses], axis=0)
        mean = mean * pin.exp6(step)
        if np.linalg.norm(step) < 1e-12:
            break
    spread = float(
        np.sqrt(np.mean([np.sum((p.translation - mean.translation) ** 2) for p in poses]))
    )
    return mean, spread


class Sensors:
    """The robot's JointState and the marker's TrackerSamples, drained from FIFO channels."""

    def __init__(self, client: ServiceClient, marker: str) -> None:
        session = client.session
        self._states = session.declare_subscriber(
            client.keys.robot_state, zenoh.handlers.RingChannel(64)
        )
        self._marker = session.declare_subscriber(
            client.keys.tracker_pose(marker), zenoh.handlers.FifoChannel(4096)
        )
        self.marker = marker

    def close(self) -> None:
        self._states.undeclare()
        self._marker.undeclare()

    def states(self) -> list[pb.JointState]:
        """The JointStates received since the last call (the ring keeps the newest 64)."""
        return _drain(self._states, pb.JointState)

    def marker_samples(self) -> list[pb.TrackerSample]:
        """The marker's samples received since the last call."""
        return _drain(self._marker, pb.TrackerSample)

    def latest_state(self, timeout_s: float = 2.0) -> pb.JointState:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            states = self.states()
            if states:
                return states[-1]
            time.sleep(0.01)
        raise CalibrationRunError("no JointState from the robot driver: is the robot up?")


def _drain(subscriber: zenoh.Subscriber, message_type: type[M]) -> list[M]:
    """Every message waiting in a subscriber's channel; undecodable ones are skipped."""
    out = []
    while (sample := subscriber.handler.try_recv()) is not None:
        message = message_type()
        try:
            message.ParseFromString(sample.payload.to_bytes())
        except DecodeError:
            continue
        out.append(message)
    return out


def prior_frames(client: ServiceClient, configured: CellCalibration) -> tuple[pin.SE3, pin.SE3]:
    """(base_T_tracker, flange_T_marker) to plan the poses with: the newest stored calibration,
    else the configured tracker frame and the marker at the flange."""
    try:
        stored = client.query(client.keys.calibration, pb.Calibration)
    except ClientError:
        return configured.base_T_tracker.to_se3(), pin.SE3.Identity()
    return pose_se3(stored.base_T_tracker), pose_se3(stored.flange_T_marker)


def move_and_measure(
    client: ServiceClient, sensors: Sensors, index: int, q: np.ndarray, options: RunOptions
) -> MeasuredPose:
    """One pose: move there, wait at rest, average the marker (see the module docstring)."""
    began = time.monotonic()
    for attempt in range(1, MOVE_ATTEMPTS + 1):
        if move_to(client, sensors, index, q, options):
            break
        if attempt == MOVE_ATTEMPTS:
            raise CalibrationRunError(
                f"pose {index}: the robot did not come to rest at the target after "
                f"{MOVE_ATTEMPTS} moves (stopped each time: see the service's events)"
            )
    move_s = time.monotonic() - began
    time.sleep(options.settle_s)
    sensors.states()
    sensors.marker_samples()  # what was measured before at rest and settled
    time.sleep(options.average_s)
    samples = sensors.marker_samples()
    states = sensors.states()
    if len(samples) < options.min_samples:
        raise CalibrationRunError(
            f"pose {index}: {len(samples)} samples of marker {sensors.marker} in "
            f"{options.average_s:g} s (at least {options.min_samples}): is the marker visible?"
        )
    joints = np.array([s.q for s in states]) if states else np.array([q])
    if np.ptp(joints, axis=0).max() > options.rest_tolerance:
        raise CalibrationRunError(f"pose {index}: the robot moved while the marker was averaged")
    mean, spread = average_pose([pose_se3(s) for s in samples])
    message = pb.CalibrationPose(
        q=joints.mean(axis=0).tolist(), n_samples=len(samples), spread_mm=spread * 1e3
    )
    message.tracker_T_marker.CopyFrom(pose_message(mean))
    return MeasuredPose(index, message, move_s)


def move_to(
    client: ServiceClient, sensors: Sensors, index: int, q: np.ndarray, options: RunOptions
) -> bool:
    """Ask for the move and wait: True once at rest at ``q``; False when the move ended at rest
    elsewhere (a stop, e.g. robot feedback went stale on a loaded machine), so it can be asked
    again. CalibrationRunError when the executor refuses it for another reason."""
    request = pb.MoveRequest(q=q.tolist(), speed_fraction=options.speed_fraction)
    deadline = time.monotonic() + 10.0
    while True:
        reply = client.query(client.keys.robot_move, pb.ExecuteReply, request)
        if reply.accepted:
            break
        # A stop of the previous attempt may still be running: ask again shortly.
        if "another execution" not in reply.reason or time.monotonic() > deadline:
            raise CalibrationRunError(f"pose {index}: the move was refused: {reply.reason}")
        time.sleep(0.2)
    accepted = time.monotonic()
    deadline = accepted + 2.0 * reply.planned_duration + 10.0
    while time.monotonic() < deadline:
        states = sensors.states()
        if states:
            last = states[-1]
            qd = np.abs(np.array(last.qd)) if last.qd else np.zeros(1)
            at_rest = float(qd.max()) < 1e-3
            if at_rest and np.max(np.abs(np.array(last.q) - q)) < options.rest_tolerance:
                return True
            if at_rest and time.monotonic() - accepted > reply.planned_duration + 1.0:
                return False
        time.sleep(0.01)
    return False


def run_calibration(
    client: ServiceClient,
    robot: RobotModel,
    configured: CellCalibration,
    options: RunOptions,
    *,
    dry_run: bool = False,
    on_pose: Callable[[MeasuredPose, int], None] | None = None,
    on_remeasure: Callable[[pb.CalibrationReply], None] | None = None,
) -> tuple[pb.CalibrationReply, CalibrationPoses]:
    """The whole procedure; CalibrationRunError / ClientError when it cannot go on.

    ``on_pose`` is called after each measured pose (and again for a pose measured once more);
    ``on_remeasure`` with the service's ``remeasure`` reply (which pose and why) before it is.
    """
    sensors = Sensors(client, options.marker)
    try:
        start = sensors.latest_state()
        base_T_tracker, flange_T_marker = prior_frames(client, configured)
        poses = generate_calibration_poses(
            robot,
            base_T_tracker,
            options.volume,
            options.poses,
            flange_T_marker,
            q_start=np.array(start.q, dtype=float),
        )
        if isinstance(poses, PoseGenerationError):
            raise CalibrationRunError(f"no pose set: {poses.reason}")
        request = pb.CalibrationRequest(
            robot=robot.name, marker=options.marker, dry_run=dry_run, remeasure_suspect=True
        )
        for i, q in enumerate(poses.q):
            measured = move_and_measure(client, sensors, i, q, options)
            request.poses.append(measured.message)
            if on_pose is not None:
                on_pose(measured, len(poses.q))
        reply = client.query(client.keys.calibration_solve, pb.CalibrationReply, request)
        if reply.kind == "remeasure" and reply.HasField("pose"):
            # Once: a pose that stands out again is a real outlier, left out by the service.
            index = reply.pose
            if on_remeasure is not None:
                on_remeasure(reply)
            measured = move_and_measure(client, sensors, index, poses.q[index], options)
            request.poses[index].CopyFrom(measured.message)
            if on_pose is not None:
                on_pose(measured, len(poses.q))
            request.remeasure_suspect = False
            reply = client.query(client.keys.calibration_solve, pb.CalibrationReply, request)
    finally:
        sensors.close()
    return reply, poses
