"""sim-robot's record of the process commands: where on the path each acted, and the errors."""

from __future__ import annotations

import numpy as np
import pytest

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.drivers.process_log import ProcessLog, switching_errors


def test_commands_are_placed_on_the_path_at_arrival_plus_the_response():
    log = ProcessLog(n_joints=1, capacity=4)  # grows past its first capacity
    for k in range(200):  # the "TCP" moves 1 mm per 2 ms setpoint, from sequence 10 on
        log.take_setpoint(k, 0.002 * k, np.array([0.001 * max(0, k - 10)]))
        if k == 50:
            log.take_command(pb.ProcessCommand(sequence=70, on=True, skill_start_sequence=10), 0.1)
        if k == 120:
            log.take_command(pb.ProcessCommand(sequence=120, on=False, reason="paused"), 0.24)
    entries = log.switches(lambda q: np.column_stack([q[:, 0], 0 * q, 0 * q]), 0.04)
    on, off = entries
    assert on["path_mm"] == pytest.approx(60.0)  # at 0.14 s: setpoint 70, 60 mm from the start
    assert on["planned_path_mm"] == pytest.approx(60.0)
    assert on["lead_measured_s"] == pytest.approx(0.04)
    assert on["lead_bounds_s"] == pytest.approx([0.04, 0.04])  # polled exactly at arrival
    assert on["lead_executor_s"] is None  # the setpoints carried no executor stamp here
    assert on["last_setpoint_before"] == 50 and off["reason"] == "paused"
    errors = switching_errors([(True, 58.0), (False, 100.0)], entries)
    assert errors[0] == pytest.approx(2.0)
    assert errors[1] is None  # the only off was a pause's, not a switch along the path


def test_a_late_poll_widens_the_lead_bounds_to_what_it_batched():
    log = ProcessLog(n_joints=1)
    log.take_command(pb.ProcessCommand(sequence=20, on=True), now=0.002, since=0.0)
    # The driver's cycle that read setpoint 20 ran 6 ms late: it arrived after the 0.040 poll.
    log.take_setpoint(20, 0.046, np.zeros(1), since=0.040)
    (entry,) = log.switches(None)
    assert entry["lead_measured_s"] == pytest.approx(0.044)
    assert entry["lead_bounds_s"] == pytest.approx([0.038, 0.046])


def test_the_lead_on_the_executor_clock_and_the_command_beside_its_cycles_setpoint():
    log = ProcessLog(n_joints=1, capacity=4)
    period = 0.002
    for k in range(40):
        late = 0.010 if k == 30 else 0.0  # setpoint 30's cycle ran 10 ms late at the executor
        log.take_setpoint(k, k * period + late + 1e-4, np.zeros(1), k * period, sent=k * period)
        if k == 10:  # sent in cycle 10 with a 40 ms lead, for setpoint 30
            command = pb.ProcessCommand(sequence=30, on=True, lead_time=0.04, time=10 * period)
            log.take_command(command, 10 * period + 1e-4, since=10 * period)
    (entry,) = log.switches(None)
    assert entry["lead_executor_s"] == pytest.approx(0.04)
    assert entry["lead_measured_s"] == pytest.approx(0.05)  # the late setpoint, not the command
    lo, hi = entry["with_setpoint_bounds_s"]
    assert lo <= 0.0 <= hi and hi - lo == pytest.approx(2e-4)  # arrived beside setpoint 10


def test_the_log_is_bounded_and_counts_what_it_left_out():
    """Issue 25: a driver runs for days; the log kept 128 bytes a setpoint for its whole life."""
    log = ProcessLog(n_joints=2, capacity=4, max_setpoints=10, max_commands=2)
    for k in range(25):
        log.take_setpoint(k, 0.002 * k, np.zeros(2))
    for k in range(3):
        log.take_command(pb.ProcessCommand(sequence=k, on=k % 2 == 0), 0.002 * k)
    assert log.n == 10 and log._times.shape[0] == 10  # grown 4 -> 8 -> 10, not past it
    assert log.n_dropped == 15 + 1
    entries = log.switches(None)
    assert [e["sequence"] for e in entries] == [0, 1]  # the first ones, placed as before
    assert entries[0]["lead_measured_s"] == pytest.approx(0.0)
