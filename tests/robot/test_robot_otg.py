"""The setpoint stream on real plans: limits by differencing, stop, pause/resume, slowdowns."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from skillcell.learning.skill import GeneralizedTrajectory
from skillcell.learning.synthetic import generate
from skillcell.robot.calibration import CellCalibration
from skillcell.robot.limits import JointLimits
from skillcell.robot.model import RobotModel
from skillcell.robot.otg import JointReference, Phase, SetpointStream
from skillcell.robot.plan import MotionPlan, PlanError, plan_motion


def _trajectory(n: int | None = None) -> GeneralizedTrajectory:
    intended = generate("painting", n_demos=1).intended
    n = n or intended.n_steps
    return GeneralizedTrajectory.from_path(
        intended.times[:n], intended.positions[:n], intended.orientations[:n]
    )


@pytest.fixture(scope="module")
def ur5() -> RobotModel:
    return RobotModel.load("ur5")


@pytest.fixture(scope="module")
def full_plan(ur5) -> MotionPlan:
    q_start = ur5.home + np.array([0.3, -0.2, 0.1, 0.2, 0.0, -0.3])  # away from the path start
    plan = plan_motion(_trajectory(), ur5, CellCalibration.default("ur5"), q_start)
    assert isinstance(plan, MotionPlan), plan
    return plan


@pytest.fixture(scope="module")
def short_plan(ur5) -> MotionPlan:
    plan = plan_motion(_trajectory(500), ur5)
    assert isinstance(plan, MotionPlan), plan
    return plan


def _run(stream: SetpointStream, max_cycles: int = 200_000, on_cycle=None):
    setpoints = []
    for cycle in range(max_cycles):
        if on_cycle is not None:
            on_cycle(cycle, stream, setpoints)
        sp = stream.update()
        setpoints.append(sp)
        if sp.done:
            return setpoints
    raise AssertionError("the stream did not finish")


def _assert_within_limits(q: np.ndarray, limits: JointLimits, dt: float) -> dict[str, float]:
    """Limits checked on the positions alone, by differencing, as a robot driver would."""
    tol = 1e-6
    assert np.all(q >= limits.lower - 1e-9) and np.all(q <= limits.upper + 1e-9)
    v = np.diff(q, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    j = np.diff(a, axis=0) / dt
    peaks = {}
    for name, values, bound in (
        ("velocity", v, limits.velocity),
        ("acceleration", a, limits.acceleration),
        ("jerk", j, limits.jerk),
    ):
        ratio = np.max(np.abs(values) / bound)
        assert ratio <= 1.0 + tol, f"{name} at {ratio:.6f} of its limit"
        peaks[name] = float(ratio)
    return peaks


def test_full_painting_execution_stays_within_every_limit_and_follows_the_path(full_plan):
    stream = full_plan.stream()
    setpoints = _run(stream)
    q = np.array([sp.q for sp in setpoints])
    dt = 1.0 / full_plan.rate_hz
    # Starting from the robot's state, at rest: prepend it so the first cycle is checked too.
    q = np.vstack([full_plan.q_start, full_plan.q_start, full_plan.q_start, q])
    peaks = _assert_within_limits(q, full_plan.limits, dt)
    assert peaks["velocity"] > 0.3  # a real motion, not a crawl
    assert not any(sp.error for sp in setpoints)
    last = setpoints[-1]
    assert last.done and last.phase == Phase.DONE and last.progress == 1.0
    np.testing.assert_allclose(last.qd, 0.0, atol=1e-9)
    np.testing.assert_allclose(last.q, full_plan.reference.q[-1], atol=1e-9)
    phases = [sp.phase for sp in setpoints]
    assert phases[0] == Phase.APPROACH and Phase.SKILL in phases
    # Executed as planned: the duration matches within a few cycles.
    assert last.time == pytest.approx(full_plan.duration, abs=5 * dt)
    # The executed TCP stays on the taught path (reference-time synchronized).
    skill = [sp for sp in setpoints if sp.phase in (Phase.SKILL, Phase.DONE)]
    tcp = full_plan.robot.tcp_positions(np.array([sp.q for sp in skill]))
    # Speed scale 1: the path time is the trajectory's own time line.
    path_time = full_plan.timing.path_time(np.array([sp.reference_time for sp in skill]))
    trajectory = _trajectory()
    taught_base = full_plan.calibration.tracker_to_base(trajectory.positions)
    taught = CubicSpline(trajectory.times, taught_base)(path_time)
    deviation = np.linalg.norm(tcp - taught, axis=1)
    assert deviation.max() < 0.5e-3


def _stop_at_peak_speed(plan: MotionPlan):
    speed = np.max(np.abs(plan.reference.qd) / plan.limits.velocity, axis=1)
    peak_cycle = int(np.argmax(speed))
    approach_cycles = int(np.ceil(plan.approach_duration * plan.rate_hz)) + 2
    return approach_cycles + peak_cycle, float(speed[peak_cycle])


def test_stop_from_full_speed_ends_at_rest_within_limits(full_plan):
    stop_cycle, _ = _stop_at_peak_speed(full_plan)
    stopped_at = {}

    def stop(cycle, stream, setpoints):
        if cycle == stop_cycle:
            stopped_at["qd"] = setpoints[-1].qd
            assert stream.request_stop().accepted

    setpoints = _run(full_plan.stream(), on_cycle=stop)
    q = np.array([sp.q for sp in setpoints])
    _assert_within_limits(q, full_plan.limits, 1.0 / full_plan.rate_hz)
    assert np.max(np.abs(stopped_at["qd"])) > 0.3  # it really was moving fast
    last = setpoints[-1]
    assert last.done and last.phase == Phase.DONE
    np.testing.assert_allclose(last.qd, 0.0, atol=1e-9)
    np.testing.assert_allclose(last.qdd, 0.0, atol=1e-9)
    stop_time = last.time - setpoints[stop_cycle].time
    assert 0.0 < stop_time < 2.0
    assert last.progress < 1.0  # it did not run the skill to its end
    assert not any(sp.error for sp in setpoints)


def test_pause_holds_on_the_path_and_resume_finishes(short_plan):
    pause_cycle = int(np.ceil(short_plan.approach_duration * short_plan.rate_hz)) + 800
    resume_cycle = pause_cycle + 1500
    held = []

    def control(cycle, stream, setpoints):
        if cycle == pause_cycle:
            assert stream.pause().accepted
        if cycle == resume_cycle:
            held.append(setpoints[-1])
            assert stream.resume().accepted

    setpoints = _run(short_plan.stream(), on_cycle=control)
    q = np.array([sp.q for sp in setpoints])
    _assert_within_limits(q, short_plan.limits, 1.0 / short_plan.rate_hz)
    # Held still while paused, with the paused flag up.
    hold = setpoints[resume_cycle - 200 : resume_cycle]
    assert all(sp.paused for sp in hold)
    spread = np.ptp(np.array([sp.q for sp in hold]), axis=0)
    assert np.max(spread) < 1e-9
    assert held[0].at_rest and held[0].paused
    assert 0.0 < held[0].progress < 1.0
    # The hold point is on the taught path: FK equals the reference at the held reference time.
    reference_q = short_plan.timing.spline(held[0].reference_time)
    np.testing.assert_allclose(held[0].q, reference_q, atol=1e-7)
    last = setpoints[-1]
    assert last.done and last.progress == 1.0 and not last.paused
    # It took longer than planned by at least the hold.
    assert last.time > short_plan.duration + 1400 / short_plan.rate_hz
    assert not short_plan.stream().resume().accepted  # nothing to resume


def test_speed_scale_change_slows_the_rest_within_limits(short_plan):
    def slow_down(cycle, stream, setpoints):
        if cycle == 300:
            assert stream.set_speed_scale(0.5).accepted
            assert not stream.set_speed_scale(1.5).accepted
            assert not stream.set_speed_scale(float("nan")).accepted

    setpoints = _run(short_plan.stream(), on_cycle=slow_down)
    _assert_within_limits(
        np.array([sp.q for sp in setpoints]), short_plan.limits, 1.0 / short_plan.rate_hz
    )
    assert setpoints[-1].time > short_plan.duration * 1.4


def test_infeasible_demonstrated_speed_is_slowed_and_reported(ur5):
    trajectory = _trajectory(700)
    plan = plan_motion(trajectory, ur5, speed_scale=3.0)
    assert isinstance(plan, MotionPlan), plan
    assert plan.slowdowns, "three times the demonstrated speed must be too fast somewhere"
    assert plan.timing.duration > plan.nominal_duration * 1.05
    worst = min(plan.slowdowns, key=lambda d: d.min_ratio)
    assert 0.0 < worst.min_ratio < 0.95
    assert worst.limit.split(" of ")[0] in ("velocity", "acceleration", "jerk")
    assert worst.limit.split(" of ")[1] in ur5.joint_names
    assert 0.0 <= worst.start <= worst.end <= plan.nominal_duration
    assert any("slower than demonstrated" in w for w in plan.warnings)
    # The slowed reference respects the planning fraction of the limits.
    fraction = plan.limits.planning_fraction
    assert max(plan.timing.peak_fraction.values()) <= fraction + 1e-6
    # A tight velocity limit names velocity as the reason.
    slow_limits = JointLimits.for_robot(ur5, velocity=0.3)
    tight = plan_motion(trajectory, ur5, limits=slow_limits)
    assert isinstance(tight, MotionPlan)
    assert any(d.limit.startswith("velocity") for d in tight.slowdowns)
    assert np.max(np.abs(tight.reference.qd)) <= 0.3 * fraction + 1e-6


def test_invalid_robot_state_is_an_error_value_not_an_exception(short_plan):
    stream = short_plan.stream(q_current=np.full(6, np.nan))
    sp = stream.update()
    assert sp.done and sp.error and "finite" in sp.error
    stream = short_plan.stream(q_current=np.full(6, 20.0))
    sp = stream.update()
    assert sp.done and "outside the joint limits" in sp.error


def test_a_plan_whose_stop_would_overshoot_a_position_limit_is_rejected(ur5, short_plan):
    # Limits hugging the planned joint range: the motion fits, but braking from speed would
    # carry a joint past its limit, so the plan is refused before anything moves.
    q = short_plan.reference.q
    hugging = JointLimits(
        np.minimum(q.min(axis=0), short_plan.q_start) - 0.03,
        np.maximum(q.max(axis=0), short_plan.q_start) + 0.03,
        short_plan.limits.velocity,
        short_plan.limits.acceleration,
        short_plan.limits.jerk,
        position_margin=0.02,
    )
    result = plan_motion(_trajectory(500), ur5, limits=hugging, q_start=short_plan.q_start)
    assert isinstance(result, PlanError), "the stop check must refuse this plan"
    assert result.kind == "limits"
    assert "stop" in result.reason and "position limit" in result.reason
    # With room to brake, the same motion is accepted.
    roomy = JointLimits(
        hugging.lower - 0.5,
        hugging.upper + 0.5,
        hugging.velocity,
        hugging.acceleration,
        hugging.jerk,
    )
    assert isinstance(
        plan_motion(_trajectory(500), ur5, limits=roomy, q_start=short_plan.q_start), MotionPlan
    )


def test_one_kilohertz_stream_tracks_the_reference_within_limits(ur5):
    plan = plan_motion(_trajectory(700), ur5, rate_hz=1000.0)
    assert isinstance(plan, MotionPlan), plan
    setpoints = _run(plan.stream())
    _assert_within_limits(np.array([sp.q for sp in setpoints]), plan.limits, 1e-3)
    skill = [sp for sp in setpoints if sp.phase in (Phase.SKILL, Phase.DONE)]
    reference = plan.timing.spline(np.array([sp.reference_time for sp in skill]))
    # One-cycle targets at 1 kHz drift off by centiradians; the 2 ms horizon keeps it exact.
    assert np.max(np.abs(np.array([sp.q for sp in skill]) - reference)) < 1e-6
    assert setpoints[-1].time == pytest.approx(plan.duration, abs=0.01)


# A configuration where ruckig without ``minimum_duration`` raised "error in step 2 in dof: 0
# for t sync" on a step of 1e-11 rad (benchmarks/path_fidelity.py's plain-ruckig peer).
NEAR_ZERO_Q = np.array(
    [0.35723420817, -1.24506340309, 2.38454073816, -2.6992731430, -1.5740749581, -0.0795189627]
)


def _near_zero_reference(kind: str, amplitude: float, rate: float = 500.0) -> np.ndarray:
    """Positions, shape (n_samples, 6): a dwell, a creep toward rest, or a move with a dwell."""
    t = np.arange(600) / rate
    direction = np.array([1.0, -1.0, 0.5, 0.1, 2.0, 1e-5])
    if kind == "dwell":  # steps of about ``amplitude`` around one configuration
        jitter = amplitude * np.sin(t * 97.0)[:, None] * direction
        return NEAR_ZERO_Q + jitter
    if kind == "creep":  # an exponential settle: velocity and acceleration near zero too
        return NEAR_ZERO_Q + amplitude * np.exp(-t / 0.05)[:, None] * direction
    # A smooth 0.05 rad move out, a near-zero dwell, the same move back: the motion resumes.
    s = np.clip(t / 0.4, 0.0, 1.0)
    out = 10 * s**3 - 15 * s**4 + 6 * s**5
    profile = np.concatenate([out, np.ones(200) + amplitude * np.sin(np.arange(200)), out[::-1]])
    return NEAR_ZERO_Q + 0.05 * profile[:, None] * direction / 2.0


@pytest.mark.parametrize(
    ("kind", "amplitude"),
    [
        ("dwell", 0.0),
        ("dwell", 1e-15),
        ("dwell", 1e-12),
        ("creep", 1e-12),
        ("creep", 1e-9),
        ("creep", 1e-7),
        ("move", 1e-13),
    ],
)
@pytest.mark.parametrize("offset", [0.0, 1e-13, 1e-12])
def test_near_zero_steps_never_stop_the_motion(ur5, kind: str, amplitude: float, offset: float):
    rate = 500.0
    q = _near_zero_reference(kind, amplitude, rate)
    qd = np.gradient(q, 1.0 / rate, axis=0)
    qdd = np.gradient(qd, 1.0 / rate, axis=0)
    reference = JointReference(q, qd, qdd, rate)
    limits = JointLimits.for_robot(ur5)
    # The robot within ``offset`` of the reference's start: the approach is a near-zero step.
    stream = SetpointStream(reference, limits, q[0] + offset, qd_current=qd[0] * 0.0)
    setpoints = _run(stream, max_cycles=5 * len(q))
    assert all(not sp.error for sp in setpoints), setpoints[-1].error
    assert stream.stop_reason == "" and setpoints[-1].phase == Phase.DONE
    assert setpoints[-1].reference_time == pytest.approx(reference.duration)
    assert np.max(np.abs(setpoints[-1].q - q[-1])) < 1e-6
