"""Clocks own all waiting: the runtime never calls asyncio.sleep / time.time directly.

`RealClock` follows wall time; `SimClock` runs simulated time `speedup` times faster than
real time (speedup=inf: a discrete-event clock that jumps straight to the earliest deadline).
`Ticker` keeps a periodic loop's period on any of them (every loop's period is in
onboard/periods.py); the clock is injected wherever time is read, so timing tests run on a fake
clock (tests/fakes/clock.py). `computing()` marks host work the mission waits on (the planner's
thread): a discrete-event clock stands still through it, every other clock runs on.
"""

from __future__ import annotations

import asyncio
import heapq
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator
from contextlib import contextmanager

# SimClock(inf): event-loop turns without a new sleep before time moves to the earliest deadline (a
# woken task's chain of awaits runs first), and the real seconds between checks while the host computes.
IDLE_TURNS = 8
COMPUTING_POLL_S = 0.001


class Clock(ABC):
    """Source of time and of waiting for the runtime, vehicles and simulators."""

    @abstractmethod
    def now(self) -> float:
        """Seconds since an arbitrary epoch (simulated seconds for SimClock)."""

    @abstractmethod
    async def sleep(self, seconds: float) -> None:
        """Wait `seconds` of this clock's time."""

    @contextmanager
    def computing(self) -> Iterator[None]:
        """The host computes something the mission waits on (the planner's thread). A clock of
        infinite speed-up stands still meanwhile (computing costs no simulated time); real and
        paced clocks run on, as the vehicle does."""
        yield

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
    would in real time. With speedup=inf it is a discrete-event clock (for tests): every sleep
    waits for its own deadline, and once the event loop has run IDLE_TURNS turns without a new
    sleep, time moves to the earliest deadline and wakes its sleeper. Concurrent sleeps therefore
    end at their own deadlines in order (not at the sum of every task's sleeps), and inside
    `computing()` time stands still, so a planner thread's real seconds cost no simulated time.
    """

    def __init__(self, speedup: float = 1.0, start: float = 0.0) -> None:
        if not speedup > 0:
            raise ValueError(f"speedup must be > 0, got {speedup}")
        self.speedup = speedup
        self._t0_wall = time.perf_counter()
        self._t0_sim = start
        self._virtual = start
        # speedup=inf: (deadline, order, future) of every sleeper; the loop the advancer runs on
        self._sleepers: list[tuple[float, int, asyncio.Future[None]]] = []
        self._order = 0
        self._quiet = 0  # event-loop turns since the last new sleep
        self._computing = 0
        self._advancer: asyncio.AbstractEventLoop | None = None

    def now(self) -> float:
        if math.isinf(self.speedup):
            return self._virtual
        return self._t0_sim + (time.perf_counter() - self._t0_wall) * self.speedup

    async def sleep(self, seconds: float) -> None:
        seconds = max(0.0, seconds)
        if not math.isinf(self.speedup):
            await asyncio.sleep(seconds / self.speedup)
            return
        loop = asyncio.get_running_loop()
        wake: asyncio.Future[None] = loop.create_future()
        heapq.heappush(self._sleepers, (self._virtual + seconds, self._order, wake))
        self._order += 1
        self._quiet = 0
        if self._advancer is not loop:  # none yet, or one left on an earlier (closed) loop
            self._advancer = loop
            loop.call_soon(self._advance, loop)
        await wake

    @contextmanager
    def computing(self) -> Iterator[None]:
        self._computing += 1
        try:
            yield
        finally:
            self._computing -= 1

    def _advance(self, loop: asyncio.AbstractEventLoop) -> None:
        """One advancer turn (speedup=inf): wake the earliest sleeper once the loop is quiet."""
        while self._sleepers and self._sleepers[0][2].done():  # a cancelled sleep
            heapq.heappop(self._sleepers)
        if not self._sleepers:
            self._advancer = None
            return
        if self._computing:
            loop.call_later(COMPUTING_POLL_S, self._advance, loop)
            return
        if self._quiet < IDLE_TURNS:
            self._quiet += 1
            loop.call_soon(self._advance, loop)
            return
        deadline, _, wake = heapq.heappop(self._sleepers)
        self._virtual = max(self._virtual, deadline)
        wake.set_result(None)
        self._quiet = 0
        loop.call_soon(self._advance, loop)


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
