"""PacedSimClock: paced by wall time, advanced only by sleeps, never by stalls."""

from __future__ import annotations

import asyncio
import time

import pytest

from onboard.runtime.sim_clock import PacedSimClock


def test_sleeps_advance_to_their_own_deadline_and_stalls_cost_nothing():
    clock = PacedSimClock(speedup=100.0)

    async def main():
        t0 = time.perf_counter()
        await clock.sleep(5.0)  # 50 ms of wall time
        assert clock.now() == pytest.approx(5.0) and time.perf_counter() - t0 >= 0.045
        time.sleep(0.2)  # the loop is blocked for 20 simulated seconds' worth of wall time
        assert clock.now() == pytest.approx(5.0)
        await asyncio.gather(clock.sleep(1.0), clock.sleep(3.0), clock.sleep(2.0))
        assert clock.now() == pytest.approx(8.0)  # concurrent sleeps: the latest deadline, not the sum

    asyncio.run(main())


def test_speedup_must_be_finite_and_positive():
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError):
            PacedSimClock(speedup=bad)
