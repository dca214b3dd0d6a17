"""SimClock(speedup=inf), the tests' discrete-event clock (onboard/clock.py): sleeps end at their own
deadlines in order, periodic tasks keep their periods side by side, and time stands still while the
host computes inside `computing()`."""

from __future__ import annotations

import asyncio
import math
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from onboard.clock import RealClock, SimClock, Ticker


def test_concurrent_sleeps_end_at_their_own_deadlines_in_order():
    clock = SimClock(speedup=math.inf)
    woke: list[tuple[str, float]] = []

    async def sleeper(name: str, s: float) -> None:
        await clock.sleep(s)
        woke.append((name, clock.now()))

    async def main() -> None:
        await asyncio.gather(sleeper("three", 3.0), sleeper("one", 1.0), sleeper("two", 2.0))

    asyncio.run(main())
    assert woke == [("one", 1.0), ("two", 2.0), ("three", 3.0)]  # the latest deadline, not the sum (6)


def test_periodic_tasks_keep_their_periods_side_by_side():
    clock = SimClock(speedup=math.inf)

    async def loop_of(period: float, until: float) -> Ticker:
        tick = Ticker(period, clock)
        while clock.now() < until - 1e-9:
            await tick.wait()
        return tick

    async def main() -> list[Ticker]:
        return list(await asyncio.gather(loop_of(0.1, 10.0), loop_of(1.0, 10.0), loop_of(0.25, 10.0)))

    fast, slow, mid = asyncio.run(main())
    assert clock.now() == pytest.approx(10.0)
    assert (fast.ticks, slow.ticks, mid.ticks) == (100, 10, 40)
    assert fast.lagged == slow.lagged == mid.lagged == 0  # no task's sleep moved another's deadline


def test_time_stands_still_while_the_host_computes():
    """The planner's thread works 0.3 real seconds while a 10 Hz loop sleeps: inside computing() no
    simulated time passes (the old clock added every turn's sleep: seconds of phantom hover)."""
    clock = SimClock(speedup=math.inf)
    pool = ThreadPoolExecutor(1)

    async def ten_hz() -> None:
        while True:
            await clock.sleep(0.1)

    async def main() -> tuple[float, float, float]:
        loop_task = asyncio.ensure_future(ten_hz())
        await clock.sleep(1.0)
        before = clock.now()
        with clock.computing():
            await asyncio.get_running_loop().run_in_executor(pool, time.sleep, 0.3)
        during = clock.now()
        await clock.sleep(1.0)
        loop_task.cancel()
        return before, during, clock.now()

    try:
        before, during, after = asyncio.run(main())
    finally:
        pool.shutdown()
    assert before == pytest.approx(1.0) and during == pytest.approx(1.0) and after == pytest.approx(2.0)


def test_a_cancelled_sleep_and_a_new_event_loop_do_not_stall_the_clock():
    clock = SimClock(speedup=math.inf)

    async def first() -> None:
        task = asyncio.ensure_future(clock.sleep(100.0))
        await clock.sleep(1.0)
        task.cancel()  # its deadline (100 s) never comes

    asyncio.run(first())
    asyncio.run(clock.sleep(2.0))  # a second asyncio.run: the advancer starts again on the new loop
    assert clock.now() == pytest.approx(3.0)


def test_real_and_finite_clocks_run_on_while_computing():
    for clock in (RealClock(), SimClock(speedup=1000.0)):
        t0 = clock.now()
        with clock.computing():
            time.sleep(0.01)
        assert clock.now() > t0
