"""The robot's kinematic model: Pinocchio model + visual geometry, arm joints only, a TCP frame.

Pinocchio separates the model (constant, shareable) from the data (scratch buffers): a
:class:`RobotModel` is immutable after loading, and every thread or user asks for its own data with
:meth:`RobotModel.new_data`.
"""

from __future__ import annotations

import functools
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin


class RobotModelError(ValueError):
    """A robot could not be loaded (unknown name, bad URDF, missing frame)."""


@dataclass(frozen=True)
class RobotPreset:
    """What example-robot-data does not say about a robot: its flange and a home posture."""

    flange_frame: str
    home: tuple[float, ...]


#: Robots of example-robot-data known to work, with their flange frame and a home posture.
PRESETS: dict[str, RobotPreset] = {
    "ur5": RobotPreset("tool0", (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)),
    "ur10": RobotPreset("tool0", (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)),
    "panda": RobotPreset("panda_link8", (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)),
    "kinova": RobotPreset("j2s6s200_end_effector", (0.0, 2.9, 1.3, 4.2, 1.4, 0.0)),
}

TCP_FRAME = "skillcell_tcp"

# Continuous joints have two configuration coordinates (cos, sin) in Pinocchio; the planner and
# ruckig want one angle per joint, so they become revolute joints with this range.
_CONTINUOUS_RANGE = 2.0 * math.pi


