"""Safety: the geofence gate on every command and the telemetry watch that triggers reactions.

Every position the runtime commands goes through `Geofence.check` (the search area plus a margin,
and once home is known the corridor from home to it; altitude limit): a command outside is never
sent, and the same polygon is uploaded to PX4. `TelemetryWatch` samples the vehicle's
latest-value telemetry on the mission clock, keeps the track and the flight statistics, and
raises a reason (low battery, link lost, geofence breach, watchdog) that the mission loop reacts
to as `REACTIONS` says.
"""

from __future__ import annotations

import asyncio
import enum
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from onboard.clock import Clock, Ticker
from onboard.config import SafetyConfig
from onboard.core.grid import GeoGrid
from onboard.periods import WATCH_PERIOD_S
from onboard.vehicle.base import (
    GeoPoint,
    Vehicle,
    VehicleError,
    VehicleFailsafe,
    VehicleLinkLost,
    VehicleModeTakeover,
    VehicleWatchdogExpired,
)

TrackSink = Callable[[tuple[float, float, float, float]], None]


class Reason(str, enum.Enum):
    """Why a mission ends or reacts. A str, so records and summary.json carry the plain name."""

    BUDGET_END = "budget_end"  # the normal end, not a safety reason: return and land
    LOW_BATTERY = "low_battery"
    LINK_LOST = "link_lost"
    GEOFENCE_BREACH = "geofence_breach"  # the vehicle is outside the fence
    GEOFENCE_BLOCK = "geofence_block"  # a command outside the fence was refused (never sent)
    WATCHDOG = "watchdog"  # the vehicle's stall watchdog fired
    PX4_FAILSAFE = "px4_failsafe"
    MODE_TAKEOVER = "mode_takeover"
    PLANNER_STALL = "planner_stall"  # no valid next cell in time
    ARRIVAL_TIMEOUT = "arrival_timeout"
    VEHICLE_ERROR = "vehicle_error"
    RUNTIME_ERROR = "runtime_error"  # a bug or unexpected failure in the loop
    PREFLIGHT_REFUSED = "preflight_refused"  # the runtime refused to take off (exit 2)
    PREFLIGHT_FAILED = "preflight_failed"  # the vehicle failed getting ready, arming or taking off

    def __str__(self) -> str:
        return self.value


class Reaction(enum.Enum):
    RETURN = "return"  # straight home (RTL)
    HOLD_THEN_RETURN = "hold_then_return"  # stop where we are, then RTL
    YIELD = "yield"  # a pilot or PX4 has the vehicle: command nothing, watch it land
    DISARM = "disarm"  # never left the ground: disarm if armed


# reason -> reaction in the air (on the ground every reason disarms: nothing to bring back). Every
# reason has its row (a test checks): a new reason is a decision, not a default.
REACTIONS: dict[Reason, Reaction] = {
    Reason.BUDGET_END: Reaction.RETURN,
    Reason.LOW_BATTERY: Reaction.RETURN,
    Reason.LINK_LOST: Reaction.HOLD_THEN_RETURN,
    Reason.GEOFENCE_BREACH: Reaction.HOLD_THEN_RETURN,
    Reason.GEOFENCE_BLOCK: Reaction.HOLD_THEN_RETURN,
    Reason.WATCHDOG: Reaction.HOLD_THEN_RETURN,
    Reason.PX4_FAILSAFE: Reaction.YIELD,
    Reason.MODE_TAKEOVER: Reaction.YIELD,
    Reason.PLANNER_STALL: Reaction.HOLD_THEN_RETURN,
    Reason.ARRIVAL_TIMEOUT: Reaction.HOLD_THEN_RETURN,
    Reason.VEHICLE_ERROR: Reaction.HOLD_THEN_RETURN,
    Reason.RUNTIME_ERROR: Reaction.HOLD_THEN_RETURN,
    Reason.PREFLIGHT_REFUSED: Reaction.DISARM,
    Reason.PREFLIGHT_FAILED: Reaction.DISARM,
}


# A vehicle's sticky fault -> the reason the watch reports (subclasses before their base class).
FAULT_REASONS: tuple[tuple[type[VehicleError], Reason], ...] = (
    (VehicleWatchdogExpired, Reason.WATCHDOG),
    (VehicleFailsafe, Reason.PX4_FAILSAFE),
    (VehicleModeTakeover, Reason.MODE_TAKEOVER),
    (VehicleLinkLost, Reason.LINK_LOST),
)


def reaction_for(reason: Reason, in_air: bool) -> Reaction:
    return REACTIONS[reason] if in_air else Reaction.DISARM


def fault_reason(fault: VehicleError) -> Reason | None:
    """The reason a vehicle's sticky fault stands for (None: not one the watch reacts to)."""
    return next((r for kind, r in FAULT_REASONS if isinstance(fault, kind)), None)


class GeofenceViolation(RuntimeError):
    """A position outside the search area plus margin, or above the altitude limit."""


