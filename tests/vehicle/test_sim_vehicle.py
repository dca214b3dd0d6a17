"""SimVehicle kinematics on a SimClock, and its fault injection."""

from __future__ import annotations

import asyncio
import math

import pytest
from pyproj import Geod

from onboard.clock import SimClock
from onboard.vehicle.base import GeoPoint, VehicleError, VehicleLinkLost
from onboard.vehicle.sim_vehicle import SimVehicle, SimVehicleParams

HOME = GeoPoint(-33.8, 151.2, 0.0)
GEOD = Geod(ellps="WGS84")


def dist(a: GeoPoint, b: GeoPoint) -> float:
    return GEOD.inv(a.lon, a.lat, b.lon, b.lat)[2]


def test_takeoff_goto_rtl_land_with_exact_timing():
    clock = SimClock(speedup=math.inf)
    v = SimVehicle(clock, HOME, SimVehicleParams(climb_rate_m_s=2.0, rtl_speed_m_s=10.0, endurance_min=50.0))

    async def main():
        async with v:
            await v.wait_ready(5)
            with pytest.raises(VehicleError, match="not armed"):
                await v.takeoff(30)
            await v.arm()
            t0 = clock.now()
            await v.takeoff(30.0)
            assert clock.now() - t0 == pytest.approx(15.0, abs=0.3)  # 30 m at 2 m/s
            tel = v.telemetry()
            assert tel.in_air and tel.position.rel_alt_m == pytest.approx(30.0) and tel.flight_mode == "HOLD"
            lon, lat, _ = GEOD.fwd(HOME.lon, HOME.lat, 90.0, 200.0)  # 200 m east
            target = GeoPoint(lat, lon, 30.0)
            await v.goto(target, 8.0)
            await clock.sleep(12.5)
            assert dist(v.telemetry().position, HOME) == pytest.approx(100.0, abs=0.5)  # half-way at 8 m/s
            await clock.sleep(20.0)
            assert dist(v.telemetry().position, target) < 0.01  # stopped at the target
            battery = v.telemetry().battery_pct
            assert battery == pytest.approx(100 - 100 * (clock.now() - t0) / (50 * 60), abs=0.2)
            await v.return_to_launch()
            assert v.telemetry().flight_mode == "RETURN_TO_LAUNCH"
            await clock.sleep(20.0 + 15.0 + 1.0)  # 200 m at 10 m/s, then 30 m down at 2 m/s
            tel = v.telemetry()
            assert not tel.armed and not tel.in_air and dist(tel.position, HOME) < 0.01

    asyncio.run(main())


def test_link_loss_freezes_telemetry_and_refuses_commands():
    clock = SimClock(speedup=math.inf)
    v = SimVehicle(clock, HOME)

    async def main():
        async with v:
            await v.arm()
            await v.takeoff(10.0)
            stamp = v.telemetry().stamp
            v.fail_link(5.0)
            await clock.sleep(2.0)
            tel = v.telemetry()
            assert not tel.connected and tel.stamp == stamp
            with pytest.raises(VehicleLinkLost):
                await v.hold()
            await clock.sleep(4.0)
            assert v.telemetry().connected and v.telemetry().stamp > stamp
            await v.hold()

    asyncio.run(main())


def test_drift_and_battery_injection():
    clock = SimClock(speedup=math.inf)
    v = SimVehicle(clock, HOME)

    async def main():
        async with v:
            await v.arm()
            await v.takeoff(10.0)
            v.drift(east_m=0.0, north_m=500.0)
            assert dist(v.telemetry().position, HOME) == pytest.approx(500.0, abs=0.1)
            v.set_battery(12.0)
            assert v.telemetry().battery_pct == pytest.approx(12.0, abs=0.01)

    asyncio.run(main())


def test_goto_refused_on_the_ground():
    clock = SimClock(speedup=math.inf)
    v = SimVehicle(clock, HOME)

    async def main():
        async with v:
            await v.arm()
            with pytest.raises(VehicleError, match="not flying"):
                await v.goto(HOME, 5.0)

    asyncio.run(main())
