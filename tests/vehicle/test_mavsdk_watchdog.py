"""StallWatchdog on a fake wall clock: `check()` is the thread's turn, called by the test (no
thread, no sleeps)."""

from __future__ import annotations

import pytest

from onboard.vehicle.mavsdk_watchdog import StallWatchdog
from tests.fakes.clock import FakeClock


def watchdog(timeout_s: float = 5.0, on_expire=None):
    wall, fired = FakeClock(), []
    wd = StallWatchdog(timeout_s, on_expire or fired.append, now=wall)
    return wd, wall, fired


def test_fires_once_when_armed_and_starved_beyond_the_timeout():
    wd, wall, fired = watchdog()
    wd.arm()
    wall.advance(5.0)
    assert not wd.check() and fired == []  # at the timeout: not yet
    wall.advance(0.25)
    assert wd.check() and fired == [pytest.approx(5.25)] and wd.expired
    assert not wd.armed  # disarmed by firing: it never fires twice
    wall.advance(60.0)
    assert not wd.check() and len(fired) == 1


def test_feeding_keeps_it_quiet_and_disarmed_it_never_fires():
    wd, wall, fired = watchdog()
    wd.arm()
    for _ in range(20):  # 80 s of flight, fed every 4 s
        wall.advance(4.0)
        wd.feed()
        assert not wd.check()
    wd.disarm()
    wall.advance(100.0)
    assert not wd.check() and fired == [] and not wd.expired


def test_arming_restarts_the_starvation_count():
    wd, wall, fired = watchdog()
    wall.advance(100.0)  # not fed while on the ground, unarmed
    wd.arm()
    assert not wd.check()
    wall.advance(5.1)
    assert wd.check() and fired == [pytest.approx(5.1)]


def test_a_failing_action_does_not_kill_the_watchdog():
    def explode(starved_s: float) -> None:
        raise RuntimeError("MAVSDK said no")

    wd, wall, _ = watchdog(on_expire=explode)
    wd.arm()
    wall.advance(6.0)
    assert wd.check() and wd.expired  # raised inside, logged, and the watchdog is still usable
    wd.arm()
    wall.advance(6.0)
    assert wd.check()


def test_a_timeout_must_be_positive():
    with pytest.raises(ValueError):
        StallWatchdog(0.0, lambda s: None)
