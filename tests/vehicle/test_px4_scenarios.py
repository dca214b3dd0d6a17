"""The recorded PX4 v1.15 scenarios (../shared/data/px4-v1.15-sih, README), replayed on sitl-lite
with the runtime's real parts through real MAVSDK, asserting the runtime's fixed reaction (not
the buggy one recorded there). C2 (a pilot switch mid-leg) is test_mavsdk_runtime_faults.py's
pilot-takeover test.

One flight runs at speed-up 1 with legs longer than every timeout (the watchdog's 5 s): a 37 s
leg, then a leg whose event loop freezes for 6 s (B). The others fly at 20x on one time base
(the runtime's clock at sitl-lite's speed-up).
"""

from __future__ import annotations

import asyncio
import json
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mav

from onboard.clock import SimClock
from onboard.config import load_profile, parse_mission
from onboard.core.episode import EpisodeState
from onboard.planners import make_planner
from onboard.runtime.assemble import build_parts
from onboard.runtime.mission import MissionRunner
from onboard.runtime.outputs import mission_summary
from onboard.runtime.recorder import read_checkpoint
from onboard.vehicle.mavsdk_vehicle import MavsdkVehicle, MavsdkVehicleConfig
from tests.vehicle.conftest import free_udp_port
from tests.vehicle.mavsdk_mission import HOME_AMSL_M, at_step, fly, mission_dict, prepare

pytestmark = [pytest.mark.mavlink, pytest.mark.timeout(150)]

ARM, TAKEOFF, LAND = mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_NAV_LAND
SET_MODE, REPOSITION = mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_DO_REPOSITION
FLIGHT_COMMANDS = {ARM, TAKEOFF, LAND, SET_MODE, REPOSITION, mav.MAV_CMD_DO_CHANGE_SPEED}
REAL_TIME = {"altitude_m": 5.0, "ready_timeout_s": 20.0, "arrival_timeout_s": 30.0}
LOW_RTL = {"params": {"RTL_RETURN_ALT": 5.0}}  # real-time flights return at their 5 m: shorter tests


def sent(sitl, cmd: int, after: float = 0.0) -> int:
    return sum(1 for t, c, _ in sitl.commands() if c == cmd and t > after)


async def sensed(runner, n: int) -> None:
    """Until the mission has sensed n cells (n=1: the start cell, before the first move)."""
    while len(runner.counts) < n:
        await asyncio.sleep(0.005)


def landed_home(f) -> None:
    st = f.sitl.state()
    assert not st.armed and not st.in_air, st
    assert f.parts.grid.distance_m((st.lat, st.lon), st.home[:2]) < 1.0


def test_A_far_area_refuses_to_arm_naming_the_distance(tmp_path, sitl_factory):
    """A: PX4's home thousands of km from the area. Recorded: armed, took off, commanded the far
    reposition. Now: refused before arming, nothing armed, one line naming the distance."""
    f = prepare(tmp_path, sitl_factory, sitl_kwargs={"home": (45.4671, -73.7578, HOME_AMSL_M)})
    summary = fly(f)
    assert summary["end_reason"] == "preflight_refused"
    assert "km from the search area" in summary["end_detail"] and "refusing to arm" in summary["end_detail"]
    assert "\n" not in summary["end_detail"]
    assert sent(f.sitl, ARM) == 0 and sent(f.sitl, TAKEOFF) == 0 and not f.sitl.state().armed


def test_A_fence_discarded_by_px4_refuses_take_off(tmp_path, sitl_factory):
    """PX4 drops a fence at arming ("Geofence invalid, doesn't contain Home position"): the runtime
    sees it (download + STATUSTEXT), disarms and does not take off."""
    f = prepare(tmp_path, sitl_factory)
    f.sitl.discard_fences()
    summary = fly(f)
    assert summary["end_reason"] == "preflight_refused"
    assert "Geofence invalid" in summary["end_detail"] and "refusing to take off" in summary["end_detail"]
    assert sent(f.sitl, TAKEOFF) == 0 and not f.sitl.state().armed and not f.sitl.state().in_air


