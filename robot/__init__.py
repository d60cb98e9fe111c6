"""The robot layer: model, limits, calibration, IK along a path, ruckig setpoints, preview.

The service's entry is :func:`robot.plan.plan_motion`; see docs/robot.md.
"""
