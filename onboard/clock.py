"""Clocks own all waiting: the runtime never calls asyncio.sleep / time.time directly.

`RealClock` follows wall time; `SimClock` runs simulated time `speedup` times faster than
real time (speedup=inf jumps straight to the next deadline). `Ticker` keeps a periodic loop's
period on any of them (every loop's period is in onboard/periods.py); the clock is injected
wherever time is read, so timing tests run on a fake clock (tests/fakes/clock.py).
"""

from __future__ import annotations

import asyncio
import math
import time
from abc import ABC, abstractmethod


class Clock(ABC):
    """Source of time and of waiting for the runtime, vehicles and simulators."""

    @abstractmethod
    def now(self) -> float:
        """Seconds since an arbitrary epoch (simulated seconds for SimClock)."""

    @abstractmethod
    async def sleep(self, seconds: float) -> None:
        """Wait `seconds` of this clock's time."""

    @property
    def rate(self) -> float:
        """Clock seconds per wall second (1 for real time; the speed-up of a simulated clock)."""
        return float(getattr(self, "speedup", 1.0))


class RealClock(Clock):
    def now(self) -> float:
        return time.monotonic()

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds))


class SimClock(Clock):
    """Simulated time that advances `speedup` x faster than the wall clock.

    Simulated time is derived from wall time, so tasks that wait on it interleave as they
    would in real time. With speedup=inf every sleep returns after one event-loop turn and
    advances time by exactly the requested amount (deterministic, for tests).
    """

    def __init__(self, speedup: float = 1.0, start: float = 0.0) -> None:
        if not speedup > 0:
            raise ValueError(f"speedup must be > 0, got {speedup}")
        self.speedup = speedup
        self._t0_wall = time.perf_counter()
        self._t0_sim = start
        self._virtual = start

    def now(self) -> float:
        if math.isinf(self.speedup):
            return self._virtual
        return self._t0_sim + (time.perf_counter() - self._t0_wall) * self.speedup

    async def sleep(self, seconds: float) -> None:
        seconds = max(0.0, seconds)
        if math.isinf(self.speedup):
            self._virtual += seconds
            await asyncio.sleep(0)
            return
        await asyncio.sleep(seconds / self.speedup)


class Ticker:
    """Keeps a loop's period on a clock and measures how late it runs (openpilot's Ratekeeper).

        tick = Ticker(0.5, clock)
        while True:
            work()
            await tick.wait()

    Deadlines are fixed (start + k * period), so the work's own duration does not stretch the
    period. A tick that finds its deadline passed (the loop was blocked, or another task moved a
    simulated clock past it) counts as lagged and the schedule restarts from now, a full period on:
    no burst of catch-up ticks (a sample or a feed repeated at once says nothing new).
    """

    def __init__(self, period_s: float, clock: Clock) -> None:
        if not period_s > 0:
            raise ValueError(f"period must be > 0 s, got {period_s}")
        self.period_s, self.clock = period_s, clock
        self._next = clock.now() + period_s  # the deadline the next wait() sleeps to
        self.ticks = 0
        self.lagged = 0  # ticks that found their deadline already passed
        self.max_lag_s = 0.0

    def remaining(self) -> float:
        """Clock seconds to sleep for this tick (and move on to the next deadline)."""
        now = self.clock.now()
        left = self._next - now
        self.ticks += 1
        if left < 0:
            self.lagged += 1
            self.max_lag_s = max(self.max_lag_s, -left)
            left = self.period_s
            self._next = now + 2 * self.period_s
        else:
            self._next += self.period_s
        return left

    async def wait(self) -> None:
        """Sleep until the next deadline."""
        await self.clock.sleep(self.remaining())
