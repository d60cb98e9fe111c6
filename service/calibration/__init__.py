"""The cell calibration in the service; the math is :mod:`skillcell.robot.handeye`.

:mod:`.component` solves, versions and serves it; :mod:`.procedure` is what ``skillcell
calibrate`` runs against the service (poses, marker samples, the request).
"""
