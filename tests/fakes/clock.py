"""A clock that moves only when told: timing tests run on it instead of real sleeps."""

from __future__ import annotations

import asyncio

from onboard.clock import Clock


class FakeClock(Clock):
    """`now()` is what the test set; `advance(s)` moves it. `sleep(s)` advances the clock by `s`
    at once (one event-loop turn), so loops on it run without waiting; `sleeps` records them."""

    def __init__(self, start: float = 1000.0) -> None:
        self.t = float(start)
        self.sleeps: list[float] = []

    def now(self) -> float:
        return self.t

    def advance(self, seconds: float) -> None:
        self.t += seconds

    async def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.t += max(0.0, seconds)
        await asyncio.sleep(0)

    def __call__(self) -> float:  # usable where a `wall: Callable[[], float]` is injected
        return self.t
