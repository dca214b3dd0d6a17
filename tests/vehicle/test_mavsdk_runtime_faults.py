"""Faults at the runtime level: the mission loop with its real parts (SynthAVS scenario, compact
bundle, real TTA) flies MavsdkVehicle (real mavsdk) against sitl-lite on 127.0.0.1 while the vehicle
misbehaves at run time. What is checked on the wire comes from sitl-lite's own command log.

Some flights are shared (module fixtures) by two tests: what MavsdkVehicle guarantees on the wire,
and how the runtime reacts and reports.
"""

from __future__ import annotations

import asyncio
import math
import time

import pytest
from pymavlink.dialects.v20 import common as mav

from onboard.runtime.outputs import write_outputs
from onboard.vehicle.base import VehicleLinkLost, VehicleModeTakeover
from tests.vehicle.conftest import sitl_starter, udp_port_is_free
from tests.vehicle.mavsdk_mission import adapter_threads, at_step, fly, prepare

pytestmark = [pytest.mark.mavlink, pytest.mark.timeout(90)]

ARM = mav.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mav.MAV_CMD_DO_SET_MODE
FLIGHT_COMMANDS = {
    ARM,
    SET_MODE,
    mav.MAV_CMD_DO_REPOSITION,
    mav.MAV_CMD_NAV_LAND,
    mav.MAV_CMD_NAV_TAKEOFF,
    mav.MAV_CMD_DO_CHANGE_SPEED,
}


def commands_after(sitl, wall_t: float) -> list[int]:
    """Flight commands (MAV_CMD ids) the vehicle received after monotonic time `wall_t`."""
    return [cmd for t, cmd, _ in sitl.commands() if t > wall_t and cmd in FLIGHT_COMMANDS]


async def when(flight, predicate) -> float | None:
    """Monotonic time at which `predicate()` first held during the mission (None: it never did)."""
    while not predicate():
        if flight.runner.finished:
            return None
        await asyncio.sleep(0.005)
    return time.monotonic()


def assert_clean_end(f, summary: dict) -> None:
    """No crash, everything recorded, outputs written, MAVSDK's socket and tasks released."""
    assert summary["end_detail"] and "\n" not in summary["end_detail"]
    kinds = f.kinds()
    assert kinds[0] == "mission_start" and kinds[-1] == "mission_end"
    assert kinds.count("step") == len(f.runner.counts) == summary["steps"] + (1 if f.runner.counts else 0)
    paths = write_outputs(f.runner.result(), summary)
    written = paths.values() if f.runner.counts else (paths["summary"], paths["events"])  # no map: no frames
    assert all(p.stat().st_size > 0 for p in written)
    assert udp_port_is_free(f.port), "MAVSDK kept the vehicle's UDP port"
    assert f.vehicle._mavsdk is None and f.vehicle._tasks == [] and adapter_threads() == []


def hovering_at_a_cell(f) -> None:
    """The vehicle holds where the mission left it: in HOLD at altitude, still, over a cell centre."""
    grid, sitl = f.parts.grid, f.sitl
    a = sitl.state()
    time.sleep(0.3)  # 6 simulated seconds
    b = sitl.state()
    assert b.armed and b.in_air and b.mode == "HOLD", b
    assert b.rel_alt_m == pytest.approx(f.runner.cfg.flight.altitude_m, abs=1.0)
    assert grid.distance_m((a.lat, a.lon), (b.lat, b.lon)) < 0.5 and b.speed_m_s < 0.5
    from onboard.core.grid import nearest_cell

    cell = nearest_cell(*grid.latlon_to_pixel(b.lat, b.lon))
    assert grid.distance_m((b.lat, b.lon), grid.cell_to_latlon(cell)) < f.runner.cfg.flight.arrival_radius_m


