"""Ticker (onboard.clock): fixed deadlines, lag counted, no catch-up bursts - on a fake clock."""

from __future__ import annotations

import asyncio

import pytest

from onboard.clock import Ticker
from tests.fakes.clock import FakeClock


def test_work_time_does_not_stretch_the_period():
    clock = FakeClock(start=0.0)
    tick = Ticker(0.5, clock)
    waits = []
    for _ in range(4):
        clock.advance(0.1)  # the loop's work
        waits.append(tick.remaining())
        clock.advance(max(0.0, waits[-1]))  # what wait() sleeps
    assert waits == pytest.approx([0.4, 0.4, 0.4, 0.4])
    assert clock.now() == pytest.approx(2.0) and tick.ticks == 4 and tick.lagged == 0


def test_a_late_tick_is_counted_and_a_very_late_one_restarts_the_schedule():
    clock = FakeClock(start=0.0)
    tick = Ticker(0.5, clock)
    clock.advance(0.7)  # 0.2 s late: the next deadline stays on the grid (1.0)
    assert tick.remaining() == pytest.approx(-0.2)
    assert tick.remaining() == pytest.approx(0.3)
    clock.advance(2.3)  # deadline 1.5, now 3.0 (a stalled loop): no burst of three quick ticks ...
    assert tick.remaining() == pytest.approx(-1.5)
    assert tick.remaining() == pytest.approx(0.5)  # ... the schedule restarts from now
    assert tick.lagged == 2 and tick.max_lag_s == pytest.approx(1.5) and tick.ticks == 4


def test_wait_sleeps_on_the_given_clock():
    clock = FakeClock(start=10.0)
    tick = Ticker(0.25, clock)

    async def three():
        for _ in range(3):
            await tick.wait()

    asyncio.run(three())
    assert clock.sleeps == [0.25, 0.25, 0.25] and clock.now() == pytest.approx(10.75)


def test_a_period_must_be_positive():
    with pytest.raises(ValueError):
        Ticker(0.0, FakeClock())
