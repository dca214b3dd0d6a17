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


def test_a_late_tick_is_counted_and_the_schedule_restarts_from_it():
    clock = FakeClock(start=0.0)
    tick = Ticker(0.5, clock)
    clock.advance(0.7)  # the deadline (0.5) passed 0.2 s ago: no catch-up, a full period from now
    assert tick.remaining() == pytest.approx(0.5)
    clock.advance(0.5 + 0.1)  # slept, then worked 0.1 s
    assert tick.remaining() == pytest.approx(0.4)  # on the new grid: 1.2, 1.7, ...
    clock.advance(0.4 + 3.0)  # a 3 s stall
    assert tick.remaining() == pytest.approx(0.5)
    assert (
        tick.lagged == 2 and tick.max_lag_s == pytest.approx(2.5) and tick.ticks == 3
    )  # due at 2.2, ran at 4.7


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
