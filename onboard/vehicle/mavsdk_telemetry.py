"""Latest-value telemetry from MAVSDK's streams, for MavsdkVehicle.

MAVSDK 4.x pushes every stream value from its own thread into an UNBOUNDED asyncio queue and PX4
sends position at ~50 Hz, so each stream is consumed in its own task that keeps only the latest
value. Readers (the mission loop, the fault monitor) only ever look at that latest value.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from onboard.clock import Clock
from onboard.vehicle.base import GeoPoint, Telemetry

log = logging.getLogger(__name__)
STATUS_TEXTS_KEPT = 20


class TelemetryStreams:
    """Telemetry state fed by one task per MAVSDK stream. `on_change(kind)` runs after a mode,
    armed or connection update (kind: "flight_mode", "armed", "connection")."""

    def __init__(
        self, clock: Clock, on_change: Callable[[str], None], wall: Callable[[], float] = time.monotonic
    ) -> None:
        self.clock = clock
        self.wall = wall  # MAVLink's own time base (link timeouts, freshness): injectable for tests
        self.on_change = on_change
        self.telem = Telemetry()
        self.health = None  # the last mavsdk Health, for readiness reasons
        self.abs_alt_m = math.nan  # AMSL of the vehicle and of home (goto_location wants AMSL)
        self.home_abs_alt_m = math.nan
        self.ned: tuple[float, float, float] | None = None
        self.ground_speed_m_s: float | None = None
        self.last_position_wall = self.wall()
        self.last_failsafe_text_wall = -math.inf
        self.status_text_count = 0  # STATUSTEXTs received so far (the list keeps the last few)

    def start(self, telemetry: Any, system: Any) -> list[asyncio.Task[None]]:
        t = telemetry
        streams = {
            "position": (t.subscribe_position(), self._on_position),
            "home": (t.subscribe_home(), self._on_home),
            "battery": (t.subscribe_battery(), self._on_battery),
            "flight_mode": (t.subscribe_flight_mode(), self._on_flight_mode),
            "armed": (t.subscribe_armed(), self._on_armed),
            "in_air": (t.subscribe_in_air(), self._on_in_air),
            "health": (t.subscribe_health(), self._on_health),
            "health_all_ok": (t.subscribe_health_all_ok(), self._on_health_all_ok),
            "attitude": (t.subscribe_attitude_euler(), self._on_attitude),
            "status_text": (t.subscribe_status_text(), self._on_status_text),
            "position_ned": (t.subscribe_position_velocity_ned(), self._on_ned),
            "connection": (system.is_connected_state(), self._on_connected),
        }
        self.last_position_wall = self.wall()
        loop = asyncio.get_running_loop()
        return [
            loop.create_task(self._consume(name, stream, handler), name=f"mavsdk-{name}")
            for name, (stream, handler) in streams.items()
        ]

    async def _consume(self, name: str, stream: Any, handler: Callable[[Any], None]) -> None:
        try:
            async for value in stream:
                try:
                    handler(value)
                except Exception:
                    log.exception("telemetry %s: bad value %r", name, value)
        finally:
            await stream.aclose()

    # ----- readers -----
    def position_silent_s(self) -> float:
        """Wall seconds since the last position message."""
        return self.wall() - self.last_position_wall

    def snapshot(self, link_timeout_s: float) -> Telemetry:
        snap = replace(
            self.telem, status_texts=list(self.telem.status_texts), ground_speed_m_s=self.ground_speed_m_s
        )
        if snap.armed and self.position_silent_s() > link_timeout_s:
            snap.connected = False  # heartbeats may still come, but the vehicle tells us nothing
        return snap

    def failsafe_text_age_s(self) -> float:
        """Wall seconds since PX4 last said "Failsafe activated..." (inf: never)."""
        return self.wall() - self.last_failsafe_text_wall

    def texts_since(self, count: int) -> list[str]:
        """The STATUSTEXTs received after the first `count` (those still kept)."""
        new = self.status_text_count - count
        return self.telem.status_texts[-new:] if new > 0 else []

    def last_text(self) -> str:
        texts = self.telem.status_texts
        return f" (vehicle says: {texts[-1]})" if texts else ""

    def missing(self) -> list[str]:
        """Why the vehicle is not ready to fly (empty: ready)."""
        if not self.telem.connected:
            return ["no heartbeat from the vehicle"]
        h = self.health
        if h is None:
            return ["no health report (SYS_STATUS) yet"]
        checks = [
            (h.is_gyrometer_calibration_ok, "gyro not calibrated"),
            (h.is_accelerometer_calibration_ok, "accelerometer not calibrated"),
            (h.is_magnetometer_calibration_ok, "magnetometer not calibrated"),
            (h.is_local_position_ok, "no local position estimate"),
            (h.is_global_position_ok, "no global position (GPS unhealthy)"),
            (h.is_home_position_ok, "home position not set"),
            (h.is_armable, "not armable (pre-arm checks failing)"),
        ]
        return [why for ok, why in checks if not ok]

    # ----- stream handlers -----
    def _on_position(self, p: Any) -> None:
        self.telem.position = GeoPoint(p.latitude_deg, p.longitude_deg, p.relative_altitude_m)
        self.abs_alt_m = p.absolute_altitude_m
        self.last_position_wall = self.wall()
        self.telem.stamp = self.clock.now()

    def _on_home(self, h: Any) -> None:
        self.telem.home = GeoPoint(h.latitude_deg, h.longitude_deg, 0.0)
        self.home_abs_alt_m = h.absolute_altitude_m

    def _on_battery(self, b: Any) -> None:
        pct = b.remaining_percent
        self.telem.battery_pct = float(pct) if math.isfinite(pct) else None

    def _on_flight_mode(self, mode: Any) -> None:
        self.telem.flight_mode = mode.name
        self.on_change("flight_mode")

    def _on_armed(self, armed: bool) -> None:
        self.telem.armed = bool(armed)
        self.on_change("armed")

    def _on_in_air(self, in_air: bool) -> None:
        self.telem.in_air = bool(in_air)

    def _on_health(self, h: Any) -> None:
        self.health = h

    def _on_health_all_ok(self, ok: bool) -> None:
        self.telem.health_ok = bool(ok)

    def _on_attitude(self, e: Any) -> None:
        self.telem.attitude_rpy_deg = (e.roll_deg, e.pitch_deg, e.yaw_deg)

    def _on_status_text(self, s: Any) -> None:
        texts = self.telem.status_texts
        texts.append(f"{s.type.name}: {s.text}")
        self.status_text_count += 1
        if "failsafe activated" in s.text.lower():  # PX4's words for every failsafe it acts on
            self.last_failsafe_text_wall = self.wall()
        del texts[:-STATUS_TEXTS_KEPT]

    def _on_ned(self, pv: Any) -> None:
        self.ned = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
        self.ground_speed_m_s = math.hypot(pv.velocity.north_m_s, pv.velocity.east_m_s)

    def _on_connected(self, connected: bool) -> None:
        self.telem.connected = bool(connected)
        self.on_change("connection")
