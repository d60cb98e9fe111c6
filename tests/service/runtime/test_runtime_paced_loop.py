"""PacedLoop accounting, on a simulated clock (no timing asserts against the real machine)."""

from __future__ import annotations

import pytest

from skillcell.service.runtime.paced_loop import PacedLoop


class FakeTime:
    """A clock that only moves when the loop sleeps or a cycle 'works'."""

    def __init__(self) -> None:
        self.now = 100.0
        self.sleeps: list[float] = []

    def clock(self) -> float:
        # Every clock read costs a tiny bit, so the spin loop terminates.
        self.now += 1e-6
        return self.now

    def sleep(self, seconds: float) -> None:
        assert seconds >= 0
        self.sleeps.append(seconds)
        self.now += seconds


def test_on_time_loop_counts_no_late_or_missed_cycles_and_keeps_absolute_deadlines():
    fake = FakeTime()
    loop = PacedLoop(500.0, spin_s=0.0003, clock=fake.clock, sleep=fake.sleep)
    starts: list[float] = []

    def cycle(index: int) -> bool:
        starts.append(fake.now)
        fake.now += 0.0004  # work well under the 2 ms period
        return True

    stats = loop.run(cycle, max_cycles=200)
    assert stats.cycles == 200
    assert stats.late_cycles == 0
    assert stats.missed_cycles == 0
    # Absolute deadlines: cycle k starts at origin + k * period (+ a few clock reads), no drift.
    origin = starts[0]
    errors = [start - (origin + k * 0.002) for k, start in enumerate(starts)]
    assert max(abs(e) for e in errors) < 2e-5
    assert stats.max_work_s >= 0.0004


def test_stall_counts_missed_slots_and_stays_on_the_grid():
    fake = FakeTime()
    loop = PacedLoop(1000.0, spin_s=0.0002, clock=fake.clock, sleep=fake.sleep)
    starts: list[float] = []

    def cycle(index: int) -> bool:
        starts.append(fake.now)
        if index == 10:
            fake.now += 0.0035  # a 3.5 ms hiccup inside cycle 10
        return True

    stats = loop.run(cycle, max_cycles=30)
    assert stats.cycles == 30
    # Cycle 10 began at slot 10 and ended 3.5 ms later, at 13.5: slots 11 and 12 are gone,
    # slot 13 is served late (0.5 ms).
    assert stats.missed_cycles == 2
    assert stats.late_cycles == 1
    origin = starts[0]
    # The cycle after the stall runs at once (for slot 13), the next one back on slot 14.
    assert starts[11] - origin == pytest.approx(0.0135, abs=2e-5)
    assert starts[12] - origin == pytest.approx(0.014, abs=2e-5)
    assert stats.max_lateness_s == pytest.approx(0.0025, abs=2e-5)


def test_slightly_late_cycle_is_late_but_not_missed():
    fake = FakeTime()
    loop = PacedLoop(1000.0, spin_s=0.0, late_after_s=0.0002, clock=fake.clock, sleep=fake.sleep)

    def cycle(index: int) -> bool:
        if index == 5:
            fake.now += 0.0013  # next cycle starts 0.3 ms after its deadline
        return True

    stats = loop.run(cycle, max_cycles=10)
    assert stats.missed_cycles == 0
    assert stats.late_cycles == 1


def test_cycle_returning_false_ends_the_loop():
    fake = FakeTime()
    loop = PacedLoop(100.0, clock=fake.clock, sleep=fake.sleep)
    stats = loop.run(lambda index: index < 4)
    assert stats.cycles == 5


@pytest.mark.parametrize("rate", [0.0, -5.0, float("nan")])
def test_rejects_bad_rate(rate):
    with pytest.raises(ValueError):
        PacedLoop(rate)