class Geofence:
    """A convex inclusion polygon in local metres: the area plus `margin_m`, widened by
    `include(home)` to hold home and the transit corridor (PX4 discards a fence without home)."""

    def __init__(self, grid: GeoGrid, margin_m: float, max_altitude_m: float) -> None:
        self.grid, self.margin_m, self.max_altitude_m = grid, margin_m, max_altitude_m
        self._points = [self._square(grid.latlon_to_local(lat, lon)) for lat, lon in grid.bounds.polygon()]
        self.includes_home = False
        self._hull = self._make_hull()

    def _square(self, en: tuple[float, float]) -> np.ndarray:
        m = self.margin_m
        return np.array([(en[0] + de, en[1] + dn) for de in (-m, m) for dn in (-m, m)], dtype=np.float64)

    def _make_hull(self) -> np.ndarray:
        # convexHull on float32 rounds to ~mm here (areas of km): far below the fence's margin
        pts = np.concatenate(self._points).astype(np.float32)
        return cv2.convexHull(pts, clockwise=True).reshape(-1, 2)

    def include(self, lat: float, lon: float) -> None:
        """Widen the fence to contain (lat, lon) plus the margin (home, and with it the corridor)."""
        self._points.append(self._square(self.grid.latlon_to_local(lat, lon)))
        self._hull = self._make_hull()
        self.includes_home = True

    def clearance_m(self, lat: float, lon: float) -> float:
        """Signed distance from (lat, lon) to the fence's edge: > 0 inside."""
        e, n = self.grid.latlon_to_local(lat, lon)
        return float(cv2.pointPolygonTest(self._hull.reshape(-1, 1, 2), (float(e), float(n)), True))

    def violation(self, p: GeoPoint) -> str | None:
        """Why `p` is outside the fence, or None."""
        if p.rel_alt_m > self.max_altitude_m:
            return f"altitude {p.rel_alt_m:.1f} m above the limit {self.max_altitude_m:.1f} m"
        e, n = self.grid.latlon_to_local(p.lat, p.lon)
        inside = cv2.pointPolygonTest(self._hull.reshape(-1, 1, 2), (float(e), float(n)), False) >= 0
        if not inside:
            where = "the search area and home" if self.includes_home else "the search area"
            return f"({p.lat:.6f}, {p.lon:.6f}) outside {where} plus {self.margin_m:g} m"
        return None

    def check(self, p: GeoPoint) -> None:
        why = self.violation(p)
        if why is not None:
            raise GeofenceViolation(why)

    def polygon(self) -> list[tuple[float, float]]:
        """The fence as (lat, lon) vertices, for uploading to the flight controller."""
        return [self.grid.local_to_latlon(float(e), float(n)) for e, n in self._hull]


@dataclass
class FlightStats:
    flight_time_s: float = 0.0
    distance_m: float = 0.0
    min_battery_pct: float | None = None
    track: list[tuple[float, float, float, float]] = field(default_factory=list)  # t, lat, lon, alt


class TelemetryWatch:
    """Samples telemetry every WATCH_PERIOD_S clock seconds; sets `tripped` with a reason."""

    def __init__(
        self,
        vehicle: Vehicle,
        clock: Clock,
        cfg: SafetyConfig,
        fence: Geofence,
        stats: FlightStats | None = None,
        log: Callable[..., Any] | None = None,
    ) -> None:
        self.vehicle, self.clock, self.cfg, self.fence = vehicle, clock, cfg, fence
        self.stats = stats or FlightStats()
        self.log = log or (lambda *a, **k: None)
        self.tripped = asyncio.Event()
        self.reason: Reason | None = None
        self.detail = ""
        self.armed_checks = False  # battery / fence checks only once the mission is flying
        self._last: tuple[float, float, float, float] | None = None
        self.track_sink: TrackSink | None = None  # append the track to a file as it grows

    def trip(self, reason: Reason, detail: str) -> None:
        if self.reason is None:
            self.reason, self.detail = reason, detail
            self.log("safety", reason=reason, detail=detail)
            self.tripped.set()

    def sample(self) -> None:
        now = self.clock.now()  # read first: live telemetry is then never older than 0 s, even if
        tel = self.vehicle.telemetry()  # this thread waited for the GIL in between (big speed-ups)
        fault = self.vehicle.fault  # sticky vehicle-side verdicts come first: they stop all commanding
        if fault is not None:
            reason = fault_reason(fault)
            if reason is not None:
                self.trip(reason, str(fault))
                return
        if not tel.connected:
            self.trip(Reason.LINK_LOST, "vehicle reports no connection")
            return
        # Staleness only counts in flight: before take-off some vehicles (MAVSDK) have no stamp yet.
        if self.armed_checks and now - tel.stamp > self.cfg.link_timeout_s:
            self.trip(Reason.LINK_LOST, f"no telemetry for {now - tel.stamp:.1f} s")
            return
        pos = tel.position
        if pos is not None:
            point = (now, pos.lat, pos.lon, pos.rel_alt_m)
            if self._last is not None and tel.in_air:
                self.stats.flight_time_s += now - self._last[0]
                self.stats.distance_m += self.fence.grid.distance_m(self._last[1:3], point[1:3])
            if not self.stats.track or now - self.stats.track[-1][0] >= 2.0:
                self.stats.track.append(point)
                if self.track_sink is not None:
                    self.track_sink(point)
            self._last = point
        if tel.battery_pct is not None:
            b = self.stats.min_battery_pct
            self.stats.min_battery_pct = tel.battery_pct if b is None else min(b, tel.battery_pct)
        if not self.armed_checks:
            return
        if tel.battery_pct is not None and tel.battery_pct < self.cfg.battery_reserve_pct:
            self.trip(
                Reason.LOW_BATTERY,
                f"battery {tel.battery_pct:.1f} % below reserve {self.cfg.battery_reserve_pct:g} %",
            )
        elif pos is not None and tel.in_air and (why := self.fence.violation(pos)) is not None:
            self.trip(Reason.GEOFENCE_BREACH, why)

    async def run(self) -> None:
        tick = Ticker(WATCH_PERIOD_S, self.clock)
        while True:
            self.sample()
            await tick.wait()
