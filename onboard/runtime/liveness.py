"""Liveness: the vehicle's stall watchdog is fed with proof that the mission loop is alive.

The mission loop promises when it will next be heard from - before every wait it plans (an
arrival poll, the hold before a return, a planner call, a vehicle command) it calls `promise()`
with that wait's length. A feeder task feeds the vehicle's watchdog every FEED_PERIOD_S wall
seconds while the latest promise holds. So the watchdog
- never starves in normal flight, however long a leg or a planned wait lasts (each is promised),
- fires when the event loop blocks (the feeder cannot run: the watchdog thread times out), and
- fires when the mission loop hangs in an await it did not promise (the promise lapses, the
  feeder stops feeding, the watchdog times out `timeout` seconds later).
Promises are given in mission-clock seconds and kept in wall time (the clock's `rate` converts),
because the watchdog measures wall time.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from onboard.clock import Clock, RealClock, Ticker
from onboard.periods import FEED_PERIOD_S
from onboard.vehicle.base import Vehicle

SLACK_WALL_S = 1.0  # a promise is kept if the loop is back within this much wall time after it


class Liveness:
    def __init__(
        self, vehicle: Vehicle, clock: Clock, log: Callable[..., Any], wall: Clock | None = None
    ) -> None:
        """`wall`: the watchdog's time base (real time; a fake clock in tests)."""
        self.vehicle, self.clock, self.log = vehicle, clock, log
        self._wall = wall or RealClock()
        self._deadline_wall = self._wall.now() + SLACK_WALL_S
        self._lapsed = False
        self.lapses = 0

    def promise(self, clock_s: float) -> None:
        """The mission loop will be back within `clock_s` mission-clock seconds."""
        self.promise_wall(max(0.0, clock_s) / self.clock.rate)  # rate inf: 0 wall seconds

    def promise_wall(self, wall_s: float) -> None:
        """The same for a wait bounded in wall seconds (a vehicle command, a planner call)."""
        self._deadline_wall = self._wall.now() + wall_s + SLACK_WALL_S
        self._lapsed = False

    def alive(self) -> bool:
        return self._wall.now() <= self._deadline_wall

    def tick(self) -> None:
        """One feeder turn: feed while the promise holds; report a lapse once."""
        if self.alive():
            self.vehicle.feed_watchdog()
        elif not self._lapsed:
            self._lapsed = True
            self.lapses += 1
            self.log("liveness_lapsed", detail="mission loop missed its promised return; watchdog not fed")

    async def run(self) -> None:
        ticker = Ticker(FEED_PERIOD_S, self._wall)
        while True:
            self.tick()
            await ticker.wait()
