"""SimVehicle: the in-process vehicle, flying sitl-lite's PX4 model on the mission clock.

The same point-mass model with PX4's mode logic as the MAVLink test vehicle (sitl_lite/model.py):
accelerating and decelerating legs, take-off climb, RTL and landing, battery drain and the
battery failsafe. So a mission flown in-process and the same mission flown over MAVLink against
sitl-lite take the same time and battery. The state is advanced lazily to `clock.now()` whenever
it is read or commanded, so it is exact for any speed-up and needs no physics task. Fault
injection (link loss, position drift, battery level) lets tests exercise the safety reactions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import common as mav

from onboard.clock import Clock
from onboard.periods import SIM_VEHICLE_POLL_S as POLL_S
from onboard.vehicle import px4_modes
from onboard.vehicle.base import GeoPoint, Telemetry, Vehicle, VehicleError, VehicleLinkLost
from onboard.vehicle.sitl_lite.model import ACCEPTED, VehicleModel

HOME_AMSL_M = 0.0


@dataclass(frozen=True)
class SimVehicleParams:
    climb_rate_m_s: float = 2.0  # take-off climb (PX4 MPC_TKO_SPEED; recorded SIH ~2 m/s)
    endurance_min: float = 25.0  # full battery to empty while armed


class SimVehicle(Vehicle):
    """In-process vehicle; `home` is where it starts, on the ground and disarmed."""

    def __init__(self, clock: Clock, home: GeoPoint, params: SimVehicleParams | None = None) -> None:
        self.clock = clock
        self.params = params or SimVehicleParams()
        self.home = GeoPoint(home.lat, home.lon, 0.0)
        self.model = VehicleModel(home.lat, home.lon, HOME_AMSL_M)
        p = self.params
        self.model.params["MPC_TKO_SPEED"] = p.climb_rate_m_s
        self.model.faults.battery_drain_pct_per_s = 100.0 / (p.endurance_min * 60.0)
        self._connected = False
        self._t = clock.now()
        self._link_down_until = -math.inf
        self._frozen: Telemetry | None = None
        self._texts: list[str] = []
        self.commands: list[tuple[float, str]] = []  # (clock time, command) accepted, for tests/logs

    # fault injection ------------------------------------------------------------------------
    def fail_link(self, duration_s: float) -> None:
        """No telemetry updates and every command raises VehicleLinkLost for `duration_s`."""
        self._frozen = self.telemetry()
        self._link_down_until = self.clock.now() + duration_s

    def drift(self, east_m: float, north_m: float) -> None:
        """Displace the vehicle (wind gust, bad estimate) without a command."""
        self._advance()
        self.model.pos[:2] += (north_m, east_m)

    def set_battery(self, pct: float) -> None:
        self._advance()
        self.model.battery_pct = float(pct)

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
        if self.model.battery_pct <= 0:
            raise VehicleError("sim vehicle: battery empty")

    async def arm(self) -> None:
        self._command("arm")
        if self.model.battery_pct <= 0:
            raise VehicleError("sim vehicle: arming refused, battery empty")
        self._send(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)

    async def disarm(self) -> None:
        self._command("disarm")
        if self.model.in_air:
            raise VehicleError("sim vehicle: disarm refused, in the air")
        self._send(mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)

    async def takeoff(self, altitude_m: float) -> None:
        self._command(f"takeoff {altitude_m:.1f}")
        if not self.model.armed:
            raise VehicleError("sim vehicle: takeoff refused, not armed")
        self.model.params["MIS_TAKEOFF_ALT"] = float(altitude_m)
        self._send(mav.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7)
        t_end = self.clock.now() + altitude_m / self.params.climb_rate_m_s + 10.0
        while self.model.mode == "TAKEOFF" or not self.model.in_air:
            if self.clock.now() > t_end:
                raise VehicleError("sim vehicle: takeoff did not reach altitude in time")
            await self.clock.sleep(POLL_S)
            self._advance()

    async def goto(self, target: GeoPoint, speed_m_s: float) -> None:
        self._command(f"goto {target.lat:.7f} {target.lon:.7f} {target.rel_alt_m:.1f}")
        if not (self.model.armed and self.model.in_air):
            raise VehicleError("sim vehicle: goto refused, not flying")
        self._reposition(target.lat, target.lon, target.rel_alt_m)
        self.model.speed_override = float(speed_m_s)  # PX4: DO_CHANGE_SPEED after the reposition

    async def hold(self) -> None:
        self._command("hold")
        main, sub = px4_modes.MODES["HOLD"]
        self._send(mav.MAV_CMD_DO_SET_MODE, 1.0, main, sub)
        if self.model.in_air:  # a reposition flies in HOLD: pin the current position, as PX4 needs
            lat, lon, _ = self.model.ned_to_global(self.model.pos)
            self._reposition(lat, lon, self.model.rel_alt_m)

    async def return_to_launch(self) -> None:
        self._command("return_to_launch")
        main, sub = px4_modes.MODES["RETURN_TO_LAUNCH"]
        self._send(mav.MAV_CMD_DO_SET_MODE, 1.0, main, sub)

    async def land(self) -> None:
        self._command("land")
        self._send(mav.MAV_CMD_NAV_LAND)

    def telemetry(self) -> Telemetry:
        now = self.clock.now()
        if now < self._link_down_until and self._frozen is not None:
            return replace(self._frozen, connected=False)
        self._advance()
        m = self.model
        lat, lon, _ = m.ned_to_global(m.pos)
        hlat, hlon, _ = m.ned_to_global(m.home_ned)
        return Telemetry(
            position=GeoPoint(lat, lon, m.rel_alt_m),
            home=GeoPoint(hlat, hlon, 0.0),
            battery_pct=max(0.0, m.battery_pct),
            flight_mode=m.mode,
            armed=m.armed,
            in_air=m.in_air,
            connected=self._connected,
            health_ok=True,
            attitude_rpy_deg=(0.0, 0.0, m.yaw_deg),
            ground_speed_m_s=m.horizontal_speed_m_s,
            stamp=now,
            status_texts=list(self._texts),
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

    def _send(self, command: int, *params: float) -> None:
        p = [*params, *[0.0] * (7 - len(params))]
        if self.model.handle_command(command, p, self.clock.now()) != ACCEPTED:
            raise VehicleError(f"sim vehicle: command {command} refused{self._last_text()}")
        self._collect_texts()

    def _reposition(self, lat: float, lon: float, rel_alt_m: float) -> None:
        amsl = HOME_AMSL_M - float(self.model.home_ned[2]) + rel_alt_m
        p = [-1.0, float(mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE), 0.0, math.nan]
        x, y = round(lat * 1e7), round(lon * 1e7)
        if self.model.reposition(p, mav.MAV_FRAME_GLOBAL_INT, x, y, amsl) != ACCEPTED:
            raise VehicleError("sim vehicle: reposition refused")

    def _last_text(self) -> str:
        return f" ({self._texts[-1]})" if self._texts else ""

    def _collect_texts(self) -> None:
        self._texts += [text for _, text in self.model.texts]
        self.model.texts.clear()
        del self._texts[:-20]

    def _advance(self) -> None:
        """Integrate the model from the last update to clock.now()."""
        now = self.clock.now()
        dt, self._t = max(0.0, now - self._t), now
        if dt > 0:
            self.model.step(dt)
            self.model.check_failsafes(now)  # no GCS link and no offboard in-process: battery only
        self._collect_texts()