def test_heartbeats_stop_mid_mission_runtime_stops_commanding_and_reports(tmp_path, sitl_factory):
    f = prepare(tmp_path, sitl_factory, budget=40)
    seen = {}

    async def fault():
        seen["stopped"] = await at_step(f, 3, f.sitl.stop_heartbeats)
        seen["reported"] = await when(f, lambda: f.runner.end_reason is not None)

    summary = fly(f, fault())
    assert summary["end_reason"] == "link_lost" and 3 <= summary["steps"] < 40, summary
    # the telemetry watch or the next goto, whichever notices first
    assert "no connection" in summary["end_detail"] or "no heartbeat" in summary["end_detail"]
    assert seen["reported"] is not None and seen["reported"] - seen["stopped"] < 6.0  # MAVSDK: 3 s timeout
    assert commands_after(f.sitl, seen["reported"]) == []  # nothing sent once the link was declared lost
    ev = f.events()
    i = next(i for i, e in enumerate(ev) if e["event"] == "safety_reaction")
    assert ev[i]["reason"] == "link_lost" and "step" not in [e["event"] for e in ev[i:]]
    assert any(e["event"] == "rtl_not_delivered" for e in ev)  # reported, PX4's failsafe is in charge
    assert isinstance(f.vehicle.fault, VehicleLinkLost)
    hovering_at_a_cell(f)
    assert_clean_end(f, summary)


def test_heartbeats_back_after_loss_runtime_brings_the_vehicle_home(tmp_path, sitl_factory):
    """The runtime keeps re-sending RTL while the link is down; MavsdkVehicle lets it through once
    heartbeats are back (for link_settle_s) and PX4 is still in the mode we commanded."""
    f = prepare(tmp_path, sitl_factory, budget=40, speedup=10.0)  # RTL re-sent for 60 clock s = 6 wall s
    seen = {}

    async def fault():
        seen["stopped"] = await at_step(f, 3, f.sitl.stop_heartbeats)
        seen["reported"] = await when(f, lambda: f.runner.end_reason is not None)
        await asyncio.sleep(0.5)
        seen["quiet"] = commands_after(f.sitl, seen["reported"])
        seen["state"] = f.sitl.state()
        f.sitl.stop_heartbeats(False)
        seen["resumed"] = time.monotonic()

    summary = fly(f, fault())
    assert summary["end_reason"] == "link_lost"
    assert seen["quiet"] == [] and seen["state"].mode == "HOLD" and seen["state"].in_air
    assert commands_after(f.sitl, seen["resumed"]) == [SET_MODE]  # RTL; no goto, no hold
    kinds = f.kinds()
    assert "rtl_not_delivered" not in kinds
    assert kinds.index("safety_reaction") < kinds.index("return_to_launch") < kinds.index("landed")
    st = f.sitl.state()
    assert not st.armed and not st.in_air
    assert f.parts.grid.distance_m((st.lat, st.lon), st.home[:2]) < 1.0
    assert_clean_end(f, summary)


def test_gps_unhealthy_mission_does_not_start(tmp_path, sitl_factory):
    f = prepare(tmp_path, sitl_factory, flight={"ready_timeout_s": 2.0})
    f.sitl.set_gps_healthy(False)
    summary = fly(f)
    assert summary["end_reason"] == "preflight_failed" and summary["steps"] == 0
    assert "no global position (GPS unhealthy)" in summary["end_detail"]
    assert commands_after(f.sitl, 0.0) == []  # never armed, nothing commanded
    st = f.sitl.state()
    assert not st.armed and not st.in_air
    assert f.sitl.fence_polygons() == []  # not even the geofence: the vehicle was never ready
    assert_clean_end(f, summary)


def test_battery_below_reserve_mid_mission_returns_to_launch(tmp_path, sitl_factory):
    f = prepare(tmp_path, sitl_factory, budget=40, safety={"battery_reserve_pct": 30.0})
    seen = {}

    async def fault():
        seen["drained"] = await at_step(f, 3, lambda: f.sitl.set_battery(25.0))

    summary = fly(f, fault())
    assert summary["end_reason"] == "low_battery" and 3 <= summary["steps"] < 40, summary
    assert "below reserve 30" in summary["end_detail"] and summary["min_battery_pct"] <= 25.0
    # straight home: the leg under way may still be commanded before the next BATTERY_STATUS (2 Hz),
    # then one mode command (RTL) - no hold first - and nothing after it
    cmds = commands_after(f.sitl, seen["drained"])
    assert cmds[-1] == SET_MODE and cmds.count(SET_MODE) == 1, cmds
    kinds = f.kinds()
    assert kinds.index("safety") < kinds.index("return_to_launch") < kinds.index("landed")
    assert "command_failed" not in kinds
    st = f.sitl.state()
    assert not st.armed and not st.in_air
    assert f.parts.grid.distance_m((st.lat, st.lon), st.home[:2]) < 1.0
    assert f.vehicle.fault is None
    assert_clean_end(f, summary)


