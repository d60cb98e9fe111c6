"""The UR driver's logic against a test double of ur_rtde, checked against the installed wheel.

No UR controller or URSim is reachable here. The double has the installed classes' method names
and signatures (:func:`test_the_double_has_the_wheels_method_names_and_signatures` compares
them with the pybind11 signatures of ``rtde_control``, ``rtde_receive`` and ``rtde_io`` in the
test itself) and a robot behind it that moves toward the servoJ target and can protective-stop,
emergency-stop or lose its connection. What the double cannot tell — the controller's real
servoJ tracking, its timing, the safety system — is listed in docs/drivers.md with the steps
to verify on URSim or a real UR.
"""

from __future__ import annotations

import datetime
import inspect
import re
import time

import numpy as np
import pytest
import rtde_control
import rtde_io
import rtde_receive

from harness.driver_loopback import LoopbackDriver, ruckig_stream
from skillcell.robot.limits import JointLimits
from skillcell.robot.model import RobotModel
from skillcell.service.drivers.contract import Command, is_realtime
from skillcell.service.drivers.runner import RunnerOptions
from skillcell.service.drivers.settings import URSettings
from skillcell.service.drivers.ur import RTDEInterfaces, URDriver

ROBOT = RobotModel.load("ur5")
PERIOD = 0.002


class FakeRobot:
    """What the double's interfaces share: the arm's joints, modes and outputs, and a log."""

    def __init__(self, q: np.ndarray) -> None:
        self.q, self.qd = np.array(q, float), np.zeros(6)
        self.connected, self.protective, self.emergency = True, False, False
        self.robot_mode, self.safety_mode = 7, 1
        self.digital: dict[int, bool] = {}
        self.analog: dict[int, float] = {}
        self.calls: list[tuple] = []

    def log(self, *call) -> None:
        self.calls.append(call)
        if not self.connected:
            raise RuntimeError("RTDE connection lost")  # what ur_rtde raises

    def names(self) -> list[str]:
        return [c[0] for c in self.calls]


class FakeControl:
    """rtde_control.RTDEControlInterface's methods the driver uses."""

    def __init__(self, robot: FakeRobot) -> None:
        self.robot = robot

    def servoJ(self, q, speed, acceleration, time_s, lookahead_time, gain) -> bool:
        self.robot.log("servoJ", list(q), speed, acceleration, time_s, lookahead_time, gain)
        if self.robot.protective:
            return False
        target = np.array(q)
        step = 0.5 * (target - self.robot.q)  # the controller lags its target
        self.robot.qd = step / time_s
        self.robot.q = self.robot.q + step
        return True

    def servoStop(self, a=10.0) -> bool:
        self.robot.log("servoStop", a)
        self.robot.qd = np.zeros(6)
        return True

    def moveJ(self, q, speed=1.05, acceleration=1.4, asynchronous=False) -> bool:
        self.robot.log("moveJ", list(q), speed, acceleration, asynchronous)
        self.robot.q = np.array(q, float)
        return True

    def initPeriod(self) -> datetime.timedelta:
        self.robot.log("initPeriod")
        return datetime.timedelta(seconds=time.perf_counter())

    def waitPeriod(self, t_cycle_start) -> None:
        self.robot.log("waitPeriod")
        delay = t_cycle_start.total_seconds() + PERIOD - time.perf_counter()
        if delay > 0:
            time.sleep(delay)

    def isConnected(self) -> bool:
        return self.robot.connected

    def stopScript(self) -> None:
        self.robot.calls.append(("stopScript",))

    def disconnect(self) -> None:
        self.robot.calls.append(("disconnect", "control"))


class FakeReceive:
    """rtde_receive.RTDEReceiveInterface's methods the driver uses."""

    def __init__(self, robot: FakeRobot) -> None:
        self.robot = robot

    def getActualQ(self) -> list[float]:
        self.robot.log("getActualQ")
        return self.robot.q.tolist()

    def getActualQd(self) -> list[float]:
        return self.robot.qd.tolist()

    def isConnected(self) -> bool:
        return self.robot.connected

    def isProtectiveStopped(self) -> bool:
        return self.robot.protective

    def isEmergencyStopped(self) -> bool:
        return self.robot.emergency

    def getRobotMode(self) -> int:
        return self.robot.robot_mode

    def getSafetyMode(self) -> int:
        return 3 if self.robot.protective else self.robot.safety_mode

    def disconnect(self) -> None:
        self.robot.calls.append(("disconnect", "receive"))


