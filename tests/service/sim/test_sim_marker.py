"""The calibration marker stand-in's bad measurement on demand (``sim-tracker --reflection-at``)."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pinocchio as pin
import pytest

from skillcell.robot.handeye import se3_distance
from skillcell.service.commands.sim_tracker import parse_reflection
from skillcell.service.sim.marker import Reflection, ReflectionVisits, spoiled

AT = np.array([0.1, -1.2, 1.5, -0.3, 1.57, 0.0])


def test_only_the_first_visit_is_spoiled_by_default():
    visits = ReflectionVisits(Reflection(AT))
    away = AT + 0.2
    seen = [visits.spoils(q) for q in (away, AT, AT + 5e-4, AT, away, AT, AT, away)]
    assert seen == [False, True, True, True, False, False, False, False]
    assert visits.visits == 2


def test_every_visit_is_spoiled_with_visits_0_and_two_with_2():
    path = (AT, AT + 0.1, AT, AT + 0.1, AT, AT + 0.1)
    every = ReflectionVisits(Reflection(AT, visits=0))
    assert [every.spoils(q) for q in path] == [True, False, True, False, True, False]
    two = ReflectionVisits(Reflection(AT, visits=2))
    assert [two.spoils(q) for q in path] == [True, False, True, False, False, False]


def test_the_offset_moves_and_turns_by_the_given_amounts():
    pose = pin.SE3(pin.rpy.rpyToMatrix(0.3, -0.2, 1.0), np.array([0.4, 0.1, 1.2]))
    bad = spoiled(pose, Reflection(AT, offset_mm=5.0, offset_deg=2.0).offset)
    distance, angle = se3_distance(bad, pose)
    assert distance == pytest.approx(5e-3) and math.degrees(angle) == pytest.approx(2.0)
    assert spoiled(pose, Reflection(AT, 0.0, 0.0).offset).isApprox(pose)


def options(**given: object) -> argparse.Namespace:
    values = {"reflection_at": None, "reflection": "5,2", "reflection_visits": 1} | given
    return argparse.Namespace(**values)


def test_the_command_line_options():
    assert parse_reflection(options()) is None
    reflection = parse_reflection(options(reflection_at="0.1,-1.2,1.5", reflection="3,1"))
    assert reflection.q.tolist() == [0.1, -1.2, 1.5]
    assert (reflection.offset_mm, reflection.offset_deg, reflection.visits) == (3.0, 1.0, 1)
    for bad in (
        options(reflection_at="0.1,x"),
        options(reflection_at="0.1", reflection="5"),
        options(reflection_at="nan"),
        options(reflection_at="0.1", reflection_visits=-1),
    ):
        with pytest.raises(ValueError):
            parse_reflection(bad)
