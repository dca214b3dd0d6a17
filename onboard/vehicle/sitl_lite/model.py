"""Point-mass multicopter with PX4's mode logic: the pure core of the sitl-lite test vehicle.

No sockets and no clocks here: the MAVLink side (link.py) feeds commands and setpoints in,
calls `step(dt)` with simulated seconds and `check_failsafes(wall_now)` with wall seconds.
Why two time bases: kinematics, battery drain and the landing auto-disarm delay are simulated time (so a
speed-up shortens flights), but MAVLink timing - heartbeats, offboard setpoint freshness,
link-loss timeouts, the preflight auto-disarm - is what a real PX4 measures on the wire, and MAVSDK sends those in real time.

Positions are local NED metres from the power-up origin (the EKF origin on PX4); the ground is
flat at down = 0. Commands return MAV_RESULT codes exactly as PX4 would ack them.

What follows recorded PX4 v1.15 (SIH quad, ../shared/data/px4-v1.15-sih): the inclusion fence is
validated against home when home is (re)set at arming and discarded with PX4's STATUSTEXT if it
does not contain home; take-off climbs at MPC_TKO_SPEED (~2 m/s recorded) after "Using default
takeoff altitude"; RTL announces "RTL: start return at ..." and "RTL: land at destination", and
lands at the current position when started within RTL_MIN_DIST of home; the battery failsafe
warns at BAT_LOW_THR, acts per COM_LOW_BAT_ACT at BAT_CRIT_THR (after COM_FAIL_ACT_T s of Hold),
and a landing in a battery failsafe enters Hold for COM_FAIL_ACT_T s while still armed.
The in-process SimVehicle flies this same model, so a flight and its battery use are the same
in-process and over MAVLink.

Why one module of ~500 lines: it is one state machine (mode, landed state, targets, battery,
failsafes) whose transitions read and write the same fields; split by topic, every part would
reach into the others' state.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
from pymavlink.dialects.v20 import common as mav
from pyproj import Geod

from onboard.vehicle import px4_modes
from onboard.vehicle.sitl_lite.mav_message import MavMessage

GEOD = Geod(ellps="WGS84")

# PX4 parameter defaults (name -> value). NAV_DLL_ACT defaults to RTL here (PX4: disabled) because
# the test vehicle exists to exercise the companion's link-loss handling.
PARAM_DEFAULTS: dict[str, float] = {
    "MIS_TAKEOFF_ALT": 2.5,
    "RTL_RETURN_ALT": 30.0,
    "COM_OF_LOSS_T": 1.0,
    "COM_OBL_RC_ACT": 5,  # 3 RTL, 4 land, 5 hold (the others need a pilot: hold)
    "COM_DL_LOSS_T": 10,
    "NAV_DLL_ACT": 2,  # 0 off, 1 hold, 2 RTL, 3 land
    "COM_DISARM_LAND": 2.0,
    "COM_DISARM_PRFLT": 10.0,
    "MPC_XY_CRUISE": 5.0,
    "MPC_XY_VEL_MAX": 12.0,
    "MPC_Z_VEL_MAX_UP": 3.0,
    "MPC_TKO_SPEED": 2.0,  # PX4 default 1.5; the recorded SIH take-off climbed 60 m in ~30 s
    "MPC_Z_VEL_MAX_DN": 1.5,
    "MPC_LAND_SPEED": 0.7,
    "MPC_ACC_HOR": 3.0,
    "GF_ACTION": 1,
    "BAT_LOW_THR": 0.15,
    "BAT_CRIT_THR": 0.07,
    "COM_LOW_BAT_ACT": 2,  # 0 warn, 2 land, 3 return at critical (land at emergency)
    "COM_FAIL_ACT_T": 5.0,  # Hold this long before a failsafe action (and after a failsafe landing)
    "RTL_MIN_DIST": 10.0,  # RTL started closer to home than this lands where it is
}
INT_PARAMS = {"COM_OBL_RC_ACT", "COM_DL_LOSS_T", "NAV_DLL_ACT", "GF_ACTION", "COM_LOW_BAT_ACT"}

SUBSTEP_S = 0.05
ACC_VERT = 2.0
ARRIVE_M = 0.05
OFFBOARD_FRESH_S = 0.5  # PX4 refuses OFFBOARD unless a setpoint arrived this recently
LAND_SPEED_NEAR_GROUND_M = 3.0

ACCEPTED: int = mav.MAV_RESULT_ACCEPTED
DENIED: int = mav.MAV_RESULT_DENIED
UNSUPPORTED: int = mav.MAV_RESULT_UNSUPPORTED
FAILED: int = mav.MAV_RESULT_FAILED

# Names accepted by refuse_commands, for the CLI and tests.
COMMAND_NAMES: dict[str, int] = {
    "arm": mav.MAV_CMD_COMPONENT_ARM_DISARM,
    "takeoff": mav.MAV_CMD_NAV_TAKEOFF,
    "land": mav.MAV_CMD_NAV_LAND,
    "mode": mav.MAV_CMD_DO_SET_MODE,
    "reposition": mav.MAV_CMD_DO_REPOSITION,
    "speed": mav.MAV_CMD_DO_CHANGE_SPEED,
}


@dataclass
class Faults:
    """Faults the model itself honours (packet-level faults live in the link)."""

    gps_ok: bool = True
    refuse_commands: set[int] = field(default_factory=set)
    battery_drain_pct_per_s: float = 100.0 / (25.0 * 60.0)  # simulated seconds, while armed: 25 min
    discard_fence: bool = False  # drop every uploaded fence at arming, as PX4 does with an invalid one


class VehicleModel:
    def __init__(
        self, home_lat: float, home_lon: float, home_alt_amsl: float = 488.0, ready_after_s: float = 0.0
    ) -> None:
        self.origin = (home_lat, home_lon, home_alt_amsl)
        self.ready_after_s = ready_after_s  # simulated seconds from power-up to healthy (PX4 SIH: ~35)
        self.params: dict[str, float] = dict(PARAM_DEFAULTS)
        self.faults = Faults()
        self.t = 0.0  # simulated seconds since power-up
        self.pos = np.zeros(3)
        self.vel = np.zeros(3)
        self.yaw_deg = 0.0
        self.armed = False
        self.mode = "HOLD"
        self.landed_state: int = mav.MAV_LANDED_STATE_ON_GROUND
        self.home_ned = np.zeros(3)
        self.battery_pct = 100.0
        self.speed_override: float | None = None  # DO_CHANGE_SPEED, until disarm
        self.texts: list[tuple[int, str]] = []  # STATUSTEXT queue, drained by the link
        self.fence_items: list[MavMessage] = []  # MISSION_ITEM_INT messages of the last fence upload
        self.mission_items: list[MavMessage] = []
        self._target = np.zeros(3)  # HOLD / TAKEOFF / reposition target
        self._offboard_pos: np.ndarray | None = None
        self._offboard_vel: np.ndarray | None = None
        self._rtl_phase = ""
        self._rtl_down = 0.0
        self._armed_wall = 0.0
        self._landed_t = 0.0
        self._took_off = False
        self._battery_warned: set[str] = set()
        self._failsafe_action: tuple[float, str] | None = None  # (due time, mode) after the Hold
        self._preflight_said = False
        self.on_fence_discarded: Callable[[], None] | None = None  # the link forgets the stored fence
        self.last_setpoint_wall = -math.inf
        self.last_gcs_heartbeat_wall = -math.inf
        self._link_failsafe = False

    # ----- geodesy -----
    def ned_to_global(self, ned: np.ndarray) -> tuple[float, float, float]:
        lat0, lon0, alt0 = self.origin
        north, east, down = float(ned[0]), float(ned[1]), float(ned[2])
        dist = math.hypot(north, east)
        if dist < 1e-6:
            return lat0, lon0, alt0 - down
        lon, lat, _ = GEOD.fwd(lon0, lat0, math.degrees(math.atan2(east, north)), dist)
        return lat, lon, alt0 - down

    def global_to_ne(self, lat: float, lon: float) -> tuple[float, float]:
        lat0, lon0, _ = self.origin
        az, _, dist = GEOD.inv(lon0, lat0, lon, lat)
        return dist * math.cos(math.radians(az)), dist * math.sin(math.radians(az))

    @property
    def in_air(self) -> bool:
        return bool(self.landed_state != mav.MAV_LANDED_STATE_ON_GROUND)

    @property
    def rel_alt_m(self) -> float:
        return float(self.home_ned[2] - self.pos[2])

    @property
    def target_ned(self) -> tuple[float, float, float]:
        """Where HOLD / takeoff / a reposition is heading (NED metres)."""
        north, east, down = (float(v) for v in self._target)
        return north, east, down

    @property
    def healthy(self) -> bool:
        """Estimator converged (PX4: ~35 s after power-up in SIH, "Preflight Fail" until then)."""
        return self.t >= self.ready_after_s

    @property
    def prearm_ok(self) -> bool:
        return self.faults.gps_ok and self.healthy

    @property
    def horizontal_speed_m_s(self) -> float:
        return float(math.hypot(self.vel[0], self.vel[1]))

    def say(self, text: str, severity: int = mav.MAV_SEVERITY_INFO) -> None:
        self.texts.append((severity, text))

    def set_mode(self, name: str) -> None:
        """Switch mode as PX4 would on a mode change from any source (GCS, pilot, failsafe)."""
        if name == self.mode:
            return
        self.mode = name
        if name in ("HOLD", "POSCTL", "ALTCTL", "MANUAL", "STABILIZED", "ACRO"):
            self._target = self.pos.copy()
            if not self.in_air:
                self._target[2] = 0.0
        elif name == "RETURN_TO_LAUNCH":
            self._start_rtl()
        elif name == "LAND" and self.in_air:
            self.landed_state = mav.MAV_LANDED_STATE_LANDING

    def _start_rtl(self) -> None:
        home_dist = math.hypot(*(self.pos[:2] - self.home_ned[:2]))
        if self.in_air and home_dist < self.params["RTL_MIN_DIST"]:
            self.say("Landing at current position")  # PX4 switches RTL near home to LAND
            self.mode = "LAND"
            self.landed_state = mav.MAV_LANDED_STATE_LANDING
        else:
            self._rtl_phase = "climb"
        home_amsl = self.origin[2] - float(self.home_ned[2])
        above = max(self.rel_alt_m, self.params["RTL_RETURN_ALT"])
        self.say(f"RTL: start return at {home_amsl + above:.0f} m ({above:.0f} m above destination)")

    # ----- inputs -----
    def handle_command(self, command: int, p: list[float], wall_now: float) -> int:
        """One COMMAND_LONG / COMMAND_INT (p = param1..7; for COMMAND_INT p[4:7] = x, y, z)."""
        if command in self.faults.refuse_commands:
            self.say(f"Command {command} refused (fault injection)", mav.MAV_SEVERITY_WARNING)
            return DENIED
        if command == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(p, wall_now)
        if command == mav.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(p[6])
        if command == mav.MAV_CMD_NAV_LAND:
            if not self.armed:
                return DENIED
            self.set_mode("LAND")
            return ACCEPTED
        if command == mav.MAV_CMD_DO_SET_MODE:
            return self._do_set_mode(p, wall_now)
        if command == mav.MAV_CMD_DO_CHANGE_SPEED:
            if p[1] > 0:
                self.speed_override = float(p[1])
            return ACCEPTED
        return UNSUPPORTED

    def _arm_disarm(self, p: list[float], wall_now: float) -> int:
        if p[0] >= 0.5:
            if self.armed:
                return ACCEPTED
            if not self.prearm_ok:
                why = "GPS fix too low" if not self.faults.gps_ok else "horizontal velocity unstable"
                self.say(f"Preflight Fail: {why}", mav.MAV_SEVERITY_CRITICAL)
                return DENIED
            self.armed = True
            self._armed_wall = wall_now
            self._took_off = False
            self._battery_warned.clear()
            self._failsafe_action = None
            self.home_ned = self.pos.copy()  # PX4 resets home on every arm
            self.say("Armed by external command")
            self._validate_fence()
            return ACCEPTED
        if self.in_air and int(p[1]) != 21196:
            return DENIED
        self._disarm("Disarmed by external command")
        return ACCEPTED

    def _validate_fence(self) -> None:
        """PX4's navigator re-checks the inclusion fence once home is set: no home inside, no fence."""
        polygons = fence_polygons_ne(self)
        if not polygons:
            return
        home = (float(self.home_ned[0]), float(self.home_ned[1]))
        if self.faults.discard_fence or not any(contains(poly, home) for poly in polygons):
            self.fence_items = []
            if self.on_fence_discarded is not None:
                self.on_fence_discarded()
            self.say("Geofence invalid, doesn't contain Home position", mav.MAV_SEVERITY_CRITICAL)

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.vel[:] = 0.0
        self.speed_override = None
        self.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
        if self.mode not in ("HOLD", "POSCTL", "MANUAL"):
            self.set_mode("HOLD")
        self.say(why)

    def _takeoff(self, alt_amsl: float) -> int:
        if not self.armed or self.in_air:
            return DENIED
        rel = self.params["MIS_TAKEOFF_ALT"]
        if math.isfinite(alt_amsl):
            rel = alt_amsl - (self.origin[2] - self.home_ned[2])
        if rel <= 0.5:
            return DENIED
        self.say(f"Using default takeoff altitude: {rel:.1f} m")
        self.set_mode("TAKEOFF")
        self._target = np.array([self.pos[0], self.pos[1], self.home_ned[2] - rel])
        self.landed_state = mav.MAV_LANDED_STATE_TAKEOFF
        self._took_off = True
        return ACCEPTED

    def _do_set_mode(self, p: list[float], wall_now: float) -> int:
        name = px4_modes.mode_from_main_sub(int(p[1]), int(p[2]))
        if name is None or name in ("MISSION", "READY") and not self.mission_items:
            return DENIED if name else UNSUPPORTED
        if name == "OFFBOARD" and wall_now - self.last_setpoint_wall > OFFBOARD_FRESH_S:
            self.say("Switching to Offboard is currently not available", mav.MAV_SEVERITY_CRITICAL)
            return DENIED
        if name == "RETURN_TO_LAUNCH" and not self.in_air:
            return DENIED
        self.set_mode(name)
        return ACCEPTED

    def reposition(self, p: list[float], frame: int, x: int, y: int, z: float) -> int:
        """DO_REPOSITION (COMMAND_INT 192): fly to lat/lon/alt in HOLD (AUTO.LOITER)."""
        if mav.MAV_CMD_DO_REPOSITION in self.faults.refuse_commands:
            return DENIED
        if not (self.armed and self.in_air):
            return DENIED
        north, east = self.global_to_ne(x / 1e7, y / 1e7)
        down = self.pos[2]
        if math.isfinite(z):
            if frame in (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                down = self.home_ned[2] - z
            else:
                down = self.origin[2] - z
        if p[0] > 0:
            self.speed_override = float(p[0])
        if int(p[1]) & mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE or self.mode == "HOLD":
            self.set_mode("HOLD")
            self._target = np.array([north, east, min(down, -0.5)])
        return ACCEPTED

    def position_target(
        self,
        frame: int,
        type_mask: int,
        xyz: tuple[float, float, float],
        vxyz: tuple[float, float, float],
        yaw: float,
        wall_now: float,
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED: position (or, if positions are masked, velocity) setpoint."""
        if frame != mav.MAV_FRAME_LOCAL_NED:
            return
        self.last_setpoint_wall = wall_now
        if not type_mask & 0b111:
            self._offboard_pos, self._offboard_vel = np.array(xyz, dtype=float), None
        elif not type_mask & 0b111000:
            self._offboard_pos, self._offboard_vel = None, np.array(vxyz, dtype=float)
        if not type_mask & 0x400 and math.isfinite(yaw):
            self.yaw_deg = math.degrees(yaw) % 360.0

    def gcs_heartbeat(self, wall_now: float) -> None:
        self.last_gcs_heartbeat_wall = wall_now
        if self._link_failsafe:
            self._link_failsafe = False
            self.say("Data link regained")

    # ----- failsafes (wall time) -----
    def check_failsafes(self, wall_now: float) -> None:
        if not self.healthy and not self._preflight_said:
            self._preflight_said = True  # said once, as PX4 SIH does while its estimator converges
            self.say("Preflight Fail: vertical velocity unstable", mav.MAV_SEVERITY_CRITICAL)
        self._battery_failsafe()
        # Preflight auto-disarm counts wall time: it races the companion's arm -> takeoff latency,
        # which a speed-up must not shrink.
        if (
            self.armed
            and not self._took_off
            and wall_now - self._armed_wall > self.params["COM_DISARM_PRFLT"]
        ):
            self._disarm("Disarmed by auto preflight disarming")
        if self.mode == "OFFBOARD" and wall_now - self.last_setpoint_wall > self.params["COM_OF_LOSS_T"]:
            act = int(self.params["COM_OBL_RC_ACT"])
            target = {3: "RETURN_TO_LAUNCH", 4: "LAND"}.get(act, "HOLD")
            if target == "RETURN_TO_LAUNCH" and not self.in_air:
                target = "HOLD"
            self.say(f"Failsafe activated: offboard signal lost, {target}", mav.MAV_SEVERITY_CRITICAL)
            self.set_mode(target)
        lost = wall_now - self.last_gcs_heartbeat_wall > self.params["COM_DL_LOSS_T"]
        seen = math.isfinite(self.last_gcs_heartbeat_wall)
        act = int(self.params["NAV_DLL_ACT"])
        if seen and lost and not self._link_failsafe and self.armed and self.in_air and act:
            self._link_failsafe = True
            target = {1: "HOLD", 3: "LAND"}.get(act, "RETURN_TO_LAUNCH")
            self.say(f"Failsafe activated: no data link, {target}", mav.MAV_SEVERITY_CRITICAL)
            self.set_mode(target)

    # ----- kinematics (simulated time) -----
    def step(self, dt: float) -> None:
        while dt > 1e-9:
            h = min(SUBSTEP_S, dt)
            self._substep(h)
            dt -= h

    def _cruise(self) -> float:
        return min(self.speed_override or self.params["MPC_XY_CRUISE"], self.params["MPC_XY_VEL_MAX"])

    def _setpoint(self) -> tuple[np.ndarray | None, np.ndarray | None, float, float]:
        """(target position, target velocity, horizontal speed limit, descent speed limit)."""
        down_max = self.params["MPC_Z_VEL_MAX_DN"]
        if self.mode == "OFFBOARD":
            vmax = self.params["MPC_XY_VEL_MAX"]
            return self._offboard_pos, self._offboard_vel, vmax, down_max
        if self.mode == "RETURN_TO_LAUNCH":
            return self._rtl_setpoint()
        if self.mode == "LAND":
            return np.array([self.pos[0], self.pos[1], 1.0]), None, 0.0, self._land_speed()
        return self._target, None, self._cruise(), down_max

    def _land_speed(self) -> float:
        if -self.pos[2] > LAND_SPEED_NEAR_GROUND_M:
            return self.params["MPC_Z_VEL_MAX_DN"]
        return self.params["MPC_LAND_SPEED"]

    def _rtl_setpoint(self) -> tuple[np.ndarray | None, np.ndarray | None, float, float]:
        home = self.home_ned
        return_down = min(self.pos[2], home[2] - self.params["RTL_RETURN_ALT"])
        if self._rtl_phase == "climb":
            if self.pos[2] - return_down <= ARRIVE_M:
                self._rtl_phase, self._rtl_down = "return", float(self.pos[2])
            return np.array([self.pos[0], self.pos[1], return_down]), None, 0.0, 0.0
        if self._rtl_phase == "return":
            if math.hypot(*(self.pos[:2] - home[:2])) <= ARRIVE_M:
                self._rtl_phase = "land"
                self.landed_state = mav.MAV_LANDED_STATE_LANDING
                self.say("RTL: land at destination")
            return np.array([home[0], home[1], self._rtl_down]), None, self._cruise(), 0.0
        return np.array([home[0], home[1], 1.0]), None, 0.0, self._land_speed()

    def _substep(self, h: float) -> None:
        self.t += h
        if self.armed:
            self._drain_battery(h)
        if not self.armed or self.landed_state == mav.MAV_LANDED_STATE_ON_GROUND:
            self.vel[:] = 0.0
            self.pos[2] = 0.0
            self._auto_disarm()
            return
        target, target_vel, vmax_xy, vmax_dn = self._setpoint()
        desired = np.zeros(3)
        acc = self.params["MPC_ACC_HOR"]
        if target is not None:
            err = target - self.pos
            dist_xy = math.hypot(err[0], err[1])
            if dist_xy > 1e-9:
                speed = min(vmax_xy, math.sqrt(2.0 * acc * dist_xy))
                if speed * h >= dist_xy:
                    speed = dist_xy / h
                desired[:2] = err[:2] / dist_xy * speed
            up = self.params["MPC_TKO_SPEED" if self.mode == "TAKEOFF" else "MPC_Z_VEL_MAX_UP"]
            dn = vmax_dn
            vz = math.copysign(math.sqrt(2.0 * ACC_VERT * abs(err[2])), err[2])
            vz = min(max(vz, -up), dn)
            if abs(vz) * h >= abs(err[2]):
                vz = err[2] / h
            desired[2] = vz
        elif target_vel is not None:
            desired = target_vel.copy()
        dv = desired - self.vel
        dv_xy = math.hypot(dv[0], dv[1])
        if dv_xy > acc * h and dist_or_inf(target, self.pos) > 0.5:
            dv[:2] *= acc * h / dv_xy
        self.vel += dv
        self.pos += self.vel * h
        if math.hypot(self.vel[0], self.vel[1]) > 0.5:
            self.yaw_deg = math.degrees(math.atan2(self.vel[1], self.vel[0])) % 360.0
        self._update_landed_state(target)

    def _update_landed_state(self, target: np.ndarray | None) -> None:
        if self.pos[2] >= 0.0 and self.vel[2] >= 0.0 and self.mode != "TAKEOFF":
            self.pos[2], self.vel[:] = 0.0, 0.0
            self.landed_state = mav.MAV_LANDED_STATE_ON_GROUND
            self._landed_t = self.t
            self.say("Landing detected")
            if "low" in self._battery_warned:  # recorded PX4: a battery failsafe landing ends in Hold
                self.say("Low battery level", mav.MAV_SEVERITY_EMERGENCY)
                self._failsafe_hold(None)
            return
        if self.landed_state == mav.MAV_LANDED_STATE_TAKEOFF and self.mode != "TAKEOFF":
            self.landed_state = mav.MAV_LANDED_STATE_IN_AIR  # takeoff interrupted by another mode
        elif self.landed_state == mav.MAV_LANDED_STATE_TAKEOFF and target is not None:
            if abs(target[2] - self.pos[2]) <= ARRIVE_M:
                self.landed_state = mav.MAV_LANDED_STATE_IN_AIR
                self.set_mode("HOLD")
                self._target = target.copy()  # hold the takeoff altitude, not where we switched
        elif self.landed_state == mav.MAV_LANDED_STATE_LANDING and self.mode not in (
            "LAND",
            "RETURN_TO_LAUNCH",
        ):
            self.landed_state = mav.MAV_LANDED_STATE_IN_AIR

    def _auto_disarm(self) -> None:
        if not self.armed:
            return
        if self._took_off and self.t - self._landed_t > self.params["COM_DISARM_LAND"]:
            self._disarm("Disarmed by landing")

    def _drain_battery(self, h: float) -> None:
        self.battery_pct = max(0.0, self.battery_pct - self.faults.battery_drain_pct_per_s * h)

    def _battery_failsafe(self) -> None:
        """PX4: a warning failsafe at BAT_LOW_THR; at BAT_CRIT_THR the COM_LOW_BAT_ACT action, after
        COM_FAIL_ACT_T s of Hold (the pilot's chance to take over). Simulated seconds."""
        if not self.armed:
            return
        level = self.battery_pct / 100.0
        if level <= self.params["BAT_LOW_THR"] and "low" not in self._battery_warned:
            self._battery_warned.add("low")
            self.say("Low battery level", mav.MAV_SEVERITY_EMERGENCY)
            self.say("Failsafe activated", mav.MAV_SEVERITY_CRITICAL)
        act = int(self.params["COM_LOW_BAT_ACT"])
        if level <= self.params["BAT_CRIT_THR"] and "critical" not in self._battery_warned:
            self._battery_warned.add("critical")
            self.say("Critical battery level", mav.MAV_SEVERITY_EMERGENCY)
            action = {2: "LAND", 3: "RETURN_TO_LAUNCH"}.get(act)
            if action is not None and self.in_air and self.mode not in ("LAND", action):
                self._failsafe_hold(action)
        if self._failsafe_action is not None and self.t >= self._failsafe_action[0]:
            _, action = self._failsafe_action
            self._failsafe_action = None
            if self.in_air and self.mode == "HOLD":
                self.set_mode(action)

    def _failsafe_hold(self, then: str | None) -> None:
        hold_s = self.params["COM_FAIL_ACT_T"]
        self.say(f"Failsafe activated: entering Hold for {hold_s:.0f} seconds", mav.MAV_SEVERITY_CRITICAL)
        self.set_mode("HOLD")
        self._failsafe_action = None if then is None else (self.t + hold_s, then)


def fence_polygons_ne(model: VehicleModel) -> list[np.ndarray]:
    """The stored inclusion polygons as (north, east) metres from the model's origin."""
    from onboard.vehicle.sitl_lite.mission_transfer import fence_polygons

    polygons = fence_polygons(model.fence_items)
    return [
        np.array([model.global_to_ne(lat, lon) for lat, lon in poly], dtype=np.float32) for poly in polygons
    ]


def contains(polygon: np.ndarray, point: tuple[float, float]) -> bool:
    return cv2.pointPolygonTest(polygon.reshape(-1, 1, 2), point, False) >= 0


def dist_or_inf(target: np.ndarray | None, pos: np.ndarray) -> float:
    return math.inf if target is None else float(np.linalg.norm(target - pos))
