"""Safety pieces without flying: the fence with home and its corridor, and the reaction table."""

from __future__ import annotations

import asyncio
import json

import pytest

from onboard.config import SafetyConfig
from onboard.core.grid import GeoGrid
from onboard.periods import WATCH_PERIOD_S
from onboard.runtime.safety import (
    REACTIONS,
    FlightStats,
    Geofence,
    GeofenceViolation,
    Reaction,
    Reason,
    TelemetryWatch,
    fault_reason,
    reaction_for,
)
from onboard.vehicle.base import (
    GeoPoint,
    Telemetry,
    VehicleError,
    VehicleFailsafe,
    VehicleLinkLost,
    VehicleModeTakeover,
    VehicleWatchdogExpired,
)
from tests.fakes.clock import FakeClock
from tests.fakes.mission import BOUNDS


def test_fence_grows_to_hold_home_and_the_corridor():
    grid = GeoGrid(BOUNDS)
    fence = Geofence(grid, margin_m=30.0, max_altitude_m=120.0)
    w, h = grid.size_m()
    home = grid.local_to_latlon(w / 2 + 800.0, 0.0)  # 800 m east of the area's east edge
    corridor = grid.local_to_latlon(w / 2 + 400.0, 0.0)
    assert fence.violation(GeoPoint(*home, 60.0)) is not None
    assert fence.violation(GeoPoint(*corridor, 60.0)) is not None
    fence.include(*home)
    assert fence.includes_home
    assert fence.clearance_m(*home) == pytest.approx(30.0, abs=0.5)
    assert fence.violation(GeoPoint(*corridor, 60.0)) is None
    for corner in grid.bounds.polygon():  # the area keeps its margin
        assert fence.clearance_m(*corner) == pytest.approx(30.0, abs=0.5)
    beyond = grid.local_to_latlon(w / 2 + 900.0, 0.0)
    assert "outside the search area and home plus 30 m" in fence.violation(GeoPoint(*beyond, 60.0))
    assert "altitude" in fence.violation(GeoPoint(*grid.bounds.centre, 121.0))
    poly = fence.polygon()
    assert len(poly) >= 5 and all(len(p) == 2 for p in poly)  # a convex hull, as uploaded to PX4


@pytest.mark.parametrize(
    "reason, in_air, reaction",
    [
        (Reason.LOW_BATTERY, True, Reaction.RETURN),
        (Reason.BUDGET_END, True, Reaction.RETURN),
        (Reason.MODE_TAKEOVER, True, Reaction.YIELD),
        (Reason.PX4_FAILSAFE, True, Reaction.YIELD),
        (Reason.WATCHDOG, True, Reaction.HOLD_THEN_RETURN),
        (Reason.LINK_LOST, True, Reaction.HOLD_THEN_RETURN),
        (Reason.GEOFENCE_BREACH, True, Reaction.HOLD_THEN_RETURN),
        (Reason.PLANNER_STALL, True, Reaction.HOLD_THEN_RETURN),
        (Reason.RUNTIME_ERROR, True, Reaction.HOLD_THEN_RETURN),
        (Reason.PREFLIGHT_REFUSED, True, Reaction.DISARM),
        (Reason.PREFLIGHT_REFUSED, False, Reaction.DISARM),
        (Reason.LOW_BATTERY, False, Reaction.DISARM),  # on the ground there is nothing to bring back
        (Reason.WATCHDOG, False, Reaction.DISARM),
    ],
)
def test_reaction_table(reason, in_air, reaction):
    assert reaction_for(reason, in_air) is reaction


def test_every_reason_has_its_row_and_reads_as_its_name():
    assert set(REACTIONS) == set(Reason)  # a new reason is a decision, not a default
    assert Reason("link_lost") is Reason.LINK_LOST and str(Reason.LINK_LOST) == "link_lost"
    assert f"{Reason.GEOFENCE_BLOCK}" == "geofence_block" and json.dumps(Reason.WATCHDOG) == '"watchdog"'
    with pytest.raises(ValueError):
        Reason("safety")