class RobotModel:
    """An arm's kinematics: joint limits, the flange, a tool centre point (TCP) frame.

    Build it with :meth:`load` (example-robot-data name) or :meth:`from_urdf`. Joints that are not
    on the chain from the base to the flange (grippers' fingers) are locked, and continuous joints
    become revolute joints of range ±2π, so that ``nq == nv`` and a configuration is a plain
    vector of joint angles.

    Attributes
    ----------
    name : str
        Robot name (preset name or URDF file stem).
    model : pinocchio.Model
        The reduced kinematic model; it has an extra frame ``skillcell_tcp`` on the flange.
    visual_model : pinocchio.GeometryModel or None
        Visual meshes, for the preview.
    flange_frame : str
        Name of the flange frame in the model.
    tcp_frame_id : int
        Index of the TCP frame in ``model.frames``.
    joint_names : tuple of str
        Names of the arm joints, in configuration order.
    lower, upper : array, shape (n_joints,)
        Joint position limits (rad), from the model.
    velocity_limit : array, shape (n_joints,)
        Joint velocity limits (rad/s), from the model.
    home : array, shape (n_joints,)
        A comfortable posture (the preset's, else the middle of the limits).
    """

    def __init__(
        self,
        name: str,
        model: pin.Model,
        visual_model: pin.GeometryModel | None,
        flange_frame: str,
        flange_T_tcp: pin.SE3 | None = None,
        home: np.ndarray | None = None,
    ) -> None:
        if not model.existFrame(flange_frame):
            raise RobotModelError(f"robot {name!r} has no frame {flange_frame!r}")
        self._arm_model = model
        model = pin.Model(model)
        flange_id = model.getFrameId(flange_frame)
        flange = model.frames[flange_id]
        self.flange_T_tcp = flange_T_tcp.copy() if flange_T_tcp is not None else pin.SE3.Identity()
        placement = flange.placement * self.flange_T_tcp
        model.addFrame(
            pin.Frame(TCP_FRAME, flange.parentJoint, flange_id, placement, pin.FrameType.OP_FRAME)
        )
        self.name = name
        self.model = model
        self.visual_model = visual_model
        self.flange_frame = flange_frame
        self.tcp_frame_id = model.getFrameId(TCP_FRAME)
        self.joint_names = tuple(model.names[1:])
        self.lower = np.array(model.lowerPositionLimit, dtype=float)
        self.upper = np.array(model.upperPositionLimit, dtype=float)
        self.velocity_limit = np.array(model.velocityLimit, dtype=float)
        if home is None:
            home = 0.5 * (self.lower + self.upper)
        self.home = np.clip(np.asarray(home, dtype=float), self.lower, self.upper)
        self.home.setflags(write=False)
        for array in (self.lower, self.upper, self.velocity_limit):
            array.setflags(write=False)

    # --- construction -----------------------------------------------------------------------

    @classmethod
    def load(cls, name: str = "ur5", flange_T_tcp: pin.SE3 | None = None) -> RobotModel:
        """Load a robot of example-robot-data by name (``ur5``, ``ur10``, ``panda``, ``kinova``)."""
        preset = PRESETS.get(name)
        if preset is None:
            known = ", ".join(sorted(PRESETS))
            raise RobotModelError(f"unknown robot {name!r}; known robots: {known}")
        urdf, package_dirs = _example_robot_urdf(name)
        return cls.from_urdf(
            urdf,
            package_dirs=list(package_dirs),
            flange_frame=preset.flange_frame,
            flange_T_tcp=flange_T_tcp,
            home=np.array(preset.home),
            name=name,
        )

    @classmethod
    def from_urdf(
        cls,
        urdf: str | Path,
        package_dirs: list[str] | None = None,
        flange_frame: str | None = None,
        flange_T_tcp: pin.SE3 | None = None,
        home: np.ndarray | None = None,
        name: str | None = None,
        with_meshes: bool = True,
    ) -> RobotModel:
        """Load a user URDF; ``package_dirs`` are searched for ``package://`` meshes.

        ``flange_frame`` defaults to the last frame of the model. A file is parsed once per
        process (again when it changes): the service's components each load the cell's robot,
        ~0.4 s a parse. The visual meshes are shared between those models, read only.
        """
        path = Path(urdf)
        try:
            mtime_ns = path.stat().st_mtime_ns
        except OSError as error:
            raise RobotModelError(f"cannot load URDF {path}: {error}") from error
        full, visual, flange_frame = _parsed_urdf(
            str(path), mtime_ns, tuple(package_dirs or ()), flange_frame, with_meshes
        )
        return cls(name or path.stem, full, visual, flange_frame, flange_T_tcp, home)

    def with_tcp(self, flange_T_tcp: pin.SE3) -> RobotModel:
        """The same robot with another TCP on the flange."""
        return RobotModel(
            self.name,
            self._arm_model,
            self.visual_model,
            self.flange_frame,
            flange_T_tcp,
            self.home,
        )

    # --- queries ------------------------------------------------------------------------------

    @property
    def n_joints(self) -> int:
        return int(self.model.nq)

    def new_data(self) -> pin.Data:
        """Fresh Pinocchio scratch data; one per thread or user."""
        return self.model.createData()

    def tcp_pose(self, q: np.ndarray, data: pin.Data | None = None) -> pin.SE3:
        """Forward kinematics: the TCP pose in the robot base frame."""
        data = data if data is not None else self.new_data()
        pin.forwardKinematics(self.model, data, np.asarray(q, dtype=float))
        return pin.updateFramePlacement(self.model, data, self.tcp_frame_id).copy()

    def tcp_positions(self, qs: np.ndarray, data: pin.Data | None = None) -> np.ndarray:
        """TCP positions for many configurations, array shape (n, 3)."""
        data = data if data is not None else self.new_data()
        out = np.empty((len(qs), 3))
        for i, q in enumerate(np.asarray(qs, dtype=float)):
            pin.forwardKinematics(self.model, data, q)
            out[i] = pin.updateFramePlacement(self.model, data, self.tcp_frame_id).translation
        return out

    def within_limits(self, q: np.ndarray, margin: float = 0.0) -> bool:
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.lower + margin) and np.all(q <= self.upper - margin))

    def random_configuration(self, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
        """A uniformly random configuration inside the limits shrunk by ``margin``."""
        return rng.uniform(self.lower + margin, self.upper - margin)

    def __repr__(self) -> str:
        return f"RobotModel({self.name!r}, joints={self.n_joints}, flange={self.flange_frame!r})"


def _continuous_to_revolute(xml: str) -> str:
    """Turn ``continuous`` joints into revolute joints limited to ±2π (one angle per joint)."""

    def replace(match: re.Match[str]) -> str:
        block = match.group(0).replace('type="continuous"', 'type="revolute"')
        limit = f'lower="{-_CONTINUOUS_RANGE}" upper="{_CONTINUOUS_RANGE}"'
        if "<limit" in block:
            block = re.sub(r"\s(lower|upper)=\"[^\"]*\"", "", block)
            block = block.replace("<limit", f"<limit {limit}", 1)
        else:
            block = block.replace(
                "</joint>", f'<limit {limit} effort="100" velocity="1.0"/></joint>'
            )
        return block

    return re.sub(r"<joint[^>]*type=\"continuous\".*?</joint>", replace, xml, flags=re.S)


def example_robot_urdf(name: str) -> Path:
    """The URDF file of an example-robot-data robot (``ur5``...), as :meth:`RobotModel.load`
    reads it: for a physics engine that loads the same robot (its inertias, effort limits).

    Raises RobotModelError for a robot example-robot-data does not have as a URDF.
    """
    return _example_robot_urdf(name)[0]


@functools.cache
def _example_robot_urdf(name: str) -> tuple[Path, tuple[str, ...]]:
    """An example-robot-data robot's URDF and the folders its ``package://`` meshes are in.

    From the loader class's attributes: instantiating a loader builds the whole robot (~0.4 s),
    which :meth:`RobotModel.from_urdf` does again.
    """
    from example_robot_data.robots_loader import ROBOTS
    from example_robot_data.utils import getModelPath

    loader = ROBOTS.get(name)
    if loader is None or not loader.urdf_filename:
        raise RobotModelError(f"example-robot-data has no URDF robot {name!r}")
    relative = Path(loader.path) / loader.urdf_subpath / loader.urdf_filename
    model_path = Path(loader.model_path or getModelPath(str(relative)))
    # URDFs say package://example-robot-data/robots/...: search the share folder too.
    return model_path / relative, (str(model_path), str(model_path.resolve().parents[1]))


@functools.lru_cache(maxsize=8)
def _parsed_urdf(
    urdf: str,
    mtime_ns: int,
    package_dirs: tuple[str, ...],
    flange_frame: str | None,
    with_meshes: bool,
) -> tuple[pin.Model, pin.GeometryModel | None, str]:
    """The URDF's arm model (joints off the flange's chain locked), its visual geometry and the
    flange frame; cached per file version (``mtime_ns``)."""
    path = Path(urdf)
    try:
        xml = _continuous_to_revolute(path.read_text())
        full = pin.buildModelFromXML(xml)
    except (OSError, RuntimeError, ValueError) as error:
        raise RobotModelError(f"cannot load URDF {path}: {error}") from error
    visual = None
    if with_meshes:
        try:
            visual = pin.buildGeomFromUrdfString(
                full, xml, pin.GeometryType.VISUAL, package_dirs=list(package_dirs)
            )
        except (RuntimeError, ValueError):
            visual = None  # Meshes are for the preview only; kinematics work without them.
    if flange_frame is None:
        flange_frame = full.frames[len(full.frames) - 1].name
    if not full.existFrame(flange_frame):
        raise RobotModelError(f"URDF {path} has no frame {flange_frame!r}")
    # Lock every joint that does not move the flange (fingers, extra axes).
    chain = set()
    joint = full.frames[full.getFrameId(flange_frame)].parentJoint
    while joint > 0:
        chain.add(joint)
        joint = full.parents[joint]
    to_lock = [j for j in range(1, full.njoints) if j not in chain]
    if to_lock:
        reference = pin.neutral(full)
        if visual is not None:
            full, visual = pin.buildReducedModel(full, visual, to_lock, reference)
        else:
            full = pin.buildReducedModel(full, to_lock, reference)
    if full.nq != full.nv or full.nq == 0:
        raise RobotModelError(f"URDF {path}: unsupported joint types (nq={full.nq}, nv={full.nv})")
    return full, visual, flange_frame
