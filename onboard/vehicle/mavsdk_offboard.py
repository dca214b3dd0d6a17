"""Offboard position control for MavsdkVehicle (`goto_method="offboard"`).

A goto moves a "carrot" position setpoint from where the vehicle is to the target at the
commanded speed; MAVSDK re-sends the last setpoint at 20 Hz (PX4 drops OFFBOARD without fresh
setpoints). Why a carrot and not the goal at once: PX4's offboard position control flies a far
setpoint at its maximum speed, ignoring the mission's speed.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable, Sequence
from typing import Any

from mavsdk.asyncio.plugins.offboard import PositionNedYaw
from pyproj import Geod

from onboard.clock import Clock, RealClock, Ticker
from onboard.vehicle.base import GeoPoint, VehicleError

GEOD = Geod(ellps="WGS84")
Ned = tuple[float, float, float]


class OffboardSetpoints:
    """`call(what, make_coro)` is the vehicle's timed MAVSDK call; `stopped()` is true once commanding
    must end (a fault). `clock` times the carrot's progress (mission time: the vehicle's own
    time base); its cadence is wall time."""

    def __init__(
        self,
        offboard: Any,
        clock: Clock,
        rate_hz: float,
        call: Callable[..., Awaitable[Any]],
        stopped: Callable[[], bool],
    ) -> None:
        self._offboard, self._clock, self._rate_hz = offboard, clock, rate_hz
        self._call, self._stopped = call, stopped
        self._wall = RealClock()
        self.active = False  # OFFBOARD started by us and not stopped since
        self._carrot: asyncio.Task[None] | None = None

    async def fly_to(
        self,
        pos: GeoPoint,
        ned: Ned,
        target: GeoPoint,
        rel_alt: float,
        speed_m_s: float,
        yaw_now_deg: float,
        before_start: Callable[[], None],
    ) -> None:
        """Start (or re-aim) the carrot from the vehicle's position `pos` / `ned` towards `target`."""
        az, _, dist = GEOD.inv(pos.lon, pos.lat, target.lon, target.lat)
        goal = (
            ned[0] + dist * math.cos(math.radians(az)),
            ned[1] + dist * math.sin(math.radians(az)),
            ned[2] - (rel_alt - pos.rel_alt_m),
        )
        yaw = az % 360.0 if dist > 1.0 else yaw_now_deg
        self.cancel()
        if not self.active:  # a setpoint must exist before start() (else NO_SETPOINT_SET)
            await self._set("offboard setpoint", ned, yaw)
            before_start()
            await self._call("start offboard", self._offboard.start)
            self.active = True
        self._carrot = asyncio.get_running_loop().create_task(self._fly(ned, goal, yaw, speed_m_s))

    async def _set(self, what: str, point: Sequence[float], yaw: float) -> None:
        await self._call(what, lambda: self._offboard.set_position_ned(PositionNedYaw(*point, yaw)))

    async def _fly(self, start: Ned, goal: Ned, yaw: float, speed: float) -> None:
        """Move the setpoint from start to goal at `speed` (MAVSDK re-sends the last one)."""
        length = math.dist(start, goal)
        t0 = self._clock.now()
        tick = Ticker(1.0 / self._rate_hz, self._wall)  # the carrot's cadence: wall time
        while not self._stopped():
            frac = 1.0 if length < 1e-6 else min(1.0, speed * (self._clock.now() - t0) / length)
            await self._set(
                "offboard setpoint", [s + (g - s) * frac for s, g in zip(start, goal, strict=True)], yaw
            )
            if frac >= 1.0:
                return
            await tick.wait()

    def cancel(self) -> None:
        """Stop moving the carrot (the last setpoint stays: the vehicle stops there)."""
        if self._carrot is not None:
            self._carrot.cancel()
            self._carrot = None

    def leave(self) -> None:
        """We are switching away from OFFBOARD (MAVSDK stops streaming once PX4 shows another mode)."""
        self.cancel()
        self.active = False

    async def stop(self, what: str) -> None:
        """Stop the setpoint stream; PX4 then switches to HOLD."""
        self.leave()
        await self._call(what, self._offboard.stop)

    async def close(self) -> None:
        task, self._carrot = self._carrot, None
        if task is not None:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)


def check_offboard_inputs(pos: GeoPoint | None, ned: Ned | None) -> tuple[GeoPoint, Ned]:
    if pos is None or ned is None:
        raise VehicleError("goto: no position / local position from the vehicle yet")
    return pos, ned