@pytest.mark.parametrize(
    "fault, reason",
    [
        (VehicleWatchdogExpired("starved"), Reason.WATCHDOG),
        (VehicleFailsafe("RTL"), Reason.PX4_FAILSAFE),
        (VehicleModeTakeover("POSCTL"), Reason.MODE_TAKEOVER),
        (VehicleLinkLost("no heartbeat"), Reason.LINK_LOST),
        (VehicleError("refused"), None),  # an ordinary command failure is no sticky verdict
    ],
)
def test_fault_reasons_subclasses_first(fault, reason):
    assert fault_reason(fault) is reason


# ----- Geofence ---------------------------------------------------------------------------------
def test_fence_gate_refuses_outside_and_too_high_and_passes_inside():
    grid = GeoGrid(BOUNDS)
    fence = Geofence(grid, margin_m=30.0, max_altitude_m=120.0)
    w, h = grid.size_m()
    centre = grid.bounds.centre
    fence.check(GeoPoint(*centre, 120.0))  # at the limit: allowed
    fence.check(GeoPoint(*grid.local_to_latlon(w / 2 + 25.0, 0.0), 60.0))  # inside the margin
    with pytest.raises(GeofenceViolation, match="altitude 120.5 m above the limit 120.0 m"):
        fence.check(GeoPoint(*centre, 120.5))
    with pytest.raises(GeofenceViolation, match="outside the search area plus 30 m"):
        fence.check(GeoPoint(*grid.local_to_latlon(w / 2 + 35.0, 0.0), 60.0))
    assert not fence.includes_home
    assert fence.clearance_m(*centre) == pytest.approx(min(w, h) / 2 + 30.0, abs=0.5)  # nearest edge
    assert fence.clearance_m(*grid.local_to_latlon(w / 2 + 40.0, 0.0)) == pytest.approx(-10.0, abs=0.5)


# ----- TelemetryWatch on hand-fed telemetry -------------------------------------------------------
class FakeVehicle:
    """What the watch reads: telemetry() and the sticky fault."""

    def __init__(self, tel: Telemetry) -> None:
        self.tel, self.fault = tel, None

    def telemetry(self) -> Telemetry:
        return self.tel


def watch_over(centre_offset_m: float = 0.0, **tel_fields):
    grid = GeoGrid(BOUNDS)
    clock = FakeClock(start=100.0)
    lat, lon = grid.local_to_latlon(centre_offset_m, 0.0)
    tel = Telemetry(
        position=GeoPoint(lat, lon, 60.0),
        battery_pct=80.0,
        armed=True,
        in_air=True,
        connected=True,
        stamp=clock.now(),
        **tel_fields,
    )
    log: list[tuple[str, dict]] = []
    stats = FlightStats()
    watch = TelemetryWatch(
        FakeVehicle(tel),
        clock,
        SafetyConfig(),
        Geofence(grid, 30.0, 120.0),
        stats,
        lambda event, **kw: log.append((event, kw)),
    )
    points: list[tuple[float, float, float, float]] = []
    watch.track_sink = points.append
    return watch, tel, clock, log, points


