"""The cell in Foxglove's own schemas (``foxglove-schemas-protobuf``), beside skillcell's.

Foxglove's 3D panel draws only its own message types, each placed by a frame id that a
transform tree must resolve. :class:`CellScene` turns what skillcell records into them, one
``(topic, message)`` list per input, for a file (:mod:`.mcap_export`,
:mod:`skillcell.service.executor.recording`) and for the live view
(:mod:`skillcell.service.executor.foxglove_live`) alike:

- ``/tf`` (``foxglove.FrameTransforms``): the frames. ``world`` is the robot base (Pinocchio's
  universe); every link of the robot model and ``tcp`` are children of ``world``, posed by
  Pinocchio's forward kinematics of each robot state (:meth:`CellScene.robot_frames`);
  ``tracker`` (``base_T_tracker`` of the calibration in use) is a child of ``world`` and
  ``workpiece`` (the calibration's ``placement``: where the taught path is laid) a child of
  ``tracker``; a tracked tool during a recording is a child of ``tracker``;
- ``/scene/robot`` (``foxglove.SceneUpdate``): the robot's look, self-contained: one entity per
  link, frame-locked to the link's frame, each mesh embedded as GLB (:mod:`.glb` says why GLB);
- ``/scene/demos``, ``/scene/skill``, ``/scene/plan``, ``/scene/trace``: the demonstrations as
  lines, the learned path coloured by the process signal (orange where it is on, brighter with
  the level; grey-blue where off) with the key points as spheres, the planned TCP path (the IK
  targets, in ``world``) and, during an execution, the executed TCP trace (from the robot's
  states, in chunks: each chunk a new entity, so the file grows linearly);
- ``/log`` (``foxglove.Log``): every Event (level as Foxglove's: the numbers are the same);
- ``/joints/state``, ``/joints/setpoint`` (``foxglove.JointStates``): joints by name, which
  Foxglove's Plot panel selects with a filter, ``/joints/state.joints[:]{name=="elbow_joint"}
  .position``.

Time: every Foxglove message's ``timestamp`` is the log time it is written at, so the panel's
transform look-ups (by message time stamp) and its playback (by log time) agree; the caller
picks the clock (docs/recording.md: one clock per file).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointState_pb2 import JointState as FoxJoint
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.ModelPrimitive_pb2 import ModelPrimitive
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
from google.protobuf.message import Message

from skillcell.learning.skill import GeneralizedTrajectory
from skillcell.proto import skillcell_pb2 as pb
from skillcell.robot.calibration import CellCalibration
from skillcell.robot.model import RobotModel
from skillcell.service.files import glb

# Frames.
WORLD = "world"  # the robot base frame
TRACKER = "tracker"
WORKPIECE = "workpiece"
TCP = "tcp"

# Topics.
TOPIC_TF = "/tf"
TOPIC_ROBOT = "/scene/robot"
TOPIC_DEMOS = "/scene/demos"
TOPIC_SKILL = "/scene/skill"
TOPIC_PLAN = "/scene/plan"
TOPIC_TRACE = "/scene/trace"
TOPIC_LOG = "/log"
TOPIC_JOINT_STATE = "/joints/state"
TOPIC_JOINT_SETPOINT = "/joints/setpoint"

#: Each topic's message type (the live view advertises these).
TOPIC_TYPES: dict[str, type[Message]] = {
    TOPIC_TF: FrameTransforms,
    TOPIC_ROBOT: SceneUpdate,
    TOPIC_DEMOS: SceneUpdate,
    TOPIC_SKILL: SceneUpdate,
    TOPIC_PLAN: SceneUpdate,
    TOPIC_TRACE: SceneUpdate,
    TOPIC_LOG: Log,
    TOPIC_JOINT_STATE: JointStates,
    TOPIC_JOINT_SETPOINT: JointStates,
}

ROBOT_COLOR = (0.45, 0.47, 0.5, 1.0)
DEMO_COLOR = (0.2, 0.6, 1.0, 0.7)
PLAN_COLOR = (0.3, 0.85, 0.4, 1.0)
TRACE_COLOR = (1.0, 0.2, 0.6, 1.0)
KEYPOINT_COLOR = (1.0, 0.9, 0.1, 1.0)
PROCESS_OFF = (0.45, 0.55, 0.7, 1.0)
TRACE_CHUNK = 50  # executed TCP points per trace entity

Item = tuple[str, Message]  # (topic, message)


def _color(rgba: Sequence[float]) -> Color:
    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _stamp(message: Message, time_ns: int) -> None:
    message.timestamp.FromNanoseconds(time_ns)


def _transform(parent: str, child: str, placement: pin.SE3, time_ns: int) -> FrameTransform:
    tf = FrameTransform(parent_frame_id=parent, child_frame_id=child)
    _stamp(tf, time_ns)
    t = placement.translation
    tf.translation.x, tf.translation.y, tf.translation.z = float(t[0]), float(t[1]), float(t[2])
    x, y, z, w = pin.Quaternion(placement.rotation).coeffs()
    tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = float(x), float(y), float(z), w
    return tf


def _entity(entity_id: str, frame: str, time_ns: int) -> SceneEntity:
    entity = SceneEntity(id=entity_id, frame_id=frame, frame_locked=True)
    _stamp(entity, time_ns)
    return entity


def _line(
    points: np.ndarray,
    thickness: float,
    color: Sequence[float] | None = None,
    colors: Iterable[Sequence[float]] | None = None,
) -> LinePrimitive:
    line = LinePrimitive(type=LinePrimitive.LINE_STRIP, thickness=thickness)
    line.pose.orientation.w = 1.0
    for x, y, z in np.asarray(points, dtype=float):
        line.points.add(x=x, y=y, z=z)
    if colors is not None:
        line.colors.extend(_color(c) for c in colors)
    else:
        line.color.CopyFrom(_color(color or DEMO_COLOR))
    return line


def process_colors(on: np.ndarray, level: np.ndarray | None) -> list[tuple[float, ...]]:
    """A colour per path sample from the learned process signal (on: orange, brighter with the
    level in 0..1; off: grey-blue)."""
    on = np.asarray(on, dtype=bool)
    level = np.ones(on.shape) if level is None else np.clip(np.nan_to_num(level, nan=1.0), 0, 1)
    return [
        (1.0, 0.35 + 0.45 * float(v), 0.05, 1.0) if state else PROCESS_OFF
        for state, v in zip(on, level, strict=True)
    ]


def log_message(event: pb.Event, time_ns: int) -> Log:
    """An Event as a ``foxglove.Log`` (name = its source, the kind before the text)."""
    message = Log(level=int(event.level), name=event.source or "skillcell")
    _stamp(message, time_ns)
    details = " ".join(f"{k}={v}" for k, v in sorted(event.details.items()))
    message.message = f"[{event.kind}] {event.message}" + (f" ({details})" if details else "")
    return message


def joint_states(
    names: Sequence[str], q: Sequence[float], qd: Sequence[float], time_ns: int
) -> JointStates:
    """Joints by name, as ``foxglove.JointStates`` (velocities where given)."""
    message = JointStates()
    _stamp(message, time_ns)
    for i, name in enumerate(names):
        joint = FoxJoint(name=name, position=float(q[i]))
        if i < len(qd):
            joint.velocity = float(qd[i])
        message.joints.append(joint)
    return message


@dataclass(frozen=True)
class LinkMesh:
    """One visual mesh of the robot: its link frame, pose in it, and GLB bytes."""

    frame: str
    frame_T_mesh: pin.SE3
    data: bytes


def link_meshes(robot: RobotModel) -> tuple[list[LinkMesh], list[str]]:
    """The robot's visual meshes as GLB, each on its link frame; the notes of meshes left out.

    A Collada mesh is drawn from its STL twin in the robot's ``collision/`` folder (as the
    meshcat preview does); a mesh with neither is left out and named in the notes.
    """
    meshes: list[LinkMesh] = []
    notes: list[str] = []
    visual = robot.visual_model
    if visual is None:
        return meshes, [f"robot {robot.name!r} has no visual meshes"]
    model = robot.model
    data = model.createData()
    q = np.array(robot.home)
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    for obj in visual.geometryObjects:
        path = Path(obj.meshPath)
        stl = path if path.suffix.lower() == ".stl" else None
        if stl is None and path.suffix.lower() == ".dae":
            twin = Path(str(path.with_suffix(".stl")).replace("/visual/", "/collision/"))
            stl = twin if twin.exists() else None
        if stl is None:
            notes.append(f"{obj.name}: no STL mesh for {path.name}")
            continue
        triangles = glb.read_stl(stl) * np.asarray(obj.meshScale, dtype=float)
        frame = model.frames[obj.parentFrame]
        joint_T_frame = frame.placement
        frame_T_mesh = joint_T_frame.inverse() * obj.placement
        meshes.append(
            LinkMesh(frame.name, frame_T_mesh, glb.glb(glb.z_up_to_y_up(triangles), ROBOT_COLOR))
        )
    return meshes, notes


class CellScene:
    """Foxglove messages of one cell: a robot model, the calibration in use, the robot's look.

    Parameters
    ----------
    robot : RobotModel
        Its links are the frames; its visual meshes the look.
    calibration : CellCalibration
        ``base_T_tracker`` and ``placement`` place the tracker and the workpiece frames.
    """

    def __init__(self, robot: RobotModel, calibration: CellCalibration) -> None:
        self.robot = robot
        self.calibration = calibration
        self._data = robot.model.createData()
        model = robot.model
        # Links (BODY frames) and the TCP: the frames the robot's states move.
        # A URDF's own "world" link is the base frame itself: ours is the root, not a child.
        self._frames = [
            (i, frame.name)
            for i, frame in enumerate(model.frames)
            if frame.type == pin.FrameType.BODY and frame.name not in ("universe", WORLD)
        ]
        self._frames.append((robot.tcp_frame_id, TCP))
        self._tf = FrameTransforms()
        for _, name in self._frames:
            self._tf.transforms.add(parent_frame_id=WORLD, child_frame_id=name)
        self._tf_parts = [(tf.timestamp, tf.translation, tf.rotation) for tf in self._tf.transforms]
        self._index = {name: i for i, name in enumerate(robot.joint_names)}
        self.meshes, self.notes = link_meshes(robot)
        self._trace: list[np.ndarray] = []
        self._trace_chunk = 0

    @property
    def frame_names(self) -> list[str]:
        """The frames :meth:`robot_frames` poses (links and ``tcp``)."""
        return [name for _, name in self._frames]

    # --- once per file ------------------------------------------------------------------------
    def static_frames(self, time_ns: int) -> Item:
        """``world`` → ``tracker`` → ``workpiece``, from the calibration."""
        message = FrameTransforms()
        message.transforms.append(
            _transform(WORLD, TRACKER, self.calibration.base_T_tracker.to_se3(), time_ns)
        )
        message.transforms.append(
            _transform(TRACKER, WORKPIECE, self.calibration.placement.to_se3(), time_ns)
        )
        return TOPIC_TF, message

    def robot_look(self, time_ns: int) -> Item:
        """The robot's meshes, one entity per mesh on its link frame (drawn as the link moves)."""
        update = SceneUpdate()
        for k, mesh in enumerate(self.meshes):
            entity = _entity(f"robot/{k}/{mesh.frame}", mesh.frame, time_ns)
            model = ModelPrimitive(media_type=glb.MEDIA_TYPE, data=mesh.data)
            t = mesh.frame_T_mesh.translation
            model.pose.position.x, model.pose.position.y, model.pose.position.z = map(float, t)
            x, y, z, w = pin.Quaternion(mesh.frame_T_mesh.rotation).coeffs()
            o = model.pose.orientation
            o.x, o.y, o.z, o.w = float(x), float(y), float(z), float(w)
            model.scale.x = model.scale.y = model.scale.z = 1.0
            entity.models.append(model)
            update.entities.append(entity)
        return TOPIC_ROBOT, update

    def demonstrations(self, demos: Iterable[tuple[str, np.ndarray]], time_ns: int) -> Item:
        """Demonstrations ``(id, positions (n, 3) in the tracker frame)`` as lines."""
        update = SceneUpdate()
        for demo_id, positions in demos:
            entity = _entity(f"demo/{demo_id}", WORKPIECE, time_ns)
            if len(positions):
                entity.lines.append(_line(positions, 0.002, DEMO_COLOR))
            update.entities.append(entity)
        return TOPIC_DEMOS, update

    def skill(self, name: str, trajectory: GeneralizedTrajectory, time_ns: int) -> list[Item]:
        """The learned path (coloured by its process signal), its key points, the planned TCP
        path (the IK targets in ``world``)."""
        times = np.asarray(trajectory.times, dtype=float)
        positions = np.asarray(trajectory.positions, dtype=float)
        path = _entity(f"skill/{name}/path", WORKPIECE, time_ns)
        if trajectory.process is not None:
            colors = process_colors(trajectory.process.on_at(times), trajectory.process.level)
            path.lines.append(_line(positions, 0.004, colors=colors))
        else:
            path.lines.append(_line(positions, 0.004, PROCESS_OFF))
        keypoints = _entity(f"skill/{name}/keypoints", WORKPIECE, time_ns)
        for x, y, z in np.asarray(trajectory.keypoint_positions, dtype=float):
            sphere = SpherePrimitive(color=_color(KEYPOINT_COLOR))
            sphere.pose.position.x, sphere.pose.position.y, sphere.pose.position.z = x, y, z
            sphere.pose.orientation.w = 1.0
            sphere.size.x = sphere.size.y = sphere.size.z = 0.012
            keypoints.spheres.append(sphere)
        update = SceneUpdate(entities=[path, keypoints])
        targets = self.calibration.trajectory_targets(trajectory)
        planned = _entity(f"skill/{name}/planned_tcp", WORLD, time_ns)
        planned.lines.append(_line(np.array([t.translation for t in targets]), 0.002, PLAN_COLOR))
        return [(TOPIC_SKILL, update), (TOPIC_PLAN, SceneUpdate(entities=[planned]))]

    # --- per message --------------------------------------------------------------------------
    def robot_frames(self, names: Sequence[str], q: Sequence[float], time_ns: int) -> Item:
        """Every link and the TCP in ``world`` by forward kinematics of ``q`` (by joint name).

        The message is this scene's own, overwritten by the next call: serialize it first.

        Raises
        ------
        ValueError
            A joint of the model is missing from ``names`` (or, unnamed, ``q`` is not one value
            per joint).
        """
        model, data = self.robot.model, self._data
        configuration = np.empty(model.nq)
        if tuple(names) == self.robot.joint_names or (not names and len(q) == model.nq):
            configuration[:] = q  # by name, or unnamed in the model's order
        else:
            given = dict(zip(names, q, strict=True))
            missing = [n for n in self.robot.joint_names if n not in given]
            if missing:
                raise ValueError(f"the state lacks joints {missing}")
            configuration[:] = [given[n] for n in self.robot.joint_names]
        pin.framesForwardKinematics(model, data, configuration)
        # One message reused, its fields overwritten in place through references to its parts
        # taken once (a new message per state cost ~0.6 ms, field look-ups ~50 us).
        message = self._tf
        sec, nsec = divmod(time_ns, 1_000_000_000)
        for (index, _), (stamp, t, r) in zip(self._frames, self._tf_parts, strict=True):
            stamp.seconds, stamp.nanos = sec, nsec
            t.x, t.y, t.z, r.x, r.y, r.z, r.w = pin.SE3ToXYZQUAT(data.oMf[index]).tolist()
        return TOPIC_TF, message  # reused: serialize it before the next call

    def trace(self, time_ns: int, flush: bool = False) -> Item | None:
        """The executed TCP trace since the last chunk, as a new entity every
        ``TRACE_CHUNK`` states (or now, with ``flush``); None while a chunk fills."""
        points = self._trace
        if len(points) < (2 if flush else TRACE_CHUNK):
            return None
        entity = _entity(f"trace/{self._trace_chunk}", WORLD, time_ns)
        entity.lines.append(_line(np.array(points), 0.003, TRACE_COLOR))
        self._trace_chunk += 1
        self._trace = [points[-1]]  # the next chunk starts where this one ends
        return TOPIC_TRACE, SceneUpdate(entities=[entity])

    def state(self, state: pb.JointState, time_ns: int) -> list[Item]:
        """A robot state: the frames, the joints by name, and the TCP trace's next chunk."""
        frames = self.robot_frames(state.joint_names, state.q, time_ns)
        items = [  # the joints first: a reader pairs each /tf with the joints just before it
            (TOPIC_JOINT_STATE, joint_states(state.joint_names, state.q, state.qd, time_ns)),
            frames,
        ]
        self._trace.append(self._data.oMf[self.robot.tcp_frame_id].translation.copy())
        chunk = self.trace(time_ns)
        if chunk is not None:
            items.append(chunk)
        return items

    def setpoint(self, setpoint: pb.JointSetpoint, time_ns: int) -> Item:
        return TOPIC_JOINT_SETPOINT, joint_states(
            setpoint.joint_names, setpoint.q, setpoint.qd, time_ns
        )

    def tool(self, sample: pb.TrackerSample, time_ns: int) -> Item:
        """A tracked tool's pose as frame ``tool/<name>`` in the tracker frame."""
        placement = pin.SE3.Identity()
        p = sample.position
        placement.translation = np.array([p.x, p.y, p.z])
        if sample.HasField("orientation"):
            o = sample.orientation
            placement.rotation = pin.Quaternion(o.w, o.x, o.y, o.z).normalized().matrix()
        message = FrameTransforms()
        message.transforms.append(_transform(TRACKER, f"tool/{sample.tool}", placement, time_ns))
        return TOPIC_TF, message

    def reset_trace(self) -> None:
        self._trace, self._trace_chunk = [], 0

    def clear_trace(self, time_ns: int) -> Item:
        """Start a new trace: the previous execution's chunks deleted (a live viewer keeps them)."""
        self.reset_trace()
        deletion = SceneEntityDeletion(type=SceneEntityDeletion.ALL)
        _stamp(deletion, time_ns)
        return TOPIC_TRACE, SceneUpdate(deletions=[deletion])
