"""Synthetic hand-eye pose sets for the solver's tests and the screen benchmark.

Flange poses in front of a robot (no robot model: any rigid poses will do for ``A_i X = Y B_i``),
the tracker's measurements of a marker on the flange with the sim tracker's noise model
(:class:`skillcell.service.sim.marker.MarkerTruth`), and a measurement spoiled as a reflection
or a half-occluded marker spoils it. Used by tests/robot/test_robot_handeye.py and
benchmarks/calibration_screen.py.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from skillcell.service.sim.marker import MarkerTruth

#: The truth the sets are measured against: ``Y = base_T_tracker``, ``X = flange_T_marker``.
Y_TRUE = pin.SE3(pin.rpy.rpyToMatrix(0.02, -0.03, 1.6), np.array([0.47, 0.01, -0.24]))
X_TRUE = pin.SE3(pin.rpy.rpyToMatrix(0.17, -0.09, 0.52), np.array([0.03, -0.02, 0.06]))


def flange_poses(n: int, seed: int = 0, tilt_deg: float = 35.0) -> list[pin.SE3]:
    """``n`` flange poses ``A_i`` in front of the robot (within ±0.12 m of one point), tilted by
    ``tilt_deg`` about random horizontal axes and twisted by up to ±1 rad."""
    rng = np.random.default_rng(seed)
    poses = []
    for _ in range(n):
        heading = rng.uniform(0, 2 * math.pi)
        tilt = pin.exp3(
            np.array([math.cos(heading), math.sin(heading), 0.0]) * math.radians(tilt_deg)
        )
        twist = pin.exp3(np.array([0.0, 0.0, rng.uniform(-1.0, 1.0)]))
        position = np.array([0.45, 0.0, 0.1]) + rng.uniform(-0.12, 0.12, 3)
        poses.append(pin.SE3(tilt @ np.diag([1.0, -1.0, -1.0]) @ twist, position))
    return poses


def measurements(
    a_list: list[pin.SE3], noise_mm: float = 0.0, noise_deg: float = 0.0, seed: int = 1
) -> list[pin.SE3]:
    """``B_i`` for each ``A_i`` against :data:`Y_TRUE`, :data:`X_TRUE`, with the noise σ per
    axis (none when both are 0)."""
    truth = MarkerTruth(Y_TRUE, X_TRUE, noise_mm / 1e3, math.radians(noise_deg))
    rng = np.random.default_rng(seed) if (noise_mm or noise_deg) else None
    return [truth.measure(a, rng) for a in a_list]


def spoil(b: pin.SE3, rng: np.random.Generator, mm: float = 0.0, deg: float = 0.0) -> pin.SE3:
    """``b`` moved by ``mm`` and turned by ``deg`` in random directions (a half-occluded marker,
    a reflection)."""
    move, turn = rng.normal(size=3), rng.normal(size=3)
    return pin.SE3(
        b.rotation @ pin.exp3(turn / np.linalg.norm(turn) * math.radians(deg)),
        b.translation + move / np.linalg.norm(move) * mm / 1e3,
    )
