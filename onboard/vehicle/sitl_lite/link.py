"""MAVLink I/O of the sitl-lite vehicle: one UDP socket on 127.0.0.1, pymavlink encoding.

Like PX4 SITL's onboard link, the vehicle sends to a fixed port (14540 by default, where MAVSDK
listens with udpin://) and answers whoever talks back. Streams go out at PX4-like wall-clock rates
whatever the speed-up, so MAVSDK's 3 s heartbeat timeout holds. The vehicle answers as system 1,
component 1 (autopilot), with acks addressed to the sender.
"""

from __future__ import annotations

import contextlib
import math
import random
import socket
import struct
import threading
import time
from collections import Counter
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mav

from onboard.vehicle import px4_modes
from onboard.vehicle.sitl_lite.gcs_view import KINDS as GCS_KINDS
from onboard.vehicle.sitl_lite.gcs_view import GcsView
from onboard.vehicle.sitl_lite.mav_message import MavMessage
from onboard.vehicle.sitl_lite.mission_transfer import MissionTransfer
from onboard.vehicle.sitl_lite.model import INT_PARAMS, VehicleModel

SENSORS = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_AHRS
    | mav.MAV_SYS_STATUS_PREARM_CHECK
)
CAPABILITIES = (
    mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
)
# message -> period in wall seconds
STREAMS = {
    "HEARTBEAT": 1.0,  # PX4 sends HEARTBEAT at 1 Hz: a mode change shows up to ~1 s late
    "SYS_STATUS": 0.5,
    "GLOBAL_POSITION_INT": 0.05,
    "LOCAL_POSITION_NED": 0.05,
    "ATTITUDE": 0.1,
    "EXTENDED_SYS_STATE": 0.2,
    "BATTERY_STATUS": 0.5,
    "HOME_POSITION": 1.0,
    "GPS_RAW_INT": 0.5,
}
# Every stream runs on simulated time, as on a sped-up (lockstep) PX4 SITL: its wall period shrinks
# with the speed-up, down to this floor. A runtime on the vehicle's time base then sees as many
# samples per simulated second as at 1x: arrival, a mode change (HEARTBEAT, 1 Hz simulated) and
# landing are noticed as promptly. MAVSDK's heartbeat timeout only needs them at least 1 Hz wall.
MIN_PERIOD_S = 0.01
CELL_FULL_MV, CELL_EMPTY_MV, CELLS = 4200, 3500, 4


@dataclass
class LinkFaults:
    drop_fraction: float = 0.0  # of packets, each way
    heartbeats_stopped: bool = False


class _Sender:
    """File-like sink for pymavlink that drops packets on demand."""

    def __init__(self, link: SitlLink) -> None:
        self._link = link

    def write(self, buf: bytes) -> None:
        link = self._link
        if link.faults.drop_fraction > 0 and link.rng.random() < link.faults.drop_fraction:
            return
        # nobody listening yet (ICMP port unreachable): keep going like a radio would
        with contextlib.suppress(OSError):
            link.sock.sendto(buf, link.peer)


