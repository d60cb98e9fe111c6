"""The ``physics`` driver kind: the cell's robot simulated by MuJoCo, under a joint position servo.

MuJoCo (the ``mujoco`` wheel, 3.x) compiles the cell robot's own URDF from example-robot-data
(:func:`skillcell.robot.model.example_robot_urdf`): its link masses and inertias, gravity, and
the joints' damping and friction where the URDF gives them (UR5's says 0: then the
``[driver.physics]`` figures apply, and an armature for the reflected rotor inertia). The URDF's
``<visual>`` and ``<collision>`` elements are removed before compiling: MuJoCo reads no COLLADA
meshes (UR5's visuals are ``.dae``), and a robot alone in the cell collides with nothing, so the
simulation is collision-free and needs no ``<compiler meshdir=...>``.

Why MuJoCo over pybullet: MuJoCo's Python wheel is the engine itself (26 MB against pybullet's
103 MB), its model exposes the joint-space inertia and the bias forces (``qfrc_bias``: gravity,
Coriolis) for the servo's own inverse dynamics, ``mj_step1`` / ``mj_step2`` let the servo read
the state and apply its torque inside one physics step as a real drive does, and it is
maintained (pybullet's last release is from 2022).

The servo, as real joint drives run it, every physics step (``timestep_s``, 2 kHz by default):

    tau = Kp (q_ref - q) + Kd (qd_ref - qd) + qfrc_bias(q, qd)           # PD + gravity comp.
          [+ M(q) qdd_ref + damping qd_ref + friction tanh(qd_ref / 1e-3)]   # feed-forward
    tau = clip(tau, -effort_limit, effort_limit)                          # counted when it bites

with ``qd_ref = 0`` in the D term without feed-forward, ``q_ref`` interpolated between the
setpoints from their own velocity and acceleration, and Kp, Kd from a bandwidth and damping
ratio per joint on the joint-space inertia at home. The published state is MuJoCo's joints,
never an echo of the setpoint. The physics advances by the runner's clock (whole steps), so a
late cycle finds the robot where it would be.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import numba
import numpy as np

from skillcell.robot.model import RobotModel, RobotModelError, example_robot_urdf
from skillcell.service.drivers.contract import (
    Command,
    DriverFault,
    DriverInfo,
    JointMeasurement,
    ProcessState,
    RobotDriver,
    not_realtime,
    realtime,
)
from skillcell.service.drivers.settings import PhysicsSettings

# A write may advance at most this many steps (a cycle 25 ms late at 2 kHz): past it the
# runner was stalled, and catching up at once would be a jump, not a simulation.
MAX_STEPS_PER_WRITE = 50
FRICTION_SMOOTHING = 1e-3  # rad/s: tanh width of the Coulomb friction compensation


def mujoco_model(urdf: Path, timestep_s: float) -> Any:
    """The URDF compiled by MuJoCo without its meshes (see the module docstring).

    Raises ValueError when MuJoCo cannot compile it.
    """
    import mujoco

    xml = urdf.read_text()
    xml = re.sub(r"<(visual|collision)\b.*?</\1>", "", xml, flags=re.S)
    xml = re.sub(r"<(visual|collision)\b[^>]*/>", "", xml)
    compiler = '<mujoco><compiler discardvisual="true" fusestatic="false"/></mujoco>'
    xml = xml.replace("</robot>", compiler + "</robot>", 1)
    model = mujoco.MjModel.from_xml_string(xml)
    model.opt.timestep = timestep_s
    return model


class PhysicsDriver(RobotDriver):
    """The cell robot in MuJoCo behind the driver contract.

    Parameters
    ----------
    robot : RobotModel
        The cell's robot (joint names, effort limits; its URDF is loaded by name).
    home : array, shape (n_joints,)
        Start configuration (rad), at rest.
    settings : PhysicsSettings
    period_s : float
        The control period: a setpoint is interpolated for at most two of them.
    urdf : Path, optional
        Another URDF than example-robot-data's for ``robot.name``.
    """

    kind = "physics"

    def __init__(
        self,
        robot: RobotModel,
        home: np.ndarray,
        settings: PhysicsSettings,
        period_s: float,
        urdf: Path | None = None,
    ) -> None:
        self.robot = robot
        self._period_cap = 2 * period_s
        self.settings = settings
        self.urdf = urdf
        self.home = np.array(home, dtype=float)
        self.state = JointMeasurement.at_rest(self.home)
        self.effort_limit = np.array(robot.model.effortLimit, dtype=float)
        self.process = ProcessState()
        self.saturated_steps = 0
        self.saturations = np.zeros(robot.n_joints, dtype=np.int64)  # steps clipped, per joint
        self.max_effort_ratio = np.zeros(robot.n_joints)
        self._servo_error = np.zeros(1)
        self.steps = 0
        self.late_steps_dropped = 0

    # ------------------------------------------------------------------ not real-time

    @not_realtime
    def configure(self) -> DriverFault | None:
        import mujoco

        settings = self.settings
        if not 0 < settings.timestep_s <= 0.001:
            return DriverFault("bad_settings", "timestep_s must be in (0, 0.001]: 1 kHz or more")
        if not settings.bandwidth_hz > 0 or not settings.damping_ratio > 0:
            return DriverFault("bad_settings", "bandwidth_hz and damping_ratio must be > 0")
        try:
            urdf = self.urdf or example_robot_urdf(self.robot.name)
            model = mujoco_model(urdf, settings.timestep_s)
        except (OSError, ValueError, RobotModelError) as error:
            return DriverFault("model", f"MuJoCo cannot load the robot's URDF: {error}")
        names = [model.joint(i).name for i in range(model.njnt)]
        missing = [n for n in self.robot.joint_names if n not in names]
        if missing or model.nv != self.robot.n_joints:
            return DriverFault(
                "model",
                f"MuJoCo's joints {names} are not the robot's arm joints "
                f"{list(self.robot.joint_names)}",
            )
        self.model, self.data = model, mujoco.MjData(model)
        self._qpos = np.array([model.joint(n).qposadr[0] for n in self.robot.joint_names])
        self._dof = np.array([model.joint(n).dofadr[0] for n in self.robot.joint_names])
        # The URDF's damping and friction where it gives them, else the settings'.
        dof = self._dof
        for field_name, value in (
            ("dof_damping", settings.damping),
            ("dof_frictionloss", settings.friction),
            ("dof_armature", settings.armature),
        ):
            values = getattr(model, field_name)
            values[dof] = np.where(values[dof] > 0, values[dof], value)
        self.damping = model.dof_damping[dof].copy()
        self.friction = model.dof_frictionloss[dof].copy()
        self.data.qpos[self._qpos] = self.home
        mujoco.mj_forward(model, self.data)
        inertia = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, self.data, inertia)
        omega = 2 * math.pi * settings.bandwidth_hz
        diagonal = inertia.diagonal()[dof]
        self.kp = diagonal * omega**2
        self.kd = 2 * settings.damping_ratio * diagonal * omega
        self._mujoco = mujoco
        self._buffer = np.zeros(model.nv)
        self._qdd_full = np.zeros(model.nv)
        self._hold_reference(self.home)
        self.read(0.0)
        return None

    @not_realtime
    def info(self) -> DriverInfo:
        return DriverInfo(
            self.kind,
            self.robot.joint_names,
            f"MuJoCo {self._mujoco.__version__} {self.robot.name} at "
            f"{1 / self.settings.timestep_s:g} Hz with",
            {
                "servo_bandwidth_hz": f"{self.settings.bandwidth_hz:g}",
                "feedforward": str(self.settings.feedforward).lower(),
            },
        )

    @not_realtime
    def activate(self, now: float) -> DriverFault | None:
        self._origin = now
        return None

    @not_realtime
    def deactivate(self) -> None:
        self.process.set(False, 0.0)

    @not_realtime
    def figures(self) -> dict[str, Any]:
        return {
            "engine": f"mujoco {self._mujoco.__version__}",
            "timestep_s": self.settings.timestep_s,
            "feedforward": self.settings.feedforward,
            "bandwidth_hz": self.settings.bandwidth_hz,
            "kp": [round(float(v), 3) for v in self.kp],
            "kd": [round(float(v), 3) for v in self.kd],
            "steps": self.steps,
            "torque_saturated_steps": self.saturated_steps,
            "torque_saturations_by_joint": self.saturations.tolist(),
            "max_effort_ratio": [round(float(v), 4) for v in self.max_effort_ratio],
            "max_servo_error_rad": self.max_servo_error,
            "late_steps_dropped": self.late_steps_dropped,
            "process_switches": self.process.switches,
        }

    # ------------------------------------------------------------------ real-time

    @realtime
    def read(self, now: float) -> DriverFault | None:
        self.state = JointMeasurement(
            self.data.qpos[self._qpos].copy(), self.data.qvel[self._dof].copy()
        )
        return None

    @realtime
    def write(self, command: Command | None, now: float) -> DriverFault | None:
        # Up to now under the reference in force since the last write; the new setpoint is
        # the reference from now on (what a drive does with a command it receives).
        due = round((now - self._origin) / self.settings.timestep_s) - self.steps
        if due > MAX_STEPS_PER_WRITE:
            self.late_steps_dropped += due - MAX_STEPS_PER_WRITE
            self._origin += (due - MAX_STEPS_PER_WRITE) * self.settings.timestep_s
            due = MAX_STEPS_PER_WRITE
        for _ in range(max(due, 0)):
            self._servo_step()
        if command is not None:
            self._ref = (command.q, command.qd, command.qdd)
            self._ref_steps = 0
        return None

    @realtime
    def hold(self, now: float) -> DriverFault | None:
        self._hold_reference(self.data.qpos[self._qpos].copy())
        return None

    @realtime
    def set_process(self, on: bool, level: float) -> DriverFault | None:
        self.process.set(on, level)
        return None

    # ------------------------------------------------------------------ the servo

    def _hold_reference(self, q: np.ndarray) -> None:
        zero = np.zeros_like(q)
        self._ref = (q, zero, zero)
        self._ref_steps = 0

    def _servo_step(self) -> None:
        mujoco, model, data, dof = self._mujoco, self.model, self.data, self._dof
        mujoco.mj_step1(model, data)  # positions and velocities: M(q), qfrc_bias
        q_ref, qd_ref, qdd_ref = self._ref
        tau_s = self._ref_steps * self.settings.timestep_s
        moving = tau_s <= self._period_cap  # past it the stream is late: hold that point
        if self.settings.feedforward and moving:
            self._qdd_full[dof] = qdd_ref
            mujoco.mj_mulM(model, data, self._buffer, self._qdd_full)
        else:
            self._buffer[:] = 0.0
        saturated = _servo_torque(
            (data.qpos, data.qvel, data.qfrc_bias, self._buffer, data.qfrc_applied),
            (self._qpos, dof),
            (q_ref, qd_ref, qdd_ref, min(tau_s, self._period_cap), moving),
            (self.kp, self.kd, self.damping, self.friction, self.effort_limit),
            self.settings.feedforward,
            (self.saturations, self.max_effort_ratio, self._servo_error),
        )
        self.saturated_steps += saturated
        mujoco.mj_step2(model, data)
        self.steps += 1
        self._ref_steps += 1

    @property
    def max_servo_error(self) -> float:
        """Largest |q_ref - q| over every physics step so far (rad)."""
        return float(self._servo_error[0])


@numba.njit(cache=True)
def _servo_torque(engine, index, reference, gains, feedforward, stats) -> int:  # pragma: no cover
    """The joint torques of one servo step into ``qfrc_applied``; 1 when one was clipped.

    In named groups (ruckig-style value tuples): ``engine`` MuJoCo's arrays (qpos, qvel,
    qfrc_bias, M·qdd_ref, qfrc_applied), ``index`` the arm joints' qpos and dof addresses,
    ``reference`` the setpoint (q, qd, qdd, time since it, moving), ``gains`` (Kp, Kd, damping,
    friction, effort limit), ``stats`` (saturations per joint, max effort ratio, max error).
    Compiled: on 6-vectors each numpy call costs more than the physics step.
    """
    qpos, qvel, bias, m_qdd, applied = engine
    qpos_at, dof_at = index
    q_ref, qd_ref, qdd_ref, tau_s, moving = reference
    kp, kd, damping, friction, effort = gains
    saturations, max_ratio, max_error = stats
    clipped = 0
    for j in range(q_ref.shape[0]):
        qd_j = qd_ref[j] + qdd_ref[j] * tau_s if moving else 0.0
        target = q_ref[j] + qd_ref[j] * tau_s + 0.5 * qdd_ref[j] * tau_s * tau_s
        error = target - qpos[qpos_at[j]]
        tau = kp[j] * error + bias[dof_at[j]]
        if feedforward:
            tau += kd[j] * (qd_j - qvel[dof_at[j]]) + m_qdd[dof_at[j]]
            tau += damping[j] * qd_j + friction[j] * np.tanh(qd_j / FRICTION_SMOOTHING)
        else:
            tau -= kd[j] * qvel[dof_at[j]]
        ratio = abs(tau) / effort[j]
        if ratio > max_ratio[j]:
            max_ratio[j] = ratio
        if ratio > 1.0:
            saturations[j] += 1
            clipped = 1
            tau = effort[j] if tau > 0 else -effort[j]
        applied[dof_at[j]] = tau
        if abs(error) > max_error[0]:
            max_error[0] = abs(error)
    return clipped