class FakeIO:
    """rtde_io.RTDEIOInterface's methods the driver uses."""

    def __init__(self, robot: FakeRobot) -> None:
        self.robot = robot

    def setStandardDigitalOut(self, output_id, signal_level) -> bool:
        self.robot.digital[output_id] = bool(signal_level)
        return True

    def setAnalogOutputVoltage(self, output_id, voltage_ratio) -> bool:
        self.robot.analog[output_id] = float(voltage_ratio)
        return True

    def disconnect(self) -> None:
        self.robot.calls.append(("disconnect", "io"))


DOUBLES = (
    (FakeControl, rtde_control.RTDEControlInterface),
    (FakeReceive, rtde_receive.RTDEReceiveInterface),
    (FakeIO, rtde_io.RTDEIOInterface),
)


def pybind_signatures(method) -> list[list[tuple[str, bool]]]:
    """Each overload's parameters (name, has a default) from pybind11's docstring, self left
    out: ``name(self: T, arg0: list[float], a: float = 10.0) -> bool``."""
    overloads = []
    for line in (method.__doc__ or "").splitlines():
        match = re.match(rf"^(?:\d+\. )?{method.__name__}\((.*)\) -> ", line.strip())
        if not match:
            continue
        params, depth, current = [], 0, ""
        for char in match.group(1) + ",":
            depth += (char in "[(") - (char in "])")
            if char == "," and depth == 0:
                params.append(current.strip())
                current = ""
            else:
                current += char
        overloads.append([(p.split(":")[0], "=" in p) for p in params if p][1:])
    return overloads


def test_the_double_has_the_wheels_method_names_and_signatures():
    for double, real in DOUBLES:
        methods = [n for n, _ in inspect.getmembers(double, inspect.isfunction) if n[0] != "_"]
        assert methods
        for name in methods:
            assert hasattr(real, name), f"{real.__name__} has no {name}"
            overloads = pybind_signatures(getattr(real, name))
            assert overloads, f"no pybind11 signature for {real.__name__}.{name}"
            ours = [
                (p.name, p.default is not inspect.Parameter.empty)
                for p in list(inspect.signature(getattr(double, name)).parameters.values())[1:]
            ]
            # Positional calls only: the count and which have defaults must match an overload;
            # the names too where pybind11 has them (arg0, arg1... are unnamed).
            assert any(
                len(o) == len(ours)
                and all(d == od for (_, d), (_, od) in zip(ours, o, strict=True))
                and all(
                    on.startswith("arg") or on == n for (n, _), (on, _) in zip(ours, o, strict=True)
                )
                for o in overloads
            ), f"{real.__name__}.{name}: ours {ours}, the wheel's {overloads}"


def make_driver(robot: FakeRobot, **settings) -> URDriver:
    values = {"host": "192.0.2.10", "lookahead_time_s": 0.05, "gain": 500.0, **settings}
    return URDriver(
        ROBOT.joint_names,
        URSettings(**values),
        PERIOD,
        home=ROBOT.home,
        connect=lambda host, frequency: RTDEInterfaces(
            FakeControl(robot), FakeReceive(robot), FakeIO(robot)
        ),
    )


def command(q, sequence=0) -> Command:
    return Command(sequence, 0.0, np.asarray(q, float), np.zeros(6), np.zeros(6))


def test_the_drivers_methods_are_marked_as_the_contract_marks_them():
    for name in ("read", "write", "hold", "set_process"):
        assert is_realtime(getattr(URDriver, name)) is True
    for name in ("configure", "activate", "deactivate", "info"):
        assert is_realtime(getattr(URDriver, name)) is False


def test_a_cycle_is_init_period_read_servoj_wait_period_with_the_configured_servo():
    robot = FakeRobot(np.zeros(6))
    driver = make_driver(robot, process_output="analog", process_output_index=1)
    assert driver.configure() is None
    assert driver.activate(0.0) is None  # moveJ to home
    assert robot.calls[-2][0] == "moveJ" and robot.calls[-2][1] == pytest.approx(ROBOT.home)
    robot.calls.clear()
    target = ROBOT.home + 0.01
    assert driver.read(0.0) is None
    assert driver.write(command(target), 0.0) is None
    assert robot.names() == ["initPeriod", "getActualQ", "servoJ", "waitPeriod"]
    servo = robot.calls[2]
    assert servo[1] == pytest.approx(target) and servo[4:] == (PERIOD, 0.05, 500.0)
    driver.read(0.0)
    # The state is the robot's actual joints (half way: the double's controller lags).
    assert driver.state.q == pytest.approx(ROBOT.home + 0.005)
    assert driver.set_process(True, 0.7) is None and robot.analog == {1: 0.7}
    robot.calls.clear()
    driver.write(None, 0.0)  # no new setpoint this cycle: the last target again
    assert robot.calls[0][0] == "servoJ" and robot.calls[0][1] == pytest.approx(target)
    assert driver.hold(0.0) is None and robot.calls[-1] == ("servoStop", 2.0)
    robot.calls.clear()
    driver.write(None, 0.0)  # held: no servoJ until a new setpoint
    assert "servoJ" not in robot.names()
    driver.deactivate()
    assert robot.analog == {1: 0.0}
    assert ("stopScript",) in robot.calls and "servoStop" not in robot.names()
    assert sorted(c[1] for c in robot.calls if c[0] == "disconnect") == [
        "control",
        "io",
        "receive",
    ]


