"""PX4 through the native mavsdk 4.x asyncio API (no mavsdk_server, no gRPC).

    async with MavsdkVehicle(MavsdkVehicleConfig(url="udpin://127.0.0.1:14540")) as v:
        await v.wait_ready(timeout_s=60)
        await v.arm()
        await v.takeoff(20.0)
        await v.goto(GeoPoint(lat, lon, 20.0), speed_m_s=5.0)
        ...
        await v.return_to_launch()

Design (see deploy/README.md for the reasoning):
- every telemetry stream is consumed in its own task keeping only the latest value (MAVSDK
  pushes into unbounded queues; PX4 sends position at ~50 Hz);
- every MAVSDK call has a timeout, and the loop's default executor is sized so that slow or
  failing commands (each holds a thread ~2 s) cannot starve telemetry getters;
- cell-to-cell flight uses goto_location (PX4 DO_REPOSITION in HOLD) by default, offboard position
  setpoints optionally (`goto_method="offboard"`);
- a stall watchdog (own thread, wall time) holds or returns to launch when the application stops
  feeding it; faults are sticky: once PX4 leaves the commanded mode (failsafe, pilot) or the link
  is lost in flight, every further command raises instead of fighting the pilot or PX4.
`action.arm_force()` is never called: in 4.1.0 it sends a force-DISARM.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
import weakref
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError, MavsdkError
from mavsdk.asyncio.plugins.action import Action, ActionAsync
from mavsdk.asyncio.plugins.geofence import FenceType, GeofenceAsync, GeofenceData, Point, Polygon
from mavsdk.asyncio.plugins.offboard import Offboard, OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from pyproj import Geod

from onboard.clock import Clock, RealClock
from onboard.errors import UserError
from onboard.vehicle.base import (
    GeoPoint,
    Telemetry,
    Vehicle,
    VehicleError,
    VehicleLinkLost,
    VehicleModeTakeover,
)
from onboard.vehicle.mavsdk_watchdog import WATCHDOG_ACTIONS, StallWatchdog

log = logging.getLogger(__name__)
GEOD = Geod(ellps="WGS84")
GOTO_METHODS = ("goto_location", "offboard")
POLL_S = 0.05
STATUS_TEXTS_KEPT = 20
_EXECUTORS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


class VehicleWatchdogExpired(VehicleError):
    """The application stopped feeding the watchdog; the vehicle was told to hold / return."""


@dataclass
class MavsdkVehicleConfig:
    url: str = "udpin://127.0.0.1:14540"
    goto_method: str = "goto_location"  # or "offboard"
    connect_timeout_s: float = 10.0  # first autopilot heartbeat
    action_timeout_s: float = 10.0  # every single MAVSDK call
    takeoff_timeout_s: float = 90.0  # from takeoff command to altitude reached
    altitude_tolerance_m: float = 0.5
    watchdog_timeout_s: float | None = 5.0  # None: no watchdog
    watchdog_action: str = "hold"  # or "rtl"
    link_timeout_s: float = 3.0  # no position for this long in flight -> link lost
    # Time PX4 gets to show a commanded mode. Longer than MAVSDK's 3 s heartbeat timeout, so that a
    # link that dies right after a command reads as link loss and not as a takeover on a stale mode.
    mode_grace_s: float = 3.5
    offboard_rate_hz: float = 10.0  # how often the offboard carrot moves
    executor_threads: int = 16
    route_mavsdk_log: bool = True  # MAVSDK's own log -> Python logging ("mavsdk"), not stdout

    def __post_init__(self) -> None:
        if "://" not in self.url:
            raise UserError(f"vehicle URL {self.url!r} needs a scheme, e.g. udpin://127.0.0.1:14540")
        if self.goto_method not in GOTO_METHODS:
            raise UserError(f"goto_method must be one of {GOTO_METHODS}, got {self.goto_method!r}")
        if self.watchdog_action not in WATCHDOG_ACTIONS:
            raise UserError(
                f"watchdog_action must be one of {WATCHDOG_ACTIONS}, got {self.watchdog_action!r}"
            )
        for name in ("connect_timeout_s", "action_timeout_s", "takeoff_timeout_s", "link_timeout_s"):
            if not getattr(self, name) > 0:
                raise UserError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.watchdog_timeout_s is not None and not self.watchdog_timeout_s > 0:
            raise UserError(f"watchdog_timeout_s must be > 0 or None, got {self.watchdog_timeout_s}")


def _size_default_executor(threads: int) -> None:
    loop = asyncio.get_running_loop()
    if loop not in _EXECUTORS:  # once per loop: replacing it again would leak the old pool
        _EXECUTORS[loop] = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="mavsdk")
        loop.set_default_executor(_EXECUTORS[loop])


def _route_mavsdk_log() -> None:
    from mavsdk.logging import LogLevel, log_subscribe

    levels = {LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.INFO, LogLevel.WARN: logging.WARNING}
    mlog = logging.getLogger("mavsdk")
    log_subscribe(lambda level, msg, _f, _l: mlog.log(levels.get(level, logging.ERROR), "%s", msg) or True)


class MavsdkVehicle(Vehicle):
    def __init__(self, config: MavsdkVehicleConfig | None = None, clock: Clock | None = None) -> None:
        self.config = config or MavsdkVehicleConfig()
        self._clock = clock or RealClock()
        self._telem = Telemetry()
        self._mavsdk: Mavsdk | None = None
        self._system = None
        self._plugins: list = []
        self._tasks: list[asyncio.Task] = []
        self._carrot: asyncio.Task | None = None
        self._health = None
        self._abs_alt_m = math.nan
        self._home_abs_alt_m = math.nan
        self._ned: tuple[float, float, float] | None = None
        self._last_position_wall = 0.0
        self._fault: VehicleError | None = None
        self._expected: frozenset[str] | None = None
        self._expected_since = 0.0
        self._expected_seen = False
        self._offboard_on = False
        self._reposition_active = False
        self._mission_alt_m: float | None = None
        self._speed_m_s: float | None = None
        self._watchdog: StallWatchdog | None = None

    # ----- lifecycle -----
    async def connect(self) -> None:
        cfg = self.config
        if self._mavsdk is not None:
            raise VehicleError(f"already connected to {cfg.url} (connect() / `async with` used twice)")
        _size_default_executor(cfg.executor_threads)
        if cfg.route_mavsdk_log:
            _route_mavsdk_log()
        self._mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
        try:
            await asyncio.wait_for(self._mavsdk.add_any_connection(cfg.url), cfg.action_timeout_s)
            self._system = await self._mavsdk.first_autopilot(timeout_s=cfg.connect_timeout_s)
        except MavsdkConnectionError as exc:
            await self.disconnect()
            raise UserError(f"cannot open vehicle connection {cfg.url!r}: {exc}") from exc
        except BaseException:
            await self.disconnect()
            raise
        if self._system is None:
            await self.disconnect()
            raise VehicleLinkLost(
                f"no PX4 autopilot heartbeat on {cfg.url} within {cfg.connect_timeout_s:g} s"
            )
        self._action, self._telemetry = ActionAsync(self._system), TelemetryAsync(self._system)
        self._offboard, self._geofence = OffboardAsync(self._system), GeofenceAsync(self._system)
        # Synchronous plugins for the watchdog thread (the event loop may be the thing that stalled).
        self._wd_action, self._wd_offboard = Action(self._system._system), Offboard(self._system._system)
        self._plugins = [self._action, self._telemetry, self._offboard, self._geofence]
        self._plugins += [self._wd_action, self._wd_offboard]
        self._telem.connected = True
        self._last_position_wall = time.monotonic()
        self._start_streams()
        if cfg.watchdog_timeout_s is not None:
            self._watchdog = StallWatchdog(cfg.watchdog_timeout_s, self._watchdog_expired)
            self._watchdog.start()
        log.info("connected to autopilot on %s", cfg.url)

    async def disconnect(self) -> None:
        if self._watchdog is not None:
            self._watchdog.stop()
            self._watchdog = None
        tasks = [t for t in [*self._tasks, self._carrot] if t is not None]
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        self._tasks, self._carrot = [], None
        for plugin in self._plugins:
            plugin.destroy()
        self._plugins = []
        self._system = None
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None
        self._telem.connected = False

    # ----- telemetry -----
    def _start_streams(self) -> None:
        t = self._telemetry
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
            "connection": (self._system.is_connected_state(), self._on_connected),
        }
        loop = asyncio.get_running_loop()
        for name, (stream, handler) in streams.items():
            self._tasks.append(loop.create_task(self._consume(name, stream, handler), name=f"mavsdk-{name}"))
        self._tasks.append(loop.create_task(self._monitor(), name="mavsdk-monitor"))

    async def _consume(self, name: str, stream, handler) -> None:
        try:
            async for value in stream:
                try:
                    handler(value)
                except Exception:
                    log.exception("telemetry %s: bad value %r", name, value)
        finally:
            await stream.aclose()

    def _stamp(self) -> None:
        self._telem.stamp = self._clock.now()

    def _on_position(self, p) -> None:
        self._telem.position = GeoPoint(p.latitude_deg, p.longitude_deg, p.relative_altitude_m)
        self._abs_alt_m = p.absolute_altitude_m
        self._last_position_wall = time.monotonic()
        self._stamp()

    def _on_home(self, h) -> None:
        self._telem.home = GeoPoint(h.latitude_deg, h.longitude_deg, 0.0)
        self._home_abs_alt_m = h.absolute_altitude_m

    def _on_battery(self, b) -> None:
        pct = b.remaining_percent
        self._telem.battery_pct = float(pct) if math.isfinite(pct) else None

    def _on_flight_mode(self, mode) -> None:
        self._telem.flight_mode = mode.name
        self._check_mode()

    def _on_armed(self, armed: bool) -> None:
        self._telem.armed = bool(armed)
        if not armed:
            self._expected = None  # on the ground PX4 may show any mode
            if self._watchdog:
                self._watchdog.disarm()

    def _on_in_air(self, in_air: bool) -> None:
        self._telem.in_air = bool(in_air)

    def _on_health(self, h) -> None:
        self._health = h

    def _on_health_all_ok(self, ok: bool) -> None:
        self._telem.health_ok = bool(ok)

    def _on_attitude(self, e) -> None:
        self._telem.attitude_rpy_deg = (e.roll_deg, e.pitch_deg, e.yaw_deg)

    def _on_status_text(self, s) -> None:
        texts = self._telem.status_texts
        texts.append(f"{s.type.name}: {s.text}")
        del texts[:-STATUS_TEXTS_KEPT]

    def _on_ned(self, pv) -> None:
        self._ned = (pv.position.north_m, pv.position.east_m, pv.position.down_m)

    def _on_connected(self, connected: bool) -> None:
        self._telem.connected = bool(connected)
        self._check_link()

    def telemetry(self) -> Telemetry:
        snap = replace(self._telem, status_texts=list(self._telem.status_texts))
        if snap.armed and time.monotonic() - self._last_position_wall > self.config.link_timeout_s:
            snap.connected = False  # heartbeats may still come, but the vehicle tells us nothing
        return snap

    @property
    def fault(self) -> VehicleError | None:
        """The sticky fault (link lost, mode takeover, watchdog) that stopped commanding, if any."""
        return self._fault

    # ----- fault detection -----
    async def _monitor(self) -> None:
        while True:
            self._check_link()
            self._check_mode()
            await self._clock.sleep(POLL_S)

    def _check_link(self) -> None:
        silent = time.monotonic() - self._last_position_wall
        lost = not self._telem.connected or silent > self.config.link_timeout_s
        if lost and self._telem.armed and self._fault is None:
            why = "no heartbeat" if not self._telem.connected else f"no telemetry for {silent:.1f} s"
            self._set_fault(
                VehicleLinkLost(f"link to the vehicle lost in flight ({why}); stopped commanding")
            )
            if self._offboard_on:  # MAVSDK would keep streaming the last setpoint into the void
                self._offboard_on = False
                asyncio.get_running_loop().create_task(self._quiet(self._offboard.stop()))

    def _check_mode(self) -> None:
        expected, mode = self._expected, self._telem.flight_mode
        if expected is None or self._fault is not None or not self._telem.armed or not self._telem.connected:
            return  # without heartbeats the mode is stale: that is link loss, not a takeover
        if mode in expected:
            self._expected_seen = True
            return
        if self._expected_seen or time.monotonic() - self._expected_since > self.config.mode_grace_s:
            self._set_fault(
                VehicleModeTakeover(
                    f"PX4 switched to {mode} (commanded {'/'.join(sorted(expected))}): "
                    "failsafe or pilot takeover; stopped commanding"
                )
            )

    def _set_fault(self, fault: VehicleError) -> None:
        self._fault = fault
        self._expected = None
        if self._watchdog:
            self._watchdog.disarm()
        if self._carrot is not None:
            self._carrot.cancel()
        log.error("%s", fault)

    def _guard(self, safety_command: bool = False) -> None:
        fault = self._fault
        if fault is None:
            if self._system is None:
                raise VehicleError("vehicle not connected (use `async with vehicle:` or connect())")
            return
        if safety_command and isinstance(fault, VehicleWatchdogExpired):
            return  # the application woke up and wants to hold / return / land: let it
        raise type(fault)(str(fault))

    def _expect(self, modes: set[str]) -> None:
        self._expected = frozenset(modes)
        self._expected_since = time.monotonic()
        self._expected_seen = False

    def _watchdog_expired(self, starved_s: float) -> None:
        """Runs on the watchdog thread: synchronous MAVSDK calls only."""
        action = self.config.watchdog_action
        self._fault = VehicleWatchdogExpired(
            f"application stopped feeding the vehicle watchdog for {starved_s:.1f} s: commanded {action}"
        )
        self._expected = None
        log.error("%s", self._fault)
        if action == "rtl":
            self._wd_action.return_to_launch()
        elif self._offboard_on:
            self._offboard_on = False
            self._wd_offboard.stop()  # stops the setpoint stream and switches to HOLD
        else:
            self._wd_action.hold()

    def feed_watchdog(self) -> None:
        """Tell the watchdog the application is alive (every command also counts)."""
        if self._watchdog is not None:
            self._watchdog.feed()

    # ----- commands -----
    async def _call(self, what: str, make_coro):
        try:
            return await asyncio.wait_for(make_coro(), self.config.action_timeout_s)
        except asyncio.TimeoutError:
            raise VehicleError(f"{what}: no answer within {self.config.action_timeout_s:g} s") from None
        except MavsdkError as exc:
            result = getattr(exc, "result", None)
            reason = result.name if result is not None else str(exc)
            if not self._telem.connected:
                raise VehicleLinkLost(f"{what} failed: link to the vehicle lost ({reason})") from exc
            raise VehicleError(f"{what} refused by the vehicle: {reason}{self._last_text()}") from exc

    async def _quiet(self, coro) -> None:
        try:
            await asyncio.wait_for(coro, self.config.action_timeout_s)
        except (MavsdkError, asyncio.TimeoutError) as exc:
            log.warning("best-effort MAVSDK call failed: %s", exc)

    def _last_text(self) -> str:
        texts = self._telem.status_texts
        return f" (vehicle says: {texts[-1]})" if texts else ""

    def _missing(self) -> list[str]:
        if not self._telem.connected:
            return ["no heartbeat from the vehicle"]
        h = self._health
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

    async def wait_ready(self, timeout_s: float) -> None:
        self._guard()
        deadline = time.monotonic() + timeout_s
        while missing := self._missing():
            if time.monotonic() > deadline:
                raise VehicleError(
                    f"vehicle not ready after {timeout_s:g} s: {', '.join(missing)}{self._last_text()}"
                )
            await self._clock.sleep(POLL_S)

    async def _wait_until(self, cond, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            self._guard()
            if time.monotonic() > deadline:
                raise VehicleError(f"{what} within {timeout_s:g} s{self._last_text()}")
            self.feed_watchdog()  # we are waiting on purpose, not stalled
            await self._clock.sleep(POLL_S)

    async def arm(self) -> None:
        self._guard()
        if not self._telem.armed:
            await self._call("arm", self._action.arm)  # never arm_force(): it force-DISARMS in 4.1.0
            await self._wait_until(lambda: self._telem.armed, self.config.action_timeout_s, "arm: not armed")

    async def disarm(self) -> None:
        self._guard(safety_command=True)
        await self._call("disarm", self._action.disarm)

    async def takeoff(self, altitude_m: float) -> None:
        self._guard()
        if not (math.isfinite(altitude_m) and altitude_m > 0):
            raise VehicleError(f"takeoff altitude must be > 0 m, got {altitude_m}")
        if not self._telem.armed:
            raise VehicleError("takeoff: vehicle is not armed (call arm() first)")
        await self._call("set takeoff altitude", lambda: self._action.set_takeoff_altitude(altitude_m))
        self._mission_alt_m = altitude_m
        self._expect({"TAKEOFF", "HOLD"})
        await self._call("takeoff", self._action.takeoff)
        if self._watchdog:
            self._watchdog.arm()
        target = altitude_m - self.config.altitude_tolerance_m

        def reached() -> bool:
            pos = self._telem.position
            # PX4 ends AUTO.TAKEOFF in HOLD once at altitude; commanding earlier would cut it short
            done = self._telem.flight_mode != "TAKEOFF"
            return pos is not None and self._telem.in_air and pos.rel_alt_m >= target and done

        await self._wait_until(
            reached, self.config.takeoff_timeout_s, f"takeoff: {altitude_m:g} m not reached"
        )

    def _target_alt(self, target: GeoPoint) -> float:
        if target.rel_alt_m > 0:
            return target.rel_alt_m
        if self._mission_alt_m is not None:
            return self._mission_alt_m  # rel_alt_m <= 0 means "stay at the mission altitude"
        raise VehicleError("goto: target altitude must be > 0 m (no takeoff altitude to keep)")

    async def goto(self, target: GeoPoint, speed_m_s: float) -> None:
        self._guard()
        self.feed_watchdog()
        if not self._telem.in_air:
            raise VehicleError("goto: vehicle is not flying (take off first)")
        if not (math.isfinite(target.lat) and math.isfinite(target.lon) and speed_m_s > 0):
            raise VehicleError(f"goto: bad target {target} / speed {speed_m_s}")
        rel_alt = self._target_alt(target)
        if self.config.goto_method == "offboard":
            await self._goto_offboard(target, rel_alt, speed_m_s)
            return
        if not math.isfinite(self._home_abs_alt_m):
            raise VehicleError("goto: no home position from the vehicle yet")
        self._expect({"HOLD"})
        abs_alt = self._home_abs_alt_m + rel_alt
        await self._call(
            "goto", lambda: self._action.goto_location(target.lat, target.lon, abs_alt, math.nan)
        )
        self._reposition_active = True
        if speed_m_s != self._speed_m_s:  # after the goto: the mode change to HOLD may reset PX4's speed
            await self._call("set speed", lambda: self._action.set_current_speed(speed_m_s))
            self._speed_m_s = speed_m_s

    async def _goto_offboard(self, target: GeoPoint, rel_alt: float, speed_m_s: float) -> None:
        pos, ned = self._telem.position, self._ned
        if pos is None or ned is None:
            raise VehicleError("goto: no position / local position from the vehicle yet")
        az, _, dist = GEOD.inv(pos.lon, pos.lat, target.lon, target.lat)
        start = ned
        goal = (
            ned[0] + dist * math.cos(math.radians(az)),
            ned[1] + dist * math.sin(math.radians(az)),
            ned[2] - (rel_alt - pos.rel_alt_m),
        )
        yaw = az % 360.0 if dist > 1.0 else self._telem.attitude_rpy_deg[2]
        if self._carrot is not None:
            self._carrot.cancel()
        if not self._offboard_on:
            await self._call(
                "offboard setpoint", lambda: self._offboard.set_position_ned(PositionNedYaw(*start, yaw))
            )
            self._expect({"OFFBOARD"})
            await self._call("start offboard", self._offboard.start)
            self._offboard_on = True
        self._carrot = asyncio.get_running_loop().create_task(self._fly_carrot(start, goal, yaw, speed_m_s))

    async def _fly_carrot(self, start, goal, yaw: float, speed: float) -> None:
        """Move the offboard position setpoint from start to goal at `speed` (MAVSDK re-sends it)."""
        length = math.dist(start, goal)
        t0 = self._clock.now()
        while self._fault is None:
            frac = 1.0 if length < 1e-6 else min(1.0, speed * (self._clock.now() - t0) / length)
            point = [s + (g - s) * frac for s, g in zip(start, goal, strict=True)]
            await self._call(
                "offboard setpoint", lambda p=point: self._offboard.set_position_ned(PositionNedYaw(*p, yaw))
            )
            if frac >= 1.0:
                return
            await self._clock.sleep(1.0 / self.config.offboard_rate_hz)

    async def _leave_offboard(self) -> None:
        self._reposition_active = False
        if self._carrot is not None:
            self._carrot.cancel()
            self._carrot = None
        self._offboard_on = False

    async def hold(self) -> None:
        self._guard(safety_command=True)
        self.feed_watchdog()
        self._expect({"HOLD"})
        if self._offboard_on:
            await self._leave_offboard()
            await self._call("hold (stop offboard)", self._offboard.stop)  # stops the stream, then HOLD
        else:
            await self._call("hold", self._action.hold)
            pos = self._telem.position
            if self._reposition_active and pos is not None and math.isfinite(self._abs_alt_m):
                # PX4 flies a reposition in HOLD, so a HOLD while in HOLD would not stop it: pin here
                here = (pos.lat, pos.lon, self._abs_alt_m, math.nan)
                await self._call("hold position", lambda: self._action.goto_location(*here))
        self._reposition_active = False

    async def return_to_launch(self) -> None:
        self._guard(safety_command=True)
        await self._leave_offboard()  # MAVSDK stops streaming once PX4 shows a non-offboard mode
        self._expect({"RETURN_TO_LAUNCH", "LAND"})
        await self._call("return to launch", self._action.return_to_launch)
        if self._watchdog:
            self._watchdog.disarm()  # PX4 flies the rest on its own

    async def land(self) -> None:
        self._guard(safety_command=True)
        await self._leave_offboard()
        self._expect({"LAND"})
        await self._call("land", self._action.land)
        if self._watchdog:
            self._watchdog.disarm()

    async def wait_disarmed(self, timeout_s: float) -> None:
        """Wait until PX4 has landed and disarmed (after land / return to launch)."""
        deadline = time.monotonic() + timeout_s
        while self._telem.armed:
            if not self._telem.connected:
                raise VehicleLinkLost("link to the vehicle lost while waiting for it to land")
            if time.monotonic() > deadline:
                raise VehicleError(f"vehicle still armed after {timeout_s:g} s{self._last_text()}")
            await self._clock.sleep(POLL_S)

    async def upload_geofence(self, polygon: list[tuple[float, float]]) -> None:
        """Upload one inclusion polygon (lat, lon vertices): PX4 enforces it per GF_ACTION."""
        self._guard()
        if len(polygon) < 3 or not all(math.isfinite(v) for pt in polygon for v in pt):
            raise VehicleError(f"geofence needs >= 3 finite (lat, lon) vertices, got {polygon!r}")
        points = [Point(lat, lon) for lat, lon in polygon]
        data = GeofenceData(polygons=[Polygon(points, FenceType.INCLUSION)])
        await self._call("geofence upload", lambda: self._geofence.upload_geofence(data))
        log.info("geofence uploaded: %d vertices", len(points))