def test_B_real_time_30s_leg_unwatched_then_a_frozen_loop_stops_the_vehicle(tmp_path, sitl_factory):
    """B at speed-up 1, one flight for both halves (real time is costly in CI):
    1. a 37 s leg (107 m at 3 m/s) with the 5 s watchdog armed throughout: no watchdog event, no
       lapse of the loop's promises (recorded: the watchdog fired 5 s into every such leg);
    2. 4 s into the next leg the event loop blocks for 6 s: the watchdog pins the vehicle where it is
       (HOLD alone would not stop a reposition: recorded, it flew on 10 s), the vehicle stops within
       1 s of the timeout and stays, and once the loop runs again the telemetry watch trips on the
       watchdog fault: hold, then RTL, PX4 lands at home."""
    f = prepare(
        tmp_path,
        sitl_factory,
        LOW_RTL,
        speedup=1.0,
        budget=2,
        flight={**REAL_TIME, "speed_m_s": 3.0},
        safety={"hold_before_rtl_s": 1.0},
    )
    seen: dict = {}
    sampler = threading.Thread(target=lambda: seen.setdefault("samples", _sample(f.sitl, 8.0)))

    async def freeze():
        await sensed(f.runner, 1)
        await asyncio.sleep(10.0)  # mid-way through the first, long leg
        seen["armed_mid_leg"] = f.vehicle._watchdog is not None and f.vehicle._watchdog.armed
        await sensed(f.runner, 2)
        seen["events_after_leg_1"] = f.kinds()
        await asyncio.sleep(4.0)  # ~10 m into the second leg, at cruise speed
        seen["speed_before"] = f.sitl.state().speed_m_s
        seen["t_freeze"] = time.monotonic()
        sampler.start()  # a thread watches the vehicle: the event loop is about to freeze
        time.sleep(6.0)  # the event loop is blocked: no feeding, no telemetry tasks, no commands

    summary = fly(f, freeze())
    sampler.join()
    # 1. the long leg
    steps = [e for e in f.events() if e["event"] == "step"]
    assert steps[1]["t"] - steps[0]["t"] > 30.0 and seen["armed_mid_leg"]
    assert not {"safety", "liveness_lapsed", "safety_reaction"} & set(seen["events_after_leg_1"])
    # 2. the frozen loop
    t0, samples = seen["t_freeze"], seen["samples"]
    assert seen["speed_before"] > 2.5
    pins = [t for t, c, _ in f.sitl.commands() if c == REPOSITION and t > t0]
    assert pins, "the watchdog never pinned the vehicle"
    t_fire = pins[0]
    assert 4.7 <= t_fire - t0 <= 5.5  # the 5 s timeout after the last feed (feeds every 0.25 s)
    at_fire = min(samples, key=lambda ts: abs(ts[0] - t_fire))[1]
    t_rtl = max(t for t, c, _ in f.sitl.commands() if c == SET_MODE)  # the runtime's RTL, after its hold
    stopped = [s for t, s in samples if t_fire + 1.0 <= t < t_rtl]
    assert stopped and all(s.speed_m_s < 0.75 for s in stopped)  # stopped within 1 s of the timeout
    grid = f.parts.grid
    assert all(grid.distance_m((s.lat, s.lon), (at_fire.lat, at_fire.lon)) < 2.0 for s in stopped)
    assert summary["end_reason"] == "watchdog" and "watchdog" in summary["end_detail"]
    kinds = f.kinds()
    assert kinds.index("safety_reaction") < kinds.index("return_to_launch") < kinds.index("landed")
    assert not [c for t, c, _ in f.sitl.commands() if t > t_rtl and c in FLIGHT_COMMANDS]  # nothing after RTL
    assert "RTL: land at destination" in f.sitl.texts_sent
    landed_home(f)


def _sample(sitl, seconds: float) -> list:
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        out.append((time.monotonic(), sitl.state()))
        time.sleep(0.05)
    return out


def test_B2_budget_end_rtl_lands_at_home_with_the_fence_kept(tmp_path, sitl_factory):
    """B2: budget end -> RTL -> PX4's own landing -> disarmed; the fence PX4 holds is ours."""
    f = prepare(tmp_path, sitl_factory, budget=6)
    summary = fly(f)
    assert summary["end_reason"] == "budget_end" and summary["steps"] == 6
    assert f.sitl.fence_polygons() and not any("Geofence invalid" in t for t in f.sitl.texts_sent)
    assert sent(f.sitl, LAND) == 0 and "RTL: land at destination" in f.sitl.texts_sent
    # every step sensed over its cell and slow (the sensing rule)
    for e, cell in zip(
        [e for e in f.events() if e["event"] == "step"], f.runner.state.trajectory, strict=True
    ):
        lat, lon = f.parts.grid.cell_to_latlon(cell)
        assert (
            f.parts.grid.distance_m((e["lat"], e["lon"]), (lat, lon)) <= f.runner.cfg.flight.arrival_radius_m
        )
    landed_home(f)


def _resumed(f, speedup: float):
    """A second session on the same vehicle and output directory, as `searchtta run --resume`."""
    cfg = f.runner.cfg
    url = f"udpin://127.0.0.1:{f.port}"
    parts = build_parts(cfg, load_profile(cfg.profile), vehicle=url)
    clock = SimClock(speedup=speedup) if speedup != 1.0 else parts.clock
    parts.vehicle = MavsdkVehicle(MavsdkVehicleConfig(url=url, action_timeout_s=5.0), clock=clock)
    parts.clock = clock
    return MissionRunner(parts, cfg.output_dir, checkpoint=read_checkpoint(cfg.output_dir)), parts