class SitlLink:
    def __init__(
        self,
        model: VehicleModel,
        target_port: int,
        host: str = "127.0.0.1",
        seed: int = 0,
        speedup: float = 1.0,
    ) -> None:
        self.model = model
        self.faults = LinkFaults()
        self.rng = random.Random(seed)
        self.peer = (host, target_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, 0))
        self.sock.setblocking(False)
        self.mav = mav.MAVLink(_Sender(self), srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.parser = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        self.parser.robust_parsing = True
        self.missions = MissionTransfer(self.send, self._stored)
        self.received: Counter[str] = Counter()
        self.gcs = GcsView()  # what a ground station would show of the other components (companion)
        self.commands: list[tuple[float, int, int]] = []  # (wall time, command, result)
        self.lock = threading.Lock()  # guards model + link state against the test/API thread
        self._next_due = dict.fromkeys(STREAMS, 0.0)
        self.periods = {name: min(p, max(MIN_PERIOD_S, p / speedup)) for name, p in STREAMS.items()}
        self._param_names = sorted(model.params)
        model.on_fence_discarded = lambda: self.missions.stored.__setitem__(mav.MAV_MISSION_TYPE_FENCE, [])

    @property
    def local_port(self) -> int:
        port: int = self.sock.getsockname()[1]
        return port

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: MavMessage) -> None:
        self.mav.send(msg)

    # ----- receive -----
    def receive_all(self, wall_now: float) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ICMP port unreachable reported on a UDP socket
            if self.faults.drop_fraction > 0 and self.rng.random() < self.faults.drop_fraction:
                continue
            if addr[0] == self.peer[0]:
                self.peer = addr  # answer whoever talks to us (MAVSDK replies from its listen port)
            for msg in self.parser.parse_buffer(data) or []:
                if msg.get_type() != "BAD_DATA":
                    self._dispatch(msg, wall_now)

    def _dispatch(self, msg: MavMessage, wall_now: float) -> None:
        kind = msg.get_type()
        self.received[kind] += 1
        if kind in GCS_KINDS and msg.get_srcComponent() != 1:
            self.gcs.record(msg, wall_now)
        m = self.model
        if kind == "HEARTBEAT":
            if msg.get_srcComponent() != 1 or msg.type in (mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER):
                m.gcs_heartbeat(wall_now)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.target_system in (0, 1) and msg.target_component in (0, 1):
                self._command(msg, wall_now)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            m.position_target(
                msg.coordinate_frame,
                msg.type_mask,
                (msg.x, msg.y, msg.z),
                (msg.vx, msg.vy, msg.vz),
                msg.yaw,
                wall_now,
            )
        elif kind.startswith("PARAM_"):
            self._param(msg)
        elif kind.startswith("MISSION_"):
            self.missions.handle(msg, wall_now)

    def _command(self, msg: MavMessage, wall_now: float) -> None:
        cmd = msg.command
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_INT":
            p += [msg.x, msg.y, msg.z]
        else:
            p += [msg.param5, msg.param6, msg.param7]
        follow_up = None
        if cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            follow_up = self._message_by_id(int(p[0]))
            result = mav.MAV_RESULT_ACCEPTED if follow_up is not None else mav.MAV_RESULT_UNSUPPORTED
        elif cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            follow_up, result = self._autopilot_version(), mav.MAV_RESULT_ACCEPTED
        elif cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = mav.MAV_RESULT_ACCEPTED
        elif cmd == mav.MAV_CMD_DO_REPOSITION and msg.get_type() == "COMMAND_INT":
            result = self.model.reposition(p, msg.frame, msg.x, msg.y, msg.z)
        else:
            result = self.model.handle_command(cmd, p, wall_now)
        # the moment it was answered, not the tick's start: one drain can hold a command and the
        # companion's reply to its ack (the order of the record is the order on the wire)
        self.commands.append((time.monotonic(), cmd, result))
        self.send(
            mav.MAVLink_command_ack_message(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        )
        if follow_up is not None:
            self.send(follow_up)

    def _param_value(self, name: str) -> MavMessage:
        value = self.model.params[name]
        if name in INT_PARAMS:  # PX4 encodes integers bytewise in the float field
            ptype = mav.MAV_PARAM_TYPE_INT32
            value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        else:
            ptype = mav.MAV_PARAM_TYPE_REAL32
        idx = self._param_names.index(name)
        return mav.MAVLink_param_value_message(name.encode(), value, ptype, len(self._param_names), idx)

    def _param(self, msg: MavMessage) -> None:
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_LIST":
            for name in self._param_names:
                self.send(self._param_value(name))
            return
        if kind == "PARAM_REQUEST_READ":
            name = msg.param_id
            if msg.param_index >= 0 and msg.param_index < len(self._param_names):
                name = self._param_names[msg.param_index]
            if name in self.model.params:
                self.send(self._param_value(name))
        elif kind == "PARAM_SET" and msg.param_id in self.model.params:
            value = msg.param_value
            if msg.param_id in INT_PARAMS:
                value = struct.unpack("<i", struct.pack("<f", value))[0]
            self.model.params[msg.param_id] = value
            self.send(self._param_value(msg.param_id))

    def _stored(self, mission_type: int, items: list[MavMessage]) -> None:
        if mission_type == mav.MAV_MISSION_TYPE_FENCE:
            self.model.fence_items = list(items)
            self.model.say(f"Geofence uploaded: {len(items)} items")
        else:
            self.model.mission_items = list(items)

    # ----- send -----
    def send_due(self, wall_now: float) -> None:
        for name, period in self.periods.items():
            if wall_now < self._next_due[name]:
                continue
            self._next_due[name] = wall_now + period
            if name == "HEARTBEAT" and self.faults.heartbeats_stopped:
                continue
            msg = self._message(name)
            if msg is not None:
                self.send(msg)
        while self.model.texts:
            severity, text = self.model.texts.pop(0)
            self.send(mav.MAVLink_statustext_message(severity, text[:50].encode()))

    def _message_by_id(self, msg_id: int) -> MavMessage | None:
        names = {
            mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION",
            mav.MAVLINK_MSG_ID_HOME_POSITION: "HOME_POSITION",
            mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE",
            mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
            mav.MAVLINK_MSG_ID_BATTERY_STATUS: "BATTERY_STATUS",
        }
        return self._message(names[msg_id]) if msg_id in names else None

    def _autopilot_version(self) -> MavMessage:
        sw = (1 << 24) | (15 << 16) | (0 << 8) | 255  # reports itself as PX4 v1.15.0
        return mav.MAVLink_autopilot_version_message(
            CAPABILITIES, sw, sw, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x5117E1
        )

    def _message(self, name: str) -> MavMessage | None:
        m = self.model
        boot_ms = int(m.t * 1000) & 0xFFFFFFFF
        lat, lon, alt = m.ned_to_global(m.pos)
        if name == "AUTOPILOT_VERSION":
            return self._autopilot_version()
        if name == "HEARTBEAT":
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if m.armed:
                base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
            state = mav.MAV_STATE_ACTIVE if m.armed else mav.MAV_STATE_STANDBY
            return mav.MAVLink_heartbeat_message(
                mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base, px4_modes.custom_mode(m.mode), state, 3
            )
        if name == "SYS_STATUS":
            health = SENSORS
            if not m.faults.gps_ok:
                health &= ~(mav.MAV_SYS_STATUS_SENSOR_GPS | mav.MAV_SYS_STATUS_PREARM_CHECK)
            if not m.healthy:  # estimator still converging: not armable yet
                health &= ~mav.MAV_SYS_STATUS_PREARM_CHECK
            mv = self._battery_mv()
            return mav.MAVLink_sys_status_message(
                SENSORS, SENSORS, health, 200, mv, -1, int(m.battery_pct), 0, 0, 0, 0, 0, 0
            )
        if name == "GLOBAL_POSITION_INT":
            v = m.vel * 100
            return mav.MAVLink_global_position_int_message(
                boot_ms,
                int(lat * 1e7),
                int(lon * 1e7),
                int(alt * 1000),
                int(m.rel_alt_m * 1000),
                int(v[0]),
                int(v[1]),
                int(v[2]),
                int(m.yaw_deg * 100) % 36000,
            )
        if name == "LOCAL_POSITION_NED":
            return mav.MAVLink_local_position_ned_message(boot_ms, *m.pos.tolist(), *m.vel.tolist())
        if name == "ATTITUDE":
            yaw = math.radians(m.yaw_deg if m.yaw_deg <= 180 else m.yaw_deg - 360)
            return mav.MAVLink_attitude_message(boot_ms, 0.0, 0.0, yaw, 0.0, 0.0, 0.0)
        if name == "EXTENDED_SYS_STATE":
            return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_MC, m.landed_state)
        if name == "BATTERY_STATUS":
            volts = [self._battery_mv()] + [65535] * 9
            return mav.MAVLink_battery_status_message(
                0,
                mav.MAV_BATTERY_FUNCTION_ALL,
                mav.MAV_BATTERY_TYPE_LIPO,
                32767,
                volts,
                -1,
                -1,
                -1,
                int(m.battery_pct),
            )
        if name == "HOME_POSITION":
            hlat, hlon, halt = m.ned_to_global(m.home_ned)
            h = m.home_ned
            return mav.MAVLink_home_position_message(
                int(hlat * 1e7), int(hlon * 1e7), int(halt * 1000), h[0], h[1], h[2], [1, 0, 0, 0], 0, 0, 0
            )
        if name == "GPS_RAW_INT":
            fix = mav.GPS_FIX_TYPE_3D_FIX if m.faults.gps_ok else mav.GPS_FIX_TYPE_NO_FIX
            return mav.MAVLink_gps_raw_int_message(
                int(m.t * 1e6),
                fix,
                int(lat * 1e7),
                int(lon * 1e7),
                int(alt * 1000),
                80,
                120,
                0,
                0,
                12 if m.faults.gps_ok else 3,
            )
        return None

    def _battery_mv(self) -> int:
        return int(CELLS * (CELL_EMPTY_MV + (CELL_FULL_MV - CELL_EMPTY_MV) * self.model.battery_pct / 100.0))
