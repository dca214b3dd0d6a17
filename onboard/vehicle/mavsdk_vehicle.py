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
  setpoints optionally (`goto_method="offboard"`, mavsdk_offboard.py);
- a stall watchdog (own thread, wall time, mavsdk_watchdog.py) stops the vehicle where it is (HOLD
  plus a reposition to the current position, since a reposition already flies in HOLD) or returns
  to launch when the application stops feeding it; the runtime feeds it with proof that its
  mission loop is alive (onboard/runtime/liveness.py) and arms it whenever it flies;
- faults are sticky (mavsdk_monitor.py): once PX4 leaves the
  commanded mode (failsafe, pilot) or the link is lost in flight, every further command raises
  instead of fighting the pilot or PX4 (safety commands pass again once the link is back and PX4
  is still in a mode we commanded or its own HOLD / RTL / LAND).
Time: telemetry stamps are on the given clock (the mission's); the adapter's own timeouts and polls
are wall time, as MAVLink's are. `action.arm_force()` is never called: in 4.1.0 it force-DISARMS.
Size: the streams, the fault monitor, offboard setpoints and process set-up live in their own
modules; what remains (~470 lines) is one command per Vehicle method, each with its PX4 caveat,
and the typed MAVSDK plugins they use; splitting it further would split those caveats from their commands.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError, MavsdkError
from mavsdk.asyncio.plugins.action import Action, ActionAsync
from mavsdk.asyncio.plugins.geofence import FenceType, GeofenceAsync, GeofenceData, Point, Polygon
from mavsdk.asyncio.plugins.offboard import Offboard, OffboardAsync
from mavsdk.asyncio.plugins.telemetry import Telemetry as TelemetrySync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from onboard.clock import Clock, RealClock, Ticker
from onboard.errors import UserError
from onboard.periods import MAVSDK_POLL_S as POLL_S
from onboard.vehicle.base import (
    GeoPoint,
    Telemetry,
    Vehicle,
    VehicleError,
    VehicleLinkLost,
    VehicleWatchdogExpired,
)
from onboard.vehicle.mavsdk_monitor import FaultMonitor
from onboard.vehicle.mavsdk_offboard import OffboardSetpoints, check_offboard_inputs
from onboard.vehicle.mavsdk_process import route_mavsdk_log, size_default_executor
from onboard.vehicle.mavsdk_telemetry import TelemetryStreams
from onboard.vehicle.mavsdk_watchdog import WATCHDOG_ACTIONS, StallWatchdog

log = logging.getLogger(__name__)
T = TypeVar("T")
GOTO_METHODS = ("goto_location", "offboard")
HEARTBEAT_PERIOD_S = 1.0  # PX4 sends HEARTBEAT (and with it the mode) at 1 Hz
# PX4 validates the inclusion fence once it sets home at arming (recorded: its STATUSTEXT ~0.6 s
# after "Armed"); the runtime waits this long after arming before it downloads the fence to check.
FENCE_SETTLE_S = 1.0
FENCE_TOLERANCE_DEG = 2e-7  # MAVLink carries fence vertices as degE7 integers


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
    link_settle_s: float = 1.5  # heartbeats this long after a loss before safety commands pass again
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


class MavsdkVehicle(Vehicle):
    # MAVSDK plugins, made by connect(): asyncio ones for the loop, synchronous ones for the watchdog thread
    _action: ActionAsync
    _telemetry: TelemetryAsync
    _offboard: OffboardAsync
    _geofence: GeofenceAsync
    _wd_action: Action
    _wd_offboard: Offboard
    _wd_telemetry: TelemetrySync

    def __init__(
        self, config: MavsdkVehicleConfig | None = None, clock: Clock | None = None, wall: Clock | None = None
    ) -> None:
        """`clock`: the mission's (telemetry stamps); `wall`: MAVLink's time base - the adapter's
        polls, deadlines, fault monitor and stall watchdog (real time; a fake clock in tests)."""
        self.config = config or MavsdkVehicleConfig()
        self._clock = clock or RealClock()
        self._wall = wall or RealClock()
        self._streams = TelemetryStreams(self._clock, self._on_change, wall=self._wall.now)
        c = self.config
        self._monitor = FaultMonitor(
            self._streams, c.link_timeout_s, c.mode_grace_s, c.link_settle_s, self._on_fault
        )
        self._mavsdk: Mavsdk | None = None
        self._system: Any = None
        self._plugins: list[Any] = []
        self._tasks: list[asyncio.Task[None]] = []
        self._offboard_sp: OffboardSetpoints | None = None
        self._reposition_active = False
        self._mission_alt_m: float | None = None
        self._speed_m_s: float | None = None
        self._watchdog: StallWatchdog | None = None
        self._arm_text_mark = 0
        # Other users of this MAVSDK link (the ground-station reports, mavsdk_gcs.py): attach(system)
        # once connected, `await detach()` before the link closes.
        self.companions: list[Any] = []

    # ----- lifecycle -----
    async def connect(self) -> None:
        cfg = self.config
        if self._mavsdk is not None:
            raise VehicleError(f"already connected to {cfg.url} (connect() / `async with` used twice)")
        size_default_executor(cfg.executor_threads)
        if cfg.route_mavsdk_log:
            route_mavsdk_log()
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
        sync = self._system._system
        self._wd_action, self._wd_offboard, self._wd_telemetry = (
            Action(sync),
            Offboard(sync),
            TelemetrySync(sync),
        )
        self._plugins = [self._action, self._telemetry, self._offboard, self._geofence]
        self._plugins += [self._wd_action, self._wd_offboard, self._wd_telemetry]
        self._offboard_sp = OffboardSetpoints(
            self._offboard,
            self._clock,
            cfg.offboard_rate_hz,
            self._call,
            stopped=lambda: self._monitor.fault is not None,
        )
        self._streams.telem.connected = True
        self._tasks = self._streams.start(self._telemetry, self._system)
        self._tasks.append(asyncio.get_running_loop().create_task(self._watch(), name="mavsdk-monitor"))
        if cfg.watchdog_timeout_s is not None:
            self._watchdog = StallWatchdog(cfg.watchdog_timeout_s, self._watchdog_expired, now=self._wall.now)
            self._watchdog.start()
        for companion in self.companions:
            companion.attach(sync)
        log.info("connected to autopilot on %s", cfg.url)

    async def disconnect(self) -> None:
        for companion in self.companions:
            await companion.detach()
        if self._watchdog is not None:
            self._watchdog.stop()
            self._watchdog = None
        for task in self._tasks:
            task.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks = []
        if self._offboard_sp is not None:
            await self._offboard_sp.close()
            self._offboard_sp = None
        for plugin in self._plugins:
            plugin.destroy()
        self._plugins = []
        self._system = None
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None
        self._streams.telem.connected = False

    # ----- telemetry and faults -----
    @property
    def _telem(self) -> Telemetry:
        return self._streams.telem

    def telemetry(self) -> Telemetry:
        return self._streams.snapshot(self.config.link_timeout_s)

    @property
    def fault(self) -> VehicleError | None:
        """The sticky fault (link lost, mode takeover, watchdog) that stopped commanding, if any."""
        return self._monitor.fault

    async def _watch(self) -> None:
        tick = Ticker(POLL_S, self._wall)
        while True:
            self._monitor.check_link()
            self._monitor.check_mode()
            await tick.wait()

    def _on_change(self, kind: str) -> None:
        self._monitor.on_change(kind)
        if kind == "armed" and not self._telem.armed and self._watchdog:
            self._watchdog.disarm()

    def _on_fault(self, fault: VehicleError) -> None:
        if self._watchdog:
            self._watchdog.disarm()
        sp = self._offboard_sp
        if sp is None:
            return
        sp.cancel()
        if isinstance(fault, VehicleLinkLost) and sp.active:
            sp.leave()  # MAVSDK would keep streaming the last setpoint into the void
            asyncio.get_running_loop().create_task(self._quiet(self._offboard.stop()))

    def _guard(self, safety_command: bool = False) -> None:
        if self._monitor.fault is None and self._system is None:
            raise VehicleError("vehicle not connected (use `async with vehicle:` or connect())")
        self._monitor.guard(safety_command)

    def _watchdog_expired(self, starved_s: float) -> None:
        """Runs on the watchdog thread: synchronous MAVSDK calls only."""
        action = self.config.watchdog_action
        self._monitor.fault = VehicleWatchdogExpired(
            f"application stopped feeding the vehicle watchdog for {starved_s:.1f} s: commanded {action}"
        )
        self._monitor.expected = None
        log.error("%s", self._monitor.fault)
        sp = self._offboard_sp
        if action == "rtl":
            self._wd_action.return_to_launch()
        elif sp is not None and sp.active:
            sp.active = False
            self._wd_offboard.stop()  # stops the setpoint stream and switches to HOLD
        else:
            self._wd_action.hold()
            # A reposition flies in HOLD, so HOLD alone does not stop it: pin where the vehicle is
            # now. Read from MAVSDK's own thread's latest value: the event loop (and with it the
            # telemetry tasks) may be the thing that stalled, so their copy can be seconds old.
            p = self._wd_telemetry.position()
            if math.isfinite(p.latitude_deg) and math.isfinite(p.absolute_altitude_m):
                self._wd_action.goto_location(
                    p.latitude_deg, p.longitude_deg, p.absolute_altitude_m, math.nan
                )
        self._reposition_active = False
        log.error("watchdog: vehicle commanded to %s", "return to launch" if action == "rtl" else "stop here")

    def arm_watchdog(self) -> None:
        """Start the stall watchdog (the runtime does so whenever it flies, a resumed mission too)."""
        if self._watchdog is not None:
            self._watchdog.arm()

    def feed_watchdog(self) -> None:
        """Tell the watchdog the application is alive (every command also counts)."""
        if self._watchdog is not None:
            self._watchdog.feed()

    # ----- commands -----
    async def _call(self, what: str, make_coro: Callable[[], Awaitable[T]]) -> T:
        try:
            return await asyncio.wait_for(make_coro(), self.config.action_timeout_s)
        except asyncio.TimeoutError:
            raise VehicleError(f"{what}: no answer within {self.config.action_timeout_s:g} s") from None
        except MavsdkError as exc:
            result = getattr(exc, "result", None)
            reason = result.name if result is not None else str(exc)
            if not self._telem.connected:
                raise VehicleLinkLost(f"{what} failed: link to the vehicle lost ({reason})") from exc
            raise VehicleError(f"{what} refused by the vehicle: {reason}{self._streams.last_text()}") from exc

    async def _quiet(self, coro: Awaitable[Any]) -> None:
        try:
            await asyncio.wait_for(coro, self.config.action_timeout_s)
        except (MavsdkError, asyncio.TimeoutError) as exc:
            log.warning("best-effort MAVSDK call failed: %s", exc)

    async def wait_ready(self, timeout_s: float) -> None:
        self._guard()
        deadline = self._wall.now() + timeout_s
        while missing := self._streams.missing():
            if self._wall.now() > deadline:
                raise VehicleError(
                    f"vehicle not ready after {timeout_s:g} s: {', '.join(missing)}"
                    f"{self._streams.last_text()}"
                )
            await self._wall.sleep(POLL_S)

    async def _wait_until(self, cond: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = self._wall.now() + timeout_s
        while not cond():
            self._guard()
            if self._wall.now() > deadline:
                raise VehicleError(f"{what} within {timeout_s:g} s{self._streams.last_text()}")
            self.feed_watchdog()  # we are waiting on purpose, not stalled
            await self._wall.sleep(POLL_S)

    async def arm(self) -> None:
        self._guard()
        self._arm_text_mark = self._streams.status_text_count  # what PX4 says from here on (fence check)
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
        self._monitor.expect({"TAKEOFF", "HOLD"})
        await self._call("takeoff", self._action.takeoff)
        if self._watchdog:
            self._watchdog.arm()
        target = altitude_m - self.config.altitude_tolerance_m
        sent, seen_takeoff = self._wall.now(), False

        def reached() -> bool:
            nonlocal seen_takeoff
            pos, mode = self._telem.position, self._telem.flight_mode
            seen_takeoff |= mode == "TAKEOFF"
            # PX4 ends AUTO.TAKEOFF in HOLD once at altitude; commanding earlier would cut it short. The
            # mode comes with the 1 Hz HEARTBEAT: a HOLD read before TAKEOFF showed is the old mode.
            shown = seen_takeoff or self._wall.now() - sent > HEARTBEAT_PERIOD_S + 0.5
            done = mode != "TAKEOFF" and shown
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
            pos, ned = check_offboard_inputs(self._telem.position, self._streams.ned)
            assert self._offboard_sp is not None  # made by connect(), like the plugins
            await self._offboard_sp.fly_to(
                pos,
                ned,
                target,
                rel_alt,
                speed_m_s,
                self._telem.attitude_rpy_deg[2],
                before_start=lambda: self._monitor.expect({"OFFBOARD"}),
            )
            return
        if not math.isfinite(self._streams.home_abs_alt_m):
            raise VehicleError("goto: no home position from the vehicle yet")
        self._monitor.expect({"HOLD"})
        abs_alt = self._streams.home_abs_alt_m + rel_alt
        await self._call(
            "goto", lambda: self._action.goto_location(target.lat, target.lon, abs_alt, math.nan)
        )
        self._reposition_active = True
        if speed_m_s != self._speed_m_s:  # after the goto: the mode change to HOLD may reset PX4's speed
            await self._call("set speed", lambda: self._action.set_current_speed(speed_m_s))
            self._speed_m_s = speed_m_s

    def _leave_offboard(self) -> None:
        self._reposition_active = False
        if self._offboard_sp is not None:
            self._offboard_sp.leave()

    async def hold(self) -> None:
        self._guard(safety_command=True)
        self.feed_watchdog()
        self._monitor.expect({"HOLD"})
        if self._offboard_sp is not None and self._offboard_sp.active:
            await self._offboard_sp.stop("hold (stop offboard)")  # stops the stream, then HOLD
        else:
            await self._call("hold", self._action.hold)
            pos, abs_alt = self._telem.position, self._streams.abs_alt_m
            if self._reposition_active and pos is not None and math.isfinite(abs_alt):
                # PX4 flies a reposition in HOLD, so a HOLD while in HOLD would not stop it: pin here
                here = (pos.lat, pos.lon, abs_alt, math.nan)
                await self._call("hold position", lambda: self._action.goto_location(*here))
        self._reposition_active = False

    async def return_to_launch(self) -> None:
        self._guard(safety_command=True)
        self._leave_offboard()  # MAVSDK stops streaming once PX4 shows a non-offboard mode
        self._monitor.expect({"RETURN_TO_LAUNCH", "LAND"})
        await self._call("return to launch", self._action.return_to_launch)
        if self._watchdog:
            self._watchdog.disarm()  # PX4 flies the rest on its own

    async def land(self) -> None:
        self._guard(safety_command=True)
        self._leave_offboard()
        self._monitor.expect({"LAND"})
        await self._call("land", self._action.land)
        if self._watchdog:
            self._watchdog.disarm()

    async def wait_disarmed(self, timeout_s: float) -> None:
        """Wait until PX4 has landed and disarmed (after land / return to launch)."""
        deadline = self._wall.now() + timeout_s
        while self._telem.armed:
            if not self._telem.connected:
                raise VehicleLinkLost("link to the vehicle lost while waiting for it to land")
            if self._wall.now() > deadline:
                raise VehicleError(f"vehicle still armed after {timeout_s:g} s{self._streams.last_text()}")
            await self._wall.sleep(POLL_S)

    async def upload_geofence(self, polygon: list[tuple[float, float]]) -> None:
        """Upload one inclusion polygon (lat, lon vertices): PX4 enforces it per GF_ACTION."""
        self._guard()
        if len(polygon) < 3 or not all(math.isfinite(v) for pt in polygon for v in pt):
            raise VehicleError(f"geofence needs >= 3 finite (lat, lon) vertices, got {polygon!r}")
        points = [Point(lat, lon) for lat, lon in polygon]
        data = GeofenceData(polygons=[Polygon(points, FenceType.INCLUSION)])
        await self._call("geofence upload", lambda: self._geofence.upload_geofence(data))
        log.info("geofence uploaded: %d vertices", len(points))

    async def confirm_geofence(self, polygon: list[tuple[float, float]]) -> None:
        """PX4 drops an inclusion fence that does not contain the home it sets at arming (and says
        so in a STATUSTEXT); download the fence after that moment and compare it with `polygon`.
        Call it after arm(): what PX4 said since the arm command names the reason."""
        self._guard()
        await self._wall.sleep(FENCE_SETTLE_S)
        said = [t for t in self._streams.texts_since(self._arm_text_mark) if "geofence" in t.lower()]
        data = await self._call("geofence download", self._geofence.download_geofence)
        kept = [
            [(p.latitude_deg, p.longitude_deg) for p in poly.points]
            for poly in data.polygons
            if poly.fence_type == FenceType.INCLUSION
        ]
        same = any(
            len(k) == len(polygon)
            and all(
                abs(a[0] - b[0]) <= FENCE_TOLERANCE_DEG and abs(a[1] - b[1]) <= FENCE_TOLERANCE_DEG
                for a, b in zip(k, polygon, strict=True)
            )
            for k in kept
        )
        if not same:
            why = (
                said[-1] if said else f"vehicle holds {len(kept)} inclusion polygon(s), not the uploaded one"
            )
            raise VehicleError(f"PX4 did not keep the uploaded geofence ({why})")
