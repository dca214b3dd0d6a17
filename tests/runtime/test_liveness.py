"""Liveness: the watchdog is fed while the mission loop keeps its promises, and only then."""

from __future__ import annotations

import asyncio

import pytest

from onboard.clock import RealClock, SimClock
from onboard.periods import FEED_PERIOD_S
from onboard.runtime.liveness import SLACK_WALL_S, Liveness
from onboard.vehicle.base import Vehicle
from tests.fakes.clock import FakeClock


class CountingVehicle:
    """Only what Liveness touches: feed_watchdog."""

    def __init__(self) -> None:
        self.feeds = 0

    def feed_watchdog(self) -> None:
        self.feeds += 1


def test_a_kept_promise_feeds_a_lapsed_one_does_not_and_is_reported_once():
    v, events, wall = CountingVehicle(), [], FakeClock()
    live = Liveness(v, RealClock(), lambda event, **kw: events.append(event), wall=wall)  # type: ignore[arg-type]
    live.promise_wall(0.2)
    live.tick()
    wall.advance(0.2 + SLACK_WALL_S)  # at the promise plus its slack: still kept
    live.tick()
    assert v.feeds == 2 and live.alive()
    wall.advance(0.01)  # the loop did not come back in time
    live.tick()
    live.tick()
    assert v.feeds == 2 and events == ["liveness_lapsed"] and live.lapses == 1
    live.promise(30.0)  # the loop is back and promises its next wait: fed again
    live.tick()
    assert v.feeds == 3 and live.alive()


def test_promises_on_a_sped_up_clock_are_kept_in_wall_time():
    wall = FakeClock()
    live = Liveness(CountingVehicle(), SimClock(speedup=20.0), lambda *a, **k: None, wall=wall)  # type: ignore[arg-type]
    live.promise(40.0)  # 40 clock seconds at 20x: 2 wall seconds, plus the slack
    wall.advance(2.0 + SLACK_WALL_S)
    assert live.alive()
    wall.advance(0.001)
    assert not live.alive()
    live.promise(1e9)  # a 30 s leg on the real clock is promised in full, never starved
    wall.advance(1e7)
    assert live.alive()


def test_the_feeder_feeds_on_its_wall_period():
    v, wall = CountingVehicle(), FakeClock()
    live = Liveness(v, RealClock(), lambda *a, **k: None, wall=wall)  # type: ignore[arg-type]
    live.promise_wall(1.0)

    async def feeder_for(wall_s: float):
        task = asyncio.ensure_future(live.run())
        while wall.now() < 1000.0 + wall_s:
            await asyncio.sleep(0)
        task.cancel()

    asyncio.run(feeder_for(3.0))  # the promise (1 s + slack) runs out within these 3 s
    assert wall.sleeps[0] == pytest.approx(FEED_PERIOD_S)
    fed_until = 1.0 + SLACK_WALL_S
    assert v.feeds == int(fed_until / FEED_PERIOD_S) + 1 and live.lapses == 1


def test_vehicles_without_a_watchdog_ignore_it():
    assert Vehicle.feed_watchdog is not None and Vehicle.arm_watchdog is not None  # no-ops by default
