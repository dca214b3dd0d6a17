"""The mission loop's vehicle moves: fenced commands watched to arrival, waits that wake when the
telemetry watch trips, and the reactions of the reaction table (onboard.runtime.safety.REACTIONS):
return, hold then return, yield to a pilot or PX4, disarm. Every wait is promised to the liveness
feeder first (liveness.py); commands are bounded in wall seconds, waits in mission-clock seconds.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable
from typing import Any

from onboard.clock import Clock
from onboard.config import MissionConfig
from onboard.core.grid import GeoGrid
from onboard.periods import (
    ARRIVAL_POLL_MAX_S,
    ARRIVAL_POLL_MIN_S,
    COMMAND_PROMISE_S,
    LANDING_POLL_S,
    RTL_RETRY_FOR_S,
    RTL_RETRY_S,
)
from onboard.runtime import preflight
from onboard.runtime.liveness import Liveness
from onboard.runtime.recorder import EventLog
from onboard.runtime.safety import Geofence, GeofenceViolation, Reaction, Reason, TelemetryWatch, reaction_for
from onboard.vehicle.base import (
    GeoPoint,
    Telemetry,
    Vehicle,
    VehicleError,
    VehicleLinkLost,
    VehicleModeTakeover,
)

ALTITUDE_TOLERANCE_M = 2.0  # over the cell: within the arrival radius and this far from the altitude
LANDING_SLACK_S = 120.0  # beyond the expected return and descent before a landing counts as late


class MissionAbort(Exception):
    """Ends the flight part of a mission: the loop reacts to `reason` as the table says."""

    def __init__(self, reason: Reason, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason, self.detail = reason, detail


def arrival_poll_s(distance_m: float, radius_m: float, speed_m_s: float) -> float:
    """Clock seconds until the next arrival check: sooner the closer (half the time left), a few
    checks per leg instead of one every ARRIVAL_POLL_MIN_S."""
    eta = (distance_m - radius_m) / speed_m_s if math.isfinite(distance_m) else 0.0
    return min(max(0.5 * eta, ARRIVAL_POLL_MIN_S), ARRIVAL_POLL_MAX_S)


class FlightOps:
    def __init__(
        self,
        cfg: MissionConfig,
        grid: GeoGrid,
        vehicle: Vehicle,
        clock: Clock,
        fence: Geofence,
        watch: TelemetryWatch,
        live: Liveness,
        log: EventLog,
        start_cell: tuple[int, int],
    ) -> None:
        self.cfg, self.grid, self.vehicle, self.clock = cfg, grid, vehicle, clock
        self.fence, self.watch, self.live, self.log = fence, watch, live, log
        self.start_cell = start_cell

    # commanding ------------------------------------------------------------------------------
    def check_watch(self) -> None:
        if self.watch.tripped.is_set() and self.watch.reason is not None:
            raise MissionAbort(self.watch.reason, self.watch.detail)

    async def fly_to(self, cell: tuple[int, int]) -> None:
        lat, lon = self.grid.cell_to_latlon(cell)
        await self.goto(GeoPoint(lat, lon, self.cfg.flight.altitude_m))

    async def goto(self, target: GeoPoint) -> None:
        """The one place positions are commanded: fenced, then watched until arrival."""
        f = self.cfg.flight
        try:
            self.fence.check(target)
        except GeofenceViolation as exc:
            raise MissionAbort(Reason.GEOFENCE_BLOCK, f"refused to command {exc}") from None
        await self.command(self.vehicle.goto, target, f.speed_m_s)
        pos = self.vehicle.telemetry().position
        leg_m = self.grid.distance_m((pos.lat, pos.lon), (target.lat, target.lon)) if pos is not None else 0.0
        # The expected flight time plus a slack: a resumed mission's first leg can cross the area.
        deadline = self.clock.now() + leg_m / f.speed_m_s + f.arrival_timeout_s
        while True:
            self.check_watch()
            tel = self.vehicle.telemetry()
            pos, speed = tel.position, tel.ground_speed_m_s
            d = math.inf
            if pos is not None:
                d = self.grid.distance_m((pos.lat, pos.lon), (target.lat, target.lon))
                over = (
                    d <= f.arrival_radius_m and abs(pos.rel_alt_m - target.rel_alt_m) <= ALTITUDE_TOLERANCE_M
                )
                if over and (speed is None or speed <= f.sense_max_speed_m_s):
                    return  # over the cell and slow enough to look
            if self.clock.now() > deadline:
                raise MissionAbort(
                    Reason.ARRIVAL_TIMEOUT,
                    f"not at ({target.lat:.6f}, {target.lon:.6f}) "
                    f"{f.arrival_timeout_s:g} s after the expected arrival",
                )
            await self.wait(arrival_poll_s(d, f.arrival_radius_m, f.speed_m_s))

    async def wait(self, seconds: float) -> None:
        """Sleep on the mission clock, waking at once if the telemetry watch trips."""
        if self.watch.tripped.is_set():
            return
        self.live.promise(seconds)
        sleeper = asyncio.ensure_future(self.clock.sleep(seconds))
        tripped = asyncio.ensure_future(self.watch.tripped.wait())
        _, pending = await asyncio.wait({sleeper, tripped}, return_when=asyncio.FIRST_COMPLETED)
        for task in pending:
            task.cancel()

    async def pause(self, seconds: float) -> None:
        """A planned pause on the mission clock (promised, so the watchdog keeps being fed)."""
        self.live.promise(seconds)
        await self.clock.sleep(seconds)

    async def command(self, fn: Callable[..., Awaitable[Any]], *args: Any) -> None:
        """A flight command: a vehicle error ends the flight with its reason."""
        self.live.promise_wall(COMMAND_PROMISE_S)
        try:
            await fn(*args)
        except VehicleLinkLost as exc:
            raise MissionAbort(Reason.LINK_LOST, str(exc)) from None
        except VehicleModeTakeover as exc:
            raise MissionAbort(Reason.MODE_TAKEOVER, str(exc)) from None
        except VehicleError as exc:
            raise MissionAbort(Reason.VEHICLE_ERROR, str(exc)) from None

    async def attempt(self, name: str, fn: Callable[..., Awaitable[Any]], *args: Any) -> bool:
        """A safety command: a failure is logged, and the reaction goes on."""
        self.live.promise_wall(COMMAND_PROMISE_S)
        try:
            await fn(*args)
            return True
        except VehicleError as exc:
            self.log("command_failed", command=name, error=str(exc))
            return False

    async def confirm_fence(self) -> None:
        try:
            await self.vehicle.confirm_geofence(self.fence.polygon())
        except VehicleError as exc:
            if not self.cfg.safety.software_fence_only:
                raise MissionAbort(
                    Reason.PREFLIGHT_REFUSED,
                    f"{exc}; refusing to take off (safety."
                    "software_fence_only: true flies with the runtime's fence only)",
                ) from None
            self.log(
                "px4_fence_missing", level="WARNING", detail=f"{exc}; flying with the runtime's fence only"
            )

    # pre-flight -----------------------------------------------------------------------------
    def preflight(self, tel: Telemetry, cell: tuple[int, int], connectivity: int, left: int) -> int | None:
        """Before arming: near enough to the area, and `left` moves from `cell` fit the battery.
        Returns the moves that fit where flight.energy_check caps the budget (None: no cap)."""
        f, grid = self.cfg.flight, self.grid
        pos = (tel.position.lat, tel.position.lon) if tel.position is not None else None
        home = (tel.home.lat, tel.home.lon) if tel.home is not None else pos
        why = preflight.area_problem(grid, f.max_transit_m, pos, home)
        if why is not None:
            raise MissionAbort(Reason.PREFLIGHT_REFUSED, why)
        if f.energy_check == "off" or pos is None or home is None:
            return None
        est = preflight.estimate_flight(self.cfg, grid, cell, connectivity, pos, home, left)
        usable = preflight.usable_flight_s(self.cfg, tel.battery_pct)
        self.log(
            "energy_estimate",
            budget=left,
            flight_s=round(est.total_s, 1),
            usable_s=round(usable, 1),
            battery_pct=tel.battery_pct,
            endurance_min=f.endurance_min,
        )
        if est.total_s <= usable:
            return None
        fits = preflight.max_budget(self.cfg, grid, cell, connectivity, pos, home, tel.battery_pct)
        need = (
            f"budget {left} needs ~{est.total_s / 60:.1f} min of flight, the battery gives "
            f"{usable / 60:.1f} min above the {self.cfg.safety.battery_reserve_pct:g} % reserve "
            f"(flight.endurance_min {f.endurance_min:g})"
        )
        if f.energy_check == "cap" and fits > 0:
            self.log("budget_capped", budget=fits, detail=need)
            return fits
        raise MissionAbort(
            Reason.PREFLIGHT_REFUSED,
            f"{need}: at most {fits} moves fit; use --budget {fits} or flight.energy_check: cap",
        )

    # reactions ------------------------------------------------------------------------------
    async def react(self, reason: Reason, detail: str) -> None:
        """What `REACTIONS` says for `reason`: home, hold then home, yield to a pilot / PX4, or disarm."""
        tel = self.vehicle.telemetry()
        reaction = reaction_for(reason, tel.in_air)
        if reaction is Reaction.YIELD:
            # A pilot or PX4's own failsafe has the vehicle: commanding now would fight it.
            self.log("yielded", detail=detail)
            await self.watch_landing(tel, "after yielding")
            return
        if reaction is Reaction.DISARM:  # never left the ground: nothing to bring back
            if tel.armed:
                await self.attempt("disarm", self.vehicle.disarm)
            return
        if reaction is Reaction.HOLD_THEN_RETURN:
            await self.attempt("hold", self.vehicle.hold)
            await self.pause(self.cfg.safety.hold_before_rtl_s)
        await self.return_and_land()

    async def return_and_land(self) -> None:
        """RTL, then leave the landing to PX4: it lands at home (or where it is, near home), and
        nothing is commanded after: not LAND (sent before RTL shows it would fight the RTL), not
        after touchdown (PX4's post-landing failsafe Hold is its own)."""
        v = self.vehicle
        t_give_up = self.clock.now() + RTL_RETRY_FOR_S
        while not await self.attempt("return_to_launch", v.return_to_launch):
            if self.clock.now() > t_give_up:
                self.log("rtl_not_delivered", detail="vehicle unreachable; its own failsafe must act")
                return
            await self.pause(RTL_RETRY_S)
        self.log("return_to_launch")
        await self.watch_landing(v.telemetry(), "after RTL")

    async def watch_landing(self, tel: Telemetry, what: str) -> None:
        """Watch (command nothing) until PX4 has landed and disarmed; log where."""
        home = tel.home or GeoPoint(*self.grid.cell_to_latlon(self.start_cell))
        pos = tel.position
        dist = self.grid.distance_m((pos.lat, pos.lon), (home.lat, home.lon)) if pos else 0.0
        deadline = (
            self.clock.now()
            + preflight.leg_time_s(dist, self.cfg.flight.speed_m_s)
            + preflight.landing_time_s(self.cfg.safety.max_altitude_m)
            + LANDING_SLACK_S
        )
        while self.clock.now() < deadline:
            tel = self.vehicle.telemetry()
            if not tel.armed and not tel.in_air:
                pos = tel.position
                away = self.grid.distance_m((pos.lat, pos.lon), (home.lat, home.lon)) if pos else None
                self.log(
                    "landed",
                    lat=pos.lat if pos else None,
                    lon=pos.lon if pos else None,
                    home_distance_m=None if away is None else round(away, 1),
                )
                return
            await self.pause(LANDING_POLL_S)
        self.log("landing_timeout", detail=f"not landed and disarmed in time {what}")
