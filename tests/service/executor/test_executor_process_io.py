"""The control loop's process output (service/executor/process_io.py) with a recording publisher."""

from __future__ import annotations

import numpy as np

from skillcell.proto import skillcell_pb2 as pb
from skillcell.service.executor.pipe import ProcessSchedule
from skillcell.service.executor.process_io import ProcessOutput

RATE = 500.0
DT = 1.0 / RATE


class Publisher:
    def __init__(self) -> None:
        self.messages: list[tuple[int, pb.ProcessCommand]] = []
        self.cycle = 0

    def put(self, payload: bytes) -> None:
        message = pb.ProcessCommand()
        message.ParseFromString(payload)
        self.messages.append((self.cycle, message))


def schedule(lead_s: float) -> ProcessSchedule:
    n = int(3.0 * RATE) + 1
    tau = np.arange(n) / RATE
    return ProcessSchedule(
        switch_times=np.array([1.0, 2.0]),
        switch_on=np.array([True, False]),
        level=np.where((tau >= 1.0) & (tau < 2.0), 0.7, 0.0),
        lead_s=lead_s,
    )


def run(output: ProcessOutput, publisher: Publisher, cycles: int, *, off=lambda k: "", sigma=1.0):
    for k in range(cycles):
        publisher.cycle = k
        output.update(
            in_skill=True, off_reason=off(k), tau=k * DT * sigma, sigma=sigma, sequence=100 + k,
            time_s=k * DT,
        )  # fmt: skip


def test_switches_go_out_lead_ahead_stamped_with_their_setpoint():
    publisher = Publisher()
    output = ProcessOutput(schedule(0.04), publisher, RATE)
    run(output, publisher, int(2.5 * RATE))
    (k_on, on), (k_off, off) = publisher.messages
    assert on.on and not off.on and on.level == np.float64(0.7) and off.level == 0.0
    # Published 20 cycles (40 ms) before the setpoint of the switch's point.
    assert (k_on, on.sequence) == (480, 100 + 500)
    assert (k_off, off.sequence) == (980, 100 + 1000)
    assert on.lead_time == 0.04 and on.skill_start_sequence == 100 and on.reason == ""


def test_without_lead_the_switch_goes_with_its_setpoint():
    publisher = Publisher()
    output = ProcessOutput(schedule(0.0), publisher, RATE)
    run(output, publisher, int(1.5 * RATE))
    ((k_on, on),) = publisher.messages
    assert k_on == 500 and on.sequence == 600


def test_a_pause_or_stop_switches_off_at_once_and_a_resume_on_again():
    publisher = Publisher()
    output = ProcessOutput(schedule(0.04), publisher, RATE)
    run(output, publisher, int(2.5 * RATE), off=lambda k: "paused" if 700 <= k < 750 else "")
    kinds = [(k, m.on, m.reason) for k, m in publisher.messages]
    assert kinds == [(480, True, ""), (700, False, "paused"), (750, True, ""), (980, False, "")]
    # The off goes with the setpoint of the cycle it is published in.
    assert publisher.messages[1][1].sequence == 800


def test_off_outside_the_skill_and_nothing_without_a_schedule():
    publisher = Publisher()
    output = ProcessOutput(schedule(0.0), publisher, RATE)
    run(output, publisher, 600)
    output.update(in_skill=False, off_reason="", tau=1.2, sigma=1.0, sequence=700, time_s=1.2)
    assert [m.on for _, m in publisher.messages] == [True, False]
    assert publisher.messages[-1][1].reason == "skill ended"
    silent = Publisher()
    none = ProcessOutput(None, silent, RATE)
    none.update(in_skill=True, off_reason="", tau=1.5, sigma=1.0, sequence=1, time_s=0.0)
    assert silent.messages == [] and not none.active


def test_a_slower_stream_shrinks_the_look_ahead_with_it():
    publisher = Publisher()
    output = ProcessOutput(schedule(0.04), publisher, RATE)
    run(output, publisher, int(2.2 * RATE), sigma=0.5)
    k_on, on = publisher.messages[0]
    # tau = k * dt * 0.5 reaches 1.0 at k = 1000; 40 ms of real time ahead: 20 cycles.
    assert k_on == 980 and on.sequence == 100 + 1000