@pytest.mark.parametrize(
    ("fault", "code"),
    [
        ("protective", "protective_stop"),
        ("emergency", "emergency_stop"),
        ("connected", "connection_lost"),
        ("robot_mode", "robot_mode"),
    ],
)
def test_a_stop_of_the_robot_is_a_fault_that_ends_the_run(fault, code):
    robot = FakeRobot(ROBOT.home)
    driver = make_driver(robot)
    driver.configure()
    setattr(robot, fault, {"connected": False, "robot_mode": 5}.get(fault, True))
    found = driver.read(0.0)
    assert found is not None and found.code == code and found.stopped


def test_bad_settings_and_an_unreachable_robot_are_faults_not_exceptions():
    robot = FakeRobot(ROBOT.home)
    assert make_driver(robot, lookahead_time_s=0.5).configure().code == "bad_settings"
    assert make_driver(robot, host="").configure().code == "bad_settings"

    def refuse(host, frequency):
        raise RuntimeError("Connection refused")

    unreachable = URDriver(ROBOT.joint_names, URSettings(host="192.0.2.1"), PERIOD, connect=refuse)
    fault = unreachable.configure()
    assert fault.code == "connection_lost" and "192.0.2.1" in fault.message


def test_a_protective_stop_mid_stream_over_zenoh_stops_the_driver_and_the_process():
    """Through the runner on loopback: the driver's last state names the fault (the executor
    stops on it and names it), an error Event names the stop, the states end and the liveliness
    token goes, servoJ was paced by the double's waitPeriod, the output is off."""
    robot = FakeRobot(ROBOT.home)
    limits = JointLimits.for_robot(ROBOT).scaled(0.5)
    rows = ruckig_stream(ROBOT.home, ROBOT.home + 0.2, limits, PERIOD)
    options = RunnerOptions(rate_hz=1 / PERIOD, driver_id="ur-test")
    with LoopbackDriver(make_driver(robot), limits, options) as loop:
        loop.process(True)
        loop.stream(rows[:100], PERIOD)
        loop.wait_for(lambda: robot.digital.get(0) is True, "the process on")
        robot.protective = True
        loop.wait_for(lambda: loop.report is not None, "the driver ending", timeout=5)
        # The undeclared token reaches the other session a moment later.
        loop.wait_for(lambda: loop.liveliness_tokens() == [], "the token going", timeout=5)
        states_then = len(loop.states)
        time.sleep(0.1)
        states_after = len(loop.states)
    assert loop.report.fault == "protective_stop"
    assert any(e.kind == "driver.protective_stop" for e in loop.events)
    assert states_after == states_then
    *before, last = loop.states
    assert last.fault == "protective_stop: the robot is protective-stopped", last.fault
    assert not any(state.fault for state in before)
    assert last.sequence == before[-1].sequence + 1 and last.driver_id == "ur-test"
    assert robot.digital[0] is False
    names = robot.names()
    # One servoJ per cycle with the newest setpoint (a loaded machine batches a few per cycle).
    assert 20 <= names.count("servoJ") <= loop.report.setpoints
    assert abs(names.count("initPeriod") - names.count("waitPeriod")) <= 1


def test_the_real_ur_rtde_refuses_an_address_where_no_controller_answers():
    """The one thing the wheel itself can show here: nothing listens on 127.0.0.1's RTDE port
    (30004), and ur_rtde raises RuntimeError at once; the driver makes it a fault."""
    driver = URDriver(ROBOT.joint_names, URSettings(host="127.0.0.1"), PERIOD)
    fault = driver.configure()
    assert fault is not None and fault.code == "connection_lost", fault
    assert "127.0.0.1" in fault.message and "30004" in fault.message