def test_watch_keeps_the_track_and_flight_statistics_only_in_the_air():
    watch, tel, clock, _, points = watch_over()
    grid = watch.fence.grid
    for i in range(9):  # 4 s at 0.5 s, flying east at 10 m/s
        tel.position = GeoPoint(*grid.local_to_latlon(5.0 * i, 0.0), 60.0)
        tel.battery_pct = 80.0 - i
        tel.stamp = clock.now()
        watch.sample()
        clock.advance(0.5)
    assert watch.stats.flight_time_s == pytest.approx(4.0)
    assert watch.stats.distance_m == pytest.approx(40.0, rel=1e-3)
    assert watch.stats.min_battery_pct == 72.0
    assert [round(p[0], 3) for p in points] == [100.0, 102.0, 104.0]  # a track point every 2 s ...
    assert watch.stats.track == points  # ... kept and handed to the sink
    tel.in_air = False  # landed: time and distance stop counting
    tel.position = GeoPoint(*grid.local_to_latlon(100.0, 0.0), 0.0)
    watch.sample()
    assert watch.stats.flight_time_s == pytest.approx(4.0) and watch.stats.distance_m == pytest.approx(
        40.0, rel=1e-3
    )
    assert not watch.tripped.is_set()


def test_checks_wait_for_the_flight_then_trip_once_with_the_first_reason():
    watch, tel, clock, log, _ = watch_over(centre_offset_m=5000.0)  # far outside the fence
    tel.battery_pct = 5.0
    clock.advance(60.0)  # telemetry 60 s old
    watch.sample()
    assert not watch.tripped.is_set()  # before take-off: no battery, fence or staleness checks
    watch.armed_checks = True
    watch.sample()
    assert (
        watch.tripped.is_set()
        and watch.reason is Reason.LINK_LOST
        and "no telemetry for 60.0 s" in watch.detail
    )
    watch.trip(Reason.LOW_BATTERY, "later")  # the first reason stays
    assert watch.reason is Reason.LINK_LOST and log == [
        ("safety", {"reason": Reason.LINK_LOST, "detail": watch.detail})
    ]


@pytest.mark.parametrize(
    "setup, reason, words",
    [
        (
            lambda w, t: setattr(t, "battery_pct", 19.5),
            Reason.LOW_BATTERY,
            "battery 19.5 % below reserve 20 %",
        ),
        (
            lambda w, t: setattr(t, "position", GeoPoint(*w.fence.grid.local_to_latlon(5000.0, 0.0), 60.0)),
            Reason.GEOFENCE_BREACH,
            "outside the search area",
        ),
        (lambda w, t: setattr(t, "connected", False), Reason.LINK_LOST, "vehicle reports no connection"),
        (
            lambda w, t: setattr(w.vehicle, "fault", VehicleFailsafe("PX4 failsafe switched to RTL")),
            Reason.PX4_FAILSAFE,
            "switched to RTL",
        ),
        (
            lambda w, t: setattr(w.vehicle, "fault", VehicleWatchdogExpired("starved")),
            Reason.WATCHDOG,
            "starved",
        ),
    ],
)
def test_each_check_trips_its_reason(setup, reason, words):
    watch, tel, _, _, _ = watch_over()
    watch.armed_checks = True
    watch.sample()
    assert not watch.tripped.is_set()  # healthy, inside, fresh
    setup(watch, tel)
    watch.sample()
    assert watch.reason is reason and words in watch.detail


def test_a_sticky_fault_comes_before_everything_else():
    watch, tel, _, _, _ = watch_over()
    watch.armed_checks = True
    tel.battery_pct, tel.connected = 1.0, False
    watch.vehicle.fault = VehicleModeTakeover("pilot on the sticks")
    watch.sample()
    assert watch.reason is Reason.MODE_TAKEOVER


def test_a_breach_on_the_ground_is_no_breach():
    watch, tel, _, _, _ = watch_over(centre_offset_m=5000.0)
    watch.armed_checks, tel.in_air = True, False
    watch.sample()
    assert not watch.tripped.is_set()


def test_the_watch_samples_on_its_period():
    watch, _, clock, _, _ = watch_over()

    async def two_periods():
        task = asyncio.ensure_future(watch.run())
        while clock.now() < 101.0:
            await asyncio.sleep(0)
        task.cancel()

    asyncio.run(two_periods())
    assert clock.sleeps[:2] == [WATCH_PERIOD_S, WATCH_PERIOD_S]  # the clock's time, no real sleeps