# ----- one flight, two tests: the vehicle side and the runtime side -----


@pytest.fixture(scope="module")
def module_sitl():
    """A sitl_factory for module-scoped flights (each vehicle stopped at module end)."""
    started, start = sitl_starter()
    yield start
    for sitl in started:
        sitl.stop()


@pytest.fixture(scope="module")
def refused_takeoff(tmp_path_factory, module_sitl):
    f = prepare(tmp_path_factory.mktemp("refused"), module_sitl)
    f.sitl.refuse_command("takeoff")
    t0 = time.monotonic()
    summary = fly(f)
    return f, summary, time.monotonic() - t0


def test_refused_takeoff_clear_error_no_crash_nothing_lost(refused_takeoff):
    f, summary, _ = refused_takeoff
    assert summary["end_reason"] == "preflight_failed" and summary["steps"] == 0
    # one line naming the refused command and MAVLink's result (then the vehicle's last STATUSTEXT, which
    # may be the refusal or still the arming message: it travels separately from the ack)
    assert summary["end_detail"].startswith("takeoff refused by the vehicle: COMMAND_DENIED")
    assert not f.sitl.state().in_air
    assert f.vehicle.fault is None
    assert_clean_end(f, summary)


def test_refused_takeoff_ground_reaction_is_disarm_not_rtl(refused_takeoff):
    """Armed on the ground after the refusal: the runtime disarms, and sends no hold / RTL."""
    f, summary, _ = refused_takeoff
    kinds = f.kinds()
    assert "rtl_not_delivered" not in kinds and "command_failed" not in kinds
    cmds = [cmd for _, cmd, _ in f.sitl.commands()]  # in the order the vehicle answered them
    last_takeoff = max(i for i, cmd in enumerate(cmds) if cmd == mav.MAV_CMD_NAV_TAKEOFF)
    assert [c for c in cmds[last_takeoff + 1 :] if c in FLIGHT_COMMANDS] == [ARM]  # the disarm, nothing else
    assert not f.sitl.state().armed


@pytest.fixture(scope="module")
def pilot_takeover(tmp_path_factory, module_sitl):
    f = prepare(tmp_path_factory.mktemp("takeover"), module_sitl, budget=40)
    seen = {}

    def moving() -> bool:  # mid-leg: the runtime is waiting for arrival, not about to send a goto
        st = f.sitl.state()
        to_go = math.dist(st.ned_m[:2], st.target_ned_m[:2])
        return f.runner.state.steps_taken >= 3 and st.speed_m_s > 4.0 and to_go > 40.0

    async def pilot():
        await when(f, moving)
        f.sitl.set_mode("POSCTL")
        seen["switched"] = time.monotonic()
        seen["seen"] = await when(f, lambda: f.vehicle.fault is not None)

    summary = fly(f, pilot())
    return f, summary, seen


def test_mode_switch_by_pilot_runtime_stops_commanding(pilot_takeover):
    f, summary, seen = pilot_takeover
    assert seen["seen"] is not None and seen["seen"] - seen["switched"] < 2.0  # next heartbeat (2 Hz)
    assert isinstance(f.vehicle.fault, VehicleModeTakeover) and "POSCTL" in str(f.vehicle.fault)
    assert commands_after(f.sitl, seen["seen"]) == []  # the pilot keeps the vehicle
    st = f.sitl.state()
    assert st.mode == "POSCTL" and st.armed and st.in_air
    assert summary["end_reason"] != "budget_end" and summary["steps"] < 40
    assert_clean_end(f, summary)


def test_mode_switch_by_pilot_runtime_yields_and_reports_promptly(pilot_takeover):
    """The runtime trips on the vehicle's takeover fault within the leg and yields: no hold, no RTL."""
    f, summary, seen = pilot_takeover
    assert summary["end_reason"] == "mode_takeover" and "POSCTL" in summary["end_detail"]
    ev = f.events()
    assert not any(e["event"] in ("command_failed", "rtl_not_delivered") for e in ev)
    react = next(e for e in ev if e["event"] == "safety_reaction")
    fault = next(e for e in ev if e["event"] == "step" and e["step"] == summary["steps"])
    assert react["t"] - fault["t"] < 30.0  # within the leg, not after the arrival timeout