def _kill_at(f, step: int, after_s: float):
    async def main():
        task = asyncio.ensure_future(f.runner.run())
        await sensed(f.runner, step + 1)
        await asyncio.sleep(after_s)  # mid-leg
        task.cancel()  # like kill -9 for the vehicle: it is left where it was, in HOLD
        await asyncio.gather(task, return_exceptions=True)

    asyncio.run(main())


def test_C1_kill_mid_leg_and_resume_flies_the_unkilled_trajectory(tmp_path, sitl_factory):
    """C1: killed mid-leg at step 4, resumed: the same decisions as a run never killed (the planner's
    state is rebuilt by replaying its decisions), the watchdog armed again, landed at home."""
    budget = 10
    f = prepare(tmp_path, sitl_factory, budget=budget, tta={"enabled": False})
    _kill_at(f, 4, 0.2)
    assert f.sitl.state().in_air  # PX4 finishes the reposition and hovers
    runner, parts = _resumed(f, 20.0)
    summary = mission_summary(asyncio.run(runner.run()))
    assert summary["end_reason"] == "budget_end" and summary["sessions"] == 2
    # the run never killed: the same planner on the same map (no TTA: the map never changes)
    state = EpisodeState(targets=[], start=parts.start_cell, budget=budget)
    planner = make_planner(runner.cfg.planner)
    planner.reset(state, parts.initial_map, seed=runner.cfg.seed)
    while not state.done:
        state.step(planner.next_cell(state))
    assert runner.state.trajectory == state.trajectory
    ev = [json.loads(line) for line in (runner.out / "events.jsonl").read_text().splitlines()]
    sessions = [e for e in ev if e["event"] == "mission_start"]
    assert len(sessions) == 2 and sum(e["event"] == "watchdog_armed" for e in ev) == 2
    assert not any(e["event"] == "resume_replay_diverged" for e in ev)
    landed_home(f)


def test_R_resume_at_step_0_arms_the_watchdog_again(tmp_path, sitl_factory):
    """R: killed at step 0, resumed: the resumed session arms the watchdog (the recorded one never
    did, so its 14-18 s legs flew unwatched) and keeps it fed through its legs."""
    f = prepare(tmp_path, sitl_factory, budget=4)
    _kill_at(f, 0, 0.1)
    runner, parts = _resumed(f, 20.0)
    armed = []

    async def main():
        task = asyncio.ensure_future(runner.run())
        await sensed(runner, 3)
        armed.append(parts.vehicle._watchdog is not None and parts.vehicle._watchdog.armed)
        return mission_summary(await task)

    summary = asyncio.run(main())
    assert armed == [True] and summary["end_reason"] == "budget_end" and parts.vehicle.fault is None
    ev = [json.loads(line) for line in (runner.out / "events.jsonl").read_text().splitlines()]
    second = ev[[i for i, e in enumerate(ev) if e["event"] == "mission_start"][1] :]
    assert [e["event"] for e in second].count("watchdog_armed") == 1
    assert not any(e["event"] in ("safety", "liveness_lapsed") for e in ev)
    landed_home(f)


def test_C3_battery_failsafe_landing_hold_is_not_a_takeover(tmp_path, sitl_factory):
    """C3: the runtime returns at its reserve; PX4's low-battery failsafe during the return, then
    its post-landing Hold while still armed: no takeover reported, no LAND sent, disarmed."""
    f = prepare(tmp_path, sitl_factory, budget=40)

    def drain():  # as recorded: ~11 % left at touchdown, PX4's critical level (7 %) never reached
        f.sitl.set_battery(24.0)
        f.sitl.drain_battery(0.1)

    fault = at_step(f, 3, drain)
    summary = fly(f, fault)
    assert summary["end_reason"] == "low_battery"
    texts = f.sitl.texts_sent
    assert "Low battery level" in texts and "Failsafe activated: entering Hold for 5 seconds" in texts
    assert sent(f.sitl, LAND) == 0
    kinds = f.kinds()
    assert kinds.count("safety_reaction") == 1 and "command_failed" not in kinds and "yielded" not in kinds
    assert f.vehicle.fault is None
    landed_home(f)


def test_far_area_run_cli_exits_2_with_one_line(tmp_path, sitl_factory, capsys):
    """`searchtta run --vehicle ...` against a vehicle 7,800 km away: exit 2, one line, nothing armed."""
    from onboard.cli import main

    port = free_udp_port()
    sitl = sitl_factory(target_port=port, home=(45.4671, -73.7578, HOME_AMSL_M))
    mission = tmp_path / "m.yaml"
    data = mission_dict(tmp_path)
    mission.write_text(json.dumps(data))
    parse_mission(data, "m.yaml", tmp_path)  # valid as written
    rc = main(["run", "--mission", str(mission), "--vehicle", f"udpin://127.0.0.1:{port}", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "km from the search area" in err[0]
    assert sent(sitl, ARM) == 0
