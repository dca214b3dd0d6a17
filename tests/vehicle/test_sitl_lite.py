"""sitl-lite: the pure vehicle model (no sockets) and the CLI."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from onboard.errors import UserError
from onboard.vehicle import px4_modes
from onboard.vehicle.sitl_lite.cli import parse_home
from onboard.vehicle.sitl_lite.model import VehicleModel
from tests.vehicle.conftest import free_udp_port

NAN7 = [math.nan] * 7
ARM = [1, 0, 0, 0, 0, 0, 0]


def airborne(alt: float = 10.0) -> VehicleModel:
    m = VehicleModel(47.0, 8.0, 400.0)
    m.params["MIS_TAKEOFF_ALT"] = alt
    assert m.handle_command(mav.MAV_CMD_COMPONENT_ARM_DISARM, ARM, 0.0) == mav.MAV_RESULT_ACCEPTED
    assert m.handle_command(mav.MAV_CMD_NAV_TAKEOFF, NAN7, 0.0) == mav.MAV_RESULT_ACCEPTED
    m.step(30.0)
    return m


def set_mode_params(name: str) -> list[float]:
    main, sub = px4_modes.MODES[name]
    return [1, main, sub, 0, 0, 0, 0]


def test_px4_custom_mode_roundtrip():
    assert px4_modes.custom_mode("HOLD") == (4 << 16) | (3 << 24)
    assert px4_modes.custom_mode("OFFBOARD") == 6 << 16
    for name in px4_modes.MODES:
        assert px4_modes.mode_name(px4_modes.custom_mode(name)) == name


def test_takeoff_climbs_to_mis_takeoff_alt_then_holds():
    m = airborne(10.0)
    assert m.mode == "HOLD" and m.in_air
    assert m.rel_alt_m == pytest.approx(10.0, abs=0.01)
    assert m.landed_state == mav.MAV_LANDED_STATE_IN_AIR


def test_takeoff_needs_arming_and_climb_rate_is_limited():
    m = VehicleModel(47.0, 8.0)
    assert m.handle_command(mav.MAV_CMD_NAV_TAKEOFF, NAN7, 0.0) == mav.MAV_RESULT_DENIED
    m.handle_command(mav.MAV_CMD_COMPONENT_ARM_DISARM, ARM, 0.0)
    m.params["MIS_TAKEOFF_ALT"] = 20.0
    m.handle_command(mav.MAV_CMD_NAV_TAKEOFF, NAN7, 0.0)
    m.step(2.0)
    assert 0 < m.rel_alt_m <= 2.0 * m.params["MPC_Z_VEL_MAX_UP"]


def test_gps_unhealthy_refuses_arming():
    m = VehicleModel(47.0, 8.0)
    m.faults.gps_ok = False
    assert not m.prearm_ok
    assert m.handle_command(mav.MAV_CMD_COMPONENT_ARM_DISARM, ARM, 0.0) == mav.MAV_RESULT_DENIED
    assert any("Preflight Fail" in t for _, t in m.texts)


def test_refused_command_is_denied():
    m = VehicleModel(47.0, 8.0)
    m.faults.refuse_commands.add(mav.MAV_CMD_COMPONENT_ARM_DISARM)
    assert m.handle_command(mav.MAV_CMD_COMPONENT_ARM_DISARM, ARM, 0.0) == mav.MAV_RESULT_DENIED
    assert not m.armed


def test_reposition_flies_at_the_commanded_speed_and_stops_on_target():
    m = airborne()
    lat, lon, _ = m.ned_to_global(np.array([100.0, 0.0, 0.0]))
    p = [4.0, mav.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, math.nan]
    res = m.reposition(p, mav.MAV_FRAME_GLOBAL_INT, int(lat * 1e7), int(lon * 1e7), 400.0 + 15.0)
    assert res == mav.MAV_RESULT_ACCEPTED
    m.step(10.0)
    assert math.hypot(*m.vel[:2]) == pytest.approx(4.0, abs=0.01)
    m.step(60.0)
    assert m.pos[0] == pytest.approx(100.0, abs=0.05) and m.rel_alt_m == pytest.approx(15.0, abs=0.05)
    assert np.linalg.norm(m.vel) < 1e-6


def test_rtl_climbs_returns_lands_and_disarms():
    m = airborne(10.0)
    m.params["RTL_RETURN_ALT"] = 20.0
    m._target = np.array([50.0, 50.0, -10.0])
    m.step(60.0)
    assert m.handle_command(mav.MAV_CMD_DO_SET_MODE, set_mode_params("RETURN_TO_LAUNCH"), 0.0) == 0
    m.step(2.0)  # climbs first, straight up
    assert m.rel_alt_m > 10.5 and math.hypot(*m.pos[:2]) == pytest.approx(math.hypot(50, 50), abs=0.5)
    max_alt = 0.0
    for _ in range(1200):
        m.step(0.1)
        max_alt = max(max_alt, m.rel_alt_m)
    assert max_alt == pytest.approx(20.0, abs=0.05)
    assert not m.armed and not m.in_air and math.hypot(*m.pos[:2]) < 0.1


def test_auto_disarm_after_arming_without_takeoff():
    m = VehicleModel(47.0, 8.0)
    m.handle_command(mav.MAV_CMD_COMPONENT_ARM_DISARM, ARM, 0.0)
    m.step(100.0)  # simulated time does not count: a speed-up must not shorten the arm -> takeoff window
    m.check_failsafes(m.params["COM_DISARM_PRFLT"] - 1)
    assert m.armed
    m.check_failsafes(m.params["COM_DISARM_PRFLT"] + 1)
    assert not m.armed


def test_offboard_needs_fresh_setpoints_and_loss_triggers_hold():
    m = airborne()
    assert (
        m.handle_command(mav.MAV_CMD_DO_SET_MODE, set_mode_params("OFFBOARD"), 100.0) == mav.MAV_RESULT_DENIED
    )
    m.position_target(mav.MAV_FRAME_LOCAL_NED, 0x9F8, (20.0, 0.0, -10.0), (0, 0, 0), 0.0, 100.0)
    assert (
        m.handle_command(mav.MAV_CMD_DO_SET_MODE, set_mode_params("OFFBOARD"), 100.1)
        == mav.MAV_RESULT_ACCEPTED
    )
    m.step(20.0)
    assert m.pos[0] == pytest.approx(20.0, abs=0.05)
    m.check_failsafes(100.5)
    assert m.mode == "OFFBOARD"
    m.check_failsafes(100.0 + m.params["COM_OF_LOSS_T"] + 0.1)
    assert m.mode == "HOLD"


def test_link_loss_triggers_rtl_only_in_flight():
    m = airborne()
    m.gcs_heartbeat(0.0)
    m.check_failsafes(m.params["COM_DL_LOSS_T"] - 1)
    assert m.mode == "HOLD"
    m.check_failsafes(m.params["COM_DL_LOSS_T"] + 1)
    # RTL started over home: PX4 lands where it is (recorded, scenario A)
    assert m.mode == "LAND" and any(t == "Landing at current position" for _, t in m.texts)
    ground = VehicleModel(47.0, 8.0)
    ground.gcs_heartbeat(0.0)
    ground.check_failsafes(100.0)
    assert ground.mode == "HOLD"


def test_battery_drains_while_armed_and_warns():
    m = airborne()
    start = m.battery_pct
    m.faults.battery_drain_pct_per_s = 1.0
    m.step(10.0)
    assert m.battery_pct == pytest.approx(start - 10.0, abs=0.01)
    m.battery_pct = 16.0
    m.step(2.0)
    m.check_failsafes(0.0)
    assert [t for _, t in m.texts if "battery" in t.lower() or "Failsafe" in t] == [
        "Low battery level",
        "Failsafe activated",
    ]  # PX4 v1.15's words at BAT_LOW_THR (recorded, C3)
    assert m.mode == "HOLD"  # COM_LOW_BAT_ACT 2 acts only at the critical level


def test_geodesy_roundtrip():
    m = VehicleModel(47.397742, 8.545594, 488.0)
    lat, lon, alt = m.ned_to_global(np.array([123.0, -45.0, -10.0]))
    assert alt == pytest.approx(498.0)
    assert m.global_to_ne(lat, lon) == pytest.approx((123.0, -45.0), abs=1e-6)


def test_parse_home():
    assert parse_home("47.1,8.2") == (47.1, 8.2, 488.0)
    assert parse_home("47.1,8.2,500") == (47.1, 8.2, 500.0)
    for bad in ("47.1", "x,y", "95,8", "1,2,3,4"):
        with pytest.raises(UserError):
            parse_home(bad)


def _read_until(proc: subprocess.Popen, marker: str, timeout_s: float) -> str:
    import select

    seen, deadline = "", time.monotonic() + timeout_s
    while marker not in seen:
        ready, _, _ = select.select([proc.stdout], [], [], max(0.0, deadline - time.monotonic()))
        assert ready, f"no {marker!r} from {proc.args} within {timeout_s} s; got {seen!r}"
        line = proc.stdout.readline()
        assert line, f"{proc.args} exited early: {seen!r}"
        seen += line
    return seen


@pytest.mark.mavlink
@pytest.mark.timeout(30)
def test_cli_runs_and_stops_cleanly_on_ctrl_c():
    cmd = [sys.executable, "-m", "onboard.cli", "sitl-lite", "--port", str(free_udp_port()), "--speedup", "3"]
    # A terminal's Ctrl-C: the child gets SIGINT's default disposition even when this test runs
    # under a non-interactive shell's background job (which starts with SIGINT ignored, and
    # Python then never installs its KeyboardInterrupt handler).
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        # Ctrl-C once it is up (banner and first status line), not after a fixed time.
        seen = _read_until(proc, "HOLD", 20.0)  # the banner, then the first status line
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
        out = seen + out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out
    assert "PX4-compatible vehicle" in out and "HOLD" in out and "stopping" in out


def test_cli_json_status_with_home_at_the_demo_start():
    """--json: one JSON object a line for scripts; --mission demo puts home at the demo's start cell."""
    import json

    from onboard.config import load_mission
    from onboard.core.grid import GeoBounds, GeoGrid
    from onboard.runtime.cli import DEMO_MISSION_FILE

    port = free_udp_port()
    cmd = [
        sys.executable,
        "-m",
        "onboard.cli",
        "sitl-lite",
        "--port",
        str(port),
        "--mission",
        "demo",
        "--json",
    ]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        seen = _read_until(proc, '"status"', 30.0)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    records = [json.loads(line) for line in (seen + out).splitlines() if line.startswith("{")]
    assert (
        proc.returncode == 0
        and [r["event"] for r in records][0] == "start"
        and records[-1] == {"event": "stop"}
    )
    start, status = records[0], next(r for r in records if r["event"] == "status")
    assert start["url"] == f"udpin://127.0.0.1:{port}" and status["mode"] == "HOLD" and not status["armed"]
    cfg = load_mission(DEMO_MISSION_FILE)
    grid = GeoGrid(GeoBounds(**cfg.area.bounds))
    assert grid.distance_m(tuple(start["home"][:2]), grid.cell_to_latlon(cfg.start_cell)) < 0.01
    assert grid.distance_m((status["lat"], status["lon"]), tuple(start["home"][:2])) < 0.01


def test_cli_rejects_bad_options():
    from onboard.cli import main

    assert main(["sitl-lite", "--refuse", "fly-away"]) == 2
    assert main(["sitl-lite", "--drop", "1.5"]) == 2
