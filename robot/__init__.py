"""The robot layer: model, limits, calibration, IK along a path, ruckig setpoints, preview.

Also what a cell needs around the setpoints whoever runs them: limits derated for streaming
(:meth:`JointLimits.derated`), the calibration file (:meth:`CellCalibration.load`), the
jerk-limited stop (:class:`StopPlanner`) and the driver-side :class:`SetpointLimitChecker`.

Pinocchio's model/data split (:meth:`RobotModel.new_data`), frame notation in names
(``base_T_tracker``, ``flange_T_tcp``), and errors as values: :func:`plan_motion` returns a
:class:`MotionPlan` or a :class:`PlanError`; :class:`SetpointStream` follows ruckig's per-cycle
``update()`` shape. See docs/robot.md. No Zenoh here.

Names load on first use (``lazy_loader``): the preview's web-server process imports no Pinocchio.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach(
    __name__,
    submod_attrs={
        "calibration": ["CalibrationError", "CellCalibration", "Frame"],
        "calibration_poses": [
            "CalibrationPoses",
            "PoseGenerationError",
            "PoseOptions",
            "WorkingVolume",
            "generate_calibration_poses",
        ],
        "handeye": ["HandEyeError", "HandEyeOptions", "HandEyeResult", "solve_handeye"],
        "ik": ["IKOptions", "IKResult", "IKSolver"],
        "joint_move": ["JointMove", "plan_joint_move"],
        "limit_check": ["LimitViolation", "SetpointLimitChecker"],
        "limits": ["JointLimits", "LimitsError"],
        "model": ["RobotModel", "RobotModelError", "RobotPreset"],
        "otg": ["JointReference", "Phase", "Setpoint", "SetpointStream", "TimeScaleLimits"],
        "path_ik": ["JointPath", "PathIKFailure", "PathIKOptions", "PathIKSolver"],
        "plan": ["MotionPlan", "PlanError", "plan_motion"],
        "preview": ["Preview", "PreviewError", "Workpiece"],
        "resample": ["DensePath", "densify"],
        "stop": ["StopPlanner", "configure_stop"],
        "timing": ["Slowdown", "TimedReference", "TimingError", "time_parametrize"],
    },
)
