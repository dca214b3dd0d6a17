"""SimVehicle: an in-process multirotor with simple kinematics, driven by a Clock.

The state is advanced lazily to `clock.now()` whenever it is read or commanded, so it is exact
for any speed-up (a SimClock may run far faster than real time) and needs no physics task.
Motion is piecewise constant-velocity: horizontal at the commanded speed, vertical at the climb
rate; battery drains linearly with time in the air. Fault injection (link loss, position drift,
battery level) lets tests exercise the runtime's safety reactions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from pyproj import Transformer

from onboard.clock import Clock
from onboard.vehicle.base import GeoPoint, Telemetry, Vehicle, VehicleError, VehicleLinkLost

POLL_S = 0.25  # clock seconds between checks while waiting for takeoff


@dataclass(frozen=True)
class SimVehicleParams:
    climb_rate_m_s: float = 3.0
    rtl_speed_m_s: float = 12.0
    endurance_min: float = 60.0  # full battery to empty while flying
    ground_drain_pct_per_min: float = 0.05  # armed on the ground


class SimVehicle(Vehicle):
    """In-process vehicle; `home` is where it starts, on the ground and disarmed."""

    def __init__(self, clock: Clock, home: GeoPoint, params: SimVehicleParams | None = None) -> None:
        self.clock = clock
        self.params = params or SimVehicleParams()
        self.home = GeoPoint(home.lat, home.lon, 0.0)
        aeqd = f"+proj=aeqd +lat_0={home.lat} +lon_0={home.lon} +datum=WGS84 +units=m +no_defs"
        self._to_local = Transformer.from_crs("EPSG:4326", aeqd, always_xy=True)
        self._to_geo = Transformer.from_crs(aeqd, "EPSG:4326", always_xy=True)
        self._connected = False
        self._armed = False
        self._mode = "HOLD"
        self._e = self._n = self._alt = 0.0
        self._target: tuple[float, float, float] | None = None  # east, north, alt
        self._speed = 0.0
        self._battery = 100.0
        self._t = clock.now()
        self._link_down_until = -math.inf
        self._frozen: Telemetry | None = None
        self.commands: list[tuple[float, str]] = []  # (clock time, command) accepted, for tests/logs

    # fault injection ------------------------------------------------------------------------
    def fail_link(self, duration_s: float) -> None:
        """No telemetry updates and every command raises VehicleLinkLost for `duration_s`."""
        self._frozen = self.telemetry()
        self._link_down_until = self.clock.now() + duration_s

    def drift(self, east_m: float, north_m: float) -> None:
        """Displace the vehicle (wind gust, bad estimate) without a command."""
        self._advance()
        self._e += east_m
        self._n += north_m

    def set_battery(self, pct: float) -> None:
        self._advance()
        self._battery = float(pct)

    # Vehicle API -----------------------------------------------------------------------------
    async def connect(self) -> None:
        self._connected = True
        self._t = self.clock.now()

    async def disconnect(self) -> None:
        self._connected = False

    async def wait_ready(self, timeout_s: float) -> None:
        self._check_link("wait_ready")
        if not self._connected:
            raise VehicleError("sim vehicle: not connected")
        if self._battery <= 0:
            raise VehicleError("sim vehicle: battery empty")

    async def arm(self) -> None:
        self._command("arm")
        if self._battery <= 0:
            raise VehicleError("sim vehicle: arming refused, battery empty")
        self._armed = True

    async def disarm(self) -> None:
        self._command("disarm")
        if self._alt > 0.1:
            raise VehicleError("sim vehicle: disarm refused, in the air")
        self._armed = False

    async def takeoff(self, altitude_m: float) -> None:
        self._command(f"takeoff {altitude_m:.1f}")
        if not self._armed:
            raise VehicleError("sim vehicle: takeoff refused, not armed")
        self._mode = "TAKEOFF"
        self._target = (self._e, self._n, float(altitude_m))
        self._speed = 0.0
        t_end = self.clock.now() + abs(altitude_m - self._alt) / self.params.climb_rate_m_s + 10.0
        while self._alt < altitude_m - 0.05:
            if self.clock.now() > t_end:
                raise VehicleError("sim vehicle: takeoff did not reach altitude in time")
            await self.clock.sleep(POLL_S)
            self._advance()
        self._mode = "HOLD"

    async def goto(self, target: GeoPoint, speed_m_s: float) -> None:
        self._command(f"goto {target.lat:.7f} {target.lon:.7f} {target.rel_alt_m:.1f}")
        if not (self._armed and self._alt > 0.5):
            raise VehicleError("sim vehicle: goto refused, not flying")
        e, n = self._local(target.lat, target.lon)
        self._mode = "HOLD"  # PX4 flies DO_REPOSITION in hold (loiter) mode
        self._target = (e, n, float(target.rel_alt_m))
        self._speed = float(speed_m_s)

    async def hold(self) -> None:
        self._command("hold")
        self._mode = "HOLD"
        self._target = None

    async def return_to_launch(self) -> None:
        self._command("return_to_launch")
        if self._armed:
            self._mode = "RETURN_TO_LAUNCH"

    async def land(self) -> None:
        self._command("land")
        if self._armed:
            self._mode = "LAND"

    def telemetry(self) -> Telemetry:
        now = self.clock.now()
        if now < self._link_down_until and self._frozen is not None:
            return replace(self._frozen, connected=False)
        self._advance()
        lat, lon = self._geo(self._e, self._n)
        return Telemetry(
            position=GeoPoint(lat, lon, self._alt),
            home=GeoPoint(self.home.lat, self.home.lon, 0.0),
            battery_pct=max(0.0, self._battery),
            flight_mode=self._mode,
            armed=self._armed,
            in_air=self._alt > 0.1,
            connected=self._connected,
            health_ok=True,
            attitude_rpy_deg=(0.0, 0.0, 0.0),
            stamp=now,
        )

    # internals -------------------------------------------------------------------------------
    def _check_link(self, what: str) -> None:
        if self.clock.now() < self._link_down_until:
            raise VehicleLinkLost(f"sim vehicle: link lost, {what} not delivered")

    def _command(self, what: str) -> None:
        self._check_link(what)
        if not self._connected:
            raise VehicleError(f"sim vehicle: not connected, {what} refused")
        self._advance()
        self.commands.append((self.clock.now(), what.split()[0]))

    def _local(self, lat: float, lon: float) -> tuple[float, float]:
        x, y = self._to_local.transform(lon, lat)
        return float(x), float(y)

    def _geo(self, e: float, n: float) -> tuple[float, float]:
        lon, lat = self._to_geo.transform(e, n)
        return float(lat), float(lon)

    def _advance(self) -> None:
        """Integrate the state from the last update to clock.now()."""
        now = self.clock.now()
        dt, self._t = max(0.0, now - self._t), now
        p = self.params
        if self._armed:
            in_air = self._alt > 0.1
            self._battery -= dt * (
                100.0 / (p.endurance_min * 60.0) if in_air else p.ground_drain_pct_per_min / 60.0
            )
        while dt > 1e-9:
            if self._mode == "RETURN_TO_LAUNCH":
                if math.hypot(self._e, self._n) > 0.01:
                    dt = self._move_towards(0.0, 0.0, self._alt, p.rtl_speed_m_s, dt)
                    continue
                self._mode = "LAND"
            if self._mode == "LAND":
                dt = self._move_towards(self._e, self._n, 0.0, 0.0, dt)
                if self._alt <= 1e-6:
                    self._alt, self._armed, self._mode = 0.0, False, "HOLD"
                    self._target = None
                return
            if self._target is None:
                return
            dt = self._move_towards(*self._target, self._speed, dt)
            if dt > 0:  # reached the target
                return

    def _move_towards(self, e: float, n: float, alt: float, speed: float, dt: float) -> float:
        """Move for up to dt seconds; returns the time left over after reaching the point."""
        de, dn, da = e - self._e, n - self._n, alt - self._alt
        dh = math.hypot(de, dn)
        t_h = dh / speed if dh > 1e-9 and speed > 0 else 0.0
        t_v = abs(da) / self.params.climb_rate_m_s
        t_need = max(t_h, t_v)
        if t_need <= dt:
            self._e, self._n, self._alt = (e, n, alt) if t_h or dh <= 1e-9 else (self._e, self._n, alt)
            return dt - t_need
        if t_h > 0:
            frac = min(1.0, dt / t_h)
            self._e += de * frac
            self._n += dn * frac
        self._alt += math.copysign(min(abs(da), self.params.climb_rate_m_s * dt), da)
        return 0.0
