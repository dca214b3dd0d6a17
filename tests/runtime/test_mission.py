"""The mission loop end to end on SimVehicle with fakes: TTA application and fallbacks, safety
reactions, outputs."""

from __future__ import annotations

import asyncio
import json
import time

import numpy as np
import pytest

from onboard.runtime.map_render import HEADER_PX, PANEL_PX
from onboard.runtime.mission import MissionAbort, MissionRunner
from onboard.runtime.outputs import mission_summary, write_outputs
from onboard.vehicle.base import GeoPoint
from onboard.vehicle.sim_vehicle import SimVehicleParams
from tests.fakes.mission import BOUNDS, FakeTTA, FaultyPlanner, at_step, blob_map, make_parts, mission_cfg


def events(runner) -> list[dict]:
    return [json.loads(line) for line in (runner.out / "events.jsonl").read_text().splitlines()]


def run(runner, *extra):
    async def main():
        results = await asyncio.gather(runner.run(), *extra)
        return mission_summary(results[0])

    return asyncio.run(main())


def assert_landed_home(runner):
    tel = runner.vehicle.telemetry()
    assert not tel.armed and not tel.in_air
    assert runner.grid.distance_m((tel.position.lat, tel.position.lon), (tel.home.lat, tel.home.lon)) < 1.0


def test_mission_flies_budget_applies_tta_and_writes_outputs(tmp_path):
    cfg = mission_cfg(tmp_path)
    tta = FakeTTA()
    runner = MissionRunner(make_parts(cfg, speedup=2000, tta=tta, period_steps=5), cfg.output_dir)
    summary = run(runner)
    assert summary["end_reason"] == "budget_end" and summary["steps"] == 40
    assert_landed_home(runner)
    assert summary["tta_updates_applied"] >= 3 and summary["tta_fallbacks"] == 0
    # every update got all samples so far: one per trajectory entry, start included
    assert all(n == step + 1 for step, n in tta.calls)
    ev = events(runner)
    kinds = [e["event"] for e in ev]
    assert kinds.count("step") == 41 and kinds.count("tta_applied") == summary["tta_updates_applied"]
    applied = [e for e in ev if e["event"] == "tta_applied"]
    assert [e["applied_step"] for e in applied] == runner.map_versions[1:]  # each logged map is the one flown
    assert sorted(p.name for p in (runner.out / "maps").iterdir()) == [
        f"map_{v:04d}.npy" for v in runner.map_versions
    ]
    np.testing.assert_allclose(runner.current_map, blob_map(centre=(15.0, 15.0)))
    assert summary["found_pct"] == pytest.approx(100.0 * summary["targets_detected"] / 5)
    assert summary["distance_m"] > 40 * 100 and summary["flight_time_s"] > 0
    for key in (
        "mission",
        "planner",
        "budget",
        "tta",
        "found_pct",
        "steps_to_first_target",
        "explored_pct",
        "rmse_first",
        "rmse_mid",
        "rmse_last",
        "wall_s",
        "flight_time_s",
        "distance_m",
        "tta_updates_applied",
        "tta_fallbacks",
        "loop_lag_max_ms",
    ):
        assert key in summary
    from onboard.core.metrics import BENCH_KEYS

    assert tuple(summary["bench"]) == BENCH_KEYS and summary["bench"]["found_pct"] == summary["found_pct"]
    assert "found_pct_bot5" not in summary and summary["bench"]["found_pct_bot5"] is None  # one episode
    paths = write_outputs(runner.result(), summary)
    for p in paths.values():
        assert p.exists() and p.stat().st_size > 0
    geo = json.loads(paths["geojson"].read_text())
    kinds = {f["properties"]["kind"] for f in geo["features"]}
    assert {"search_area", "geofence", "track", "detection"} <= kinds
    from PIL import Image

    with Image.open(paths["gif"]) as gif:
        assert gif.n_frames > 10 and gif.size == (512 + PANEL_PX, HEADER_PX + 512)  # map, legend, header


def test_a_map_pair_flies_its_flown_map_and_records_its_estimate(tmp_path):
    """The union flight rule in the flight: the planner (and maps/map_NNNN.npy, which resume
    replays) gets the map flown; maps/estimate_NNNN.npy keeps the estimate behind it."""
    cfg = mission_cfg(tmp_path)
    runner = MissionRunner(
        make_parts(cfg, speedup=2000, tta=FakeTTA(mode="pair"), period_steps=5), cfg.output_dir
    )
    summary = run(runner)
    assert summary["end_reason"] == "budget_end" and summary["tta_updates_applied"] >= 3
    maps = runner.out / "maps"
    applied = runner.map_versions[1:]
    assert sorted(p.name for p in maps.glob("estimate_*.npy")) == [f"estimate_{v:04d}.npy" for v in applied]
    np.testing.assert_allclose(runner.current_map, blob_map(centre=(15.0, 15.0)))
    for v in applied:
        np.testing.assert_allclose(np.load(maps / f"map_{v:04d}.npy"), blob_map(centre=(15.0, 15.0)))
        np.testing.assert_allclose(np.load(maps / f"estimate_{v:04d}.npy"), blob_map(centre=(4.0, 4.0)))


def test_found_targets_match_the_reference_sensor(tmp_path):
    """Fusion of the simulated sensor's detections counts exactly what the reference rule finds."""
    cfg = mission_cfg(tmp_path, tta={"enabled": False})
    runner = MissionRunner(make_parts(cfg), cfg.output_dir)
    summary = run(runner)
    from onboard.core.episode import EpisodeState

    state = EpisodeState(targets=runner.p.gt_targets, start=runner.p.start_cell, budget=cfg.budget)
    for cell in runner.state.trajectory[1:]:
        state.step(cell)
    assert runner.counts == state.new_per_step
    assert summary["targets_detected"] == len(state.found)
    assert summary["found_pct"] == pytest.approx(100.0 * len(state.found) / len(runner.p.gt_targets))


@pytest.mark.parametrize(
    ("mode", "delay_s", "deadline_s", "reason"),
    [("ok", 0.4, 0.05, "deadline"), ("raise", 0.001, 2.0, "error"), ("nan", 0.001, 2.0, "guard")],
)
def test_tta_fallback_keeps_the_last_corrected_map(tmp_path, mode, delay_s, deadline_s, reason):
    cfg = mission_cfg(tmp_path, budget=30)
    tta = FakeTTA(mode=mode, delay_s=delay_s)
    parts = make_parts(cfg, speedup=300, tta=tta, period_steps=5, deadline_s=deadline_s)
    runner = MissionRunner(parts, cfg.output_dir)
    summary = run(runner)
    assert summary["end_reason"] == "budget_end"
    assert summary["tta_updates_applied"] == 0
    assert summary["tta_fallbacks"] >= 1 and set(summary["tta_fallback_reasons"]) == {reason}
    assert runner.map_versions == [0]
    np.testing.assert_array_equal(runner.current_map, blob_map())
    fb = [e for e in events(runner) if e["event"] == "tta_fallback"]
    assert fb and all(e["reason"] == reason for e in fb)
    if reason == "deadline":
        assert all(e["latency_s"] >= deadline_s for e in fb)


def test_low_battery_returns_to_launch(tmp_path):
    # Reserve 50 % of a 10-minute battery: the return home (under 3 min) ends above PX4's low level.
    # The battery is worse than the mission's 25 min: the pre-flight energy check cannot know (off).
    cfg = mission_cfg(tmp_path, safety={"battery_reserve_pct": 50.0}, flight={"energy_check": "off"})
    runner = MissionRunner(
        make_parts(cfg, vehicle_params=SimVehicleParams(endurance_min=10.0)), cfg.output_dir
    )
    summary = run(runner)
    assert summary["end_reason"] == "low_battery" and summary["steps"] < cfg.budget
    ev = events(runner)
    assert any(e["event"] == "safety" and e["reason"] == "low_battery" for e in ev)
    cmds = [c for _, c in runner.vehicle.commands]
    assert cmds[-1] == "return_to_launch" and "hold" not in cmds  # straight home, no hold first
    assert_landed_home(runner)


def test_geofence_breach_holds_then_returns(tmp_path):
    cfg = mission_cfg(tmp_path, safety={"geofence_margin_m": 50.0})
    runner = MissionRunner(make_parts(cfg), cfg.output_dir)
    summary = run(runner, at_step(runner, 5, lambda: runner.vehicle.drift(east_m=2500.0, north_m=0.0)))
    assert summary["end_reason"] == "geofence_breach"
    cmds = [c for _, c in runner.vehicle.commands]
    assert cmds[-2:] == ["hold", "return_to_launch"]
    assert_landed_home(runner)


def test_no_command_outside_the_fence_or_above_the_altitude_limit(tmp_path):
    cfg = mission_cfg(tmp_path, safety={"geofence_margin_m": 30.0, "max_altitude_m": 100.0})
    runner = MissionRunner(make_parts(cfg), cfg.output_dir)

    async def attempt(point):
        n_before = len(runner.vehicle.commands)
        with pytest.raises(MissionAbort) as info:
            await runner.ops.goto(point)
        assert len(runner.vehicle.commands) == n_before  # nothing was sent
        return info.value.reason

    async def main():
        async with runner.vehicle:
            await runner.vehicle.arm()
            await runner.vehicle.takeoff(60.0)
            lat_out = BOUNDS.max_lat + 100.0 / 111_320.0  # 100 m north of the area: outside the 30 m margin
            return [
                await attempt(GeoPoint(lat_out, BOUNDS.centre[1], 60.0)),
                await attempt(GeoPoint(*BOUNDS.centre, 101.0)),
            ]

    assert asyncio.run(main()) == ["geofence_block", "geofence_block"]
    lat_in = BOUNDS.max_lat + 20.0 / 111_320.0  # inside the margin: allowed
    assert runner.fence.violation(GeoPoint(lat_in, BOUNDS.centre[1], 60.0)) is None


def test_link_loss_holds_then_returns_when_the_link_is_back(tmp_path):
    cfg = mission_cfg(tmp_path, safety={"link_timeout_s": 3.0, "hold_before_rtl_s": 2.0})
    # A finite speed-up: the link is down for 40 simulated seconds, paced against the wall-time watchdog.
    runner = MissionRunner(make_parts(cfg, speedup=100), cfg.output_dir)
    summary = run(runner, at_step(runner, 6, lambda: runner.vehicle.fail_link(40.0)))
    assert summary["end_reason"] == "link_lost" and summary["steps"] < cfg.budget
    ev = events(runner)
    failed = [e["command"] for e in ev if e["event"] == "command_failed"]
    assert failed[0] == "hold" and "return_to_launch" in failed  # tried while the link was down
    assert any(e["event"] == "return_to_launch" for e in ev)
    assert_landed_home(runner)


def test_planner_stall_holds_then_returns(tmp_path):
    cfg = mission_cfg(tmp_path, safety={"planner_stall_s": 0.2})
    from onboard.planners import make_planner

    planner = FaultyPlanner(make_planner("is"), at=4, fault=lambda: time.sleep(1.0))
    runner = MissionRunner(make_parts(cfg, planner=planner, speedup=100), cfg.output_dir)
    summary = run(runner)
    assert summary["end_reason"] == "planner_stall" and summary["steps"] == 4
    cmds = [c for _, c in runner.vehicle.commands]
    assert cmds[-2:] == ["hold", "return_to_launch"]
    assert_landed_home(runner)


def test_planner_invalid_move_counts_as_stall(tmp_path):
    cfg = mission_cfg(tmp_path)

    class Jumper(FaultyPlanner):
        def next_cell(self, state):
            return (0, 0) if state.steps_taken == 3 else self.inner.next_cell(state)

    from onboard.planners import make_planner

    runner = MissionRunner(make_parts(cfg, planner=Jumper(make_planner("is"), 0, None)), cfg.output_dir)
    summary = run(runner)
    assert summary["end_reason"] == "planner_stall" and summary["steps"] == 3
    assert_landed_home(runner)


def test_preflight_failure_ends_cleanly_on_the_ground(tmp_path):
    cfg = mission_cfg(tmp_path)
    runner = MissionRunner(make_parts(cfg), cfg.output_dir)
    runner.vehicle.set_battery(0.0)  # wait_ready refuses
    summary = run(runner)
    assert summary["end_reason"] == "preflight_failed" and "battery empty" in summary["end_detail"]
    assert summary["steps"] == 0 and runner.vehicle.commands == []  # nothing was commanded
    paths = write_outputs(runner.result(), summary)
    assert json.loads(paths["summary"].read_text())["end_reason"] == "preflight_failed"


def test_external_detector_over_udp_garbage_is_counted_never_fatal(tmp_path):
    import socket

    from onboard.perception.udp_source import UdpDetectionSource

    cfg = mission_cfg(tmp_path, detections={"source": "udp", "udp_port": 14600, "min_confidence": 0.6})
    parts = make_parts(cfg)
    parts.source = UdpDetectionSource(port=0, camera=cfg.detections.camera)
    runner = MissionRunner(parts, cfg.output_dir)
    lat, lon = runner.grid.cell_to_latlon((12, 13))
    good = json.dumps({"t": 1.0, "conf": 0.9, "lat": lat, "lon": lon})
    lines = [
        good,
        good,
        "{not json",
        json.dumps({"t": 1, "conf": 0.3, "lat": lat, "lon": lon}),
        json.dumps({"t": 1, "conf": 0.9, "lat": BOUNDS.max_lat + 0.1, "lon": lon}),
        '{"t": 1, "conf": 0.9}',
    ]

    def send():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto("\n".join(lines).encode(), ("127.0.0.1", parts.source.port))

    async def detector():
        await at_step(runner, 3, send)

    summary = run(runner, detector())
    assert summary["end_reason"] == "budget_end" and summary["steps"] == cfg.budget
    assert summary["targets_detected"] == 1 and summary["detector_garbage_lines"] == 2
    assert summary["fusion"]["duplicates"] == 1 and summary["fusion"]["low_confidence"] == 1
    assert summary["fusion"]["outside_area"] == 1
    assert sum(runner.counts) == 1


def test_unexpected_error_in_flight_brings_the_vehicle_back(tmp_path):
    cfg = mission_cfg(tmp_path)
    runner = MissionRunner(make_parts(cfg), cfg.output_dir)

    async def broken_collect(telemetry):
        if runner.state.steps_taken >= 4:
            raise KeyError("detector state corrupted")
        return []

    runner.p.source.collect = broken_collect
    summary = run(runner)
    assert summary["end_reason"] == "runtime_error" and "KeyError" in summary["end_detail"]
    assert any(e["event"] == "runtime_error" and "Traceback" in e["traceback"] for e in events(runner))
    assert_landed_home(runner)


def test_vehicle_not_following_commands_times_out_then_returns(tmp_path):
    cfg = mission_cfg(tmp_path, flight={"arrival_timeout_s": 20.0})
    runner = MissionRunner(make_parts(cfg, speedup=200), cfg.output_dir)
    real_goto = runner.vehicle.goto

    async def stuck_goto(target, speed):
        if runner.state.steps_taken < 3:
            await real_goto(target, speed)  # later commands are acknowledged but not flown

    runner.vehicle.goto = stuck_goto
    summary = run(runner)
    assert summary["end_reason"] == "arrival_timeout" and summary["steps"] == 3
    assert_landed_home(runner)


class SlowPlanner(FaultyPlanner):
    """A real planner that takes `delay_s` real seconds over every move (a slow companion computer)."""

    def __init__(self, inner, delay_s: float) -> None:
        super().__init__(inner, at=-1, fault=lambda: None)
        self.delay_s = delay_s

    def next_cell(self, state):
        time.sleep(self.delay_s)
        return self.inner.next_cell(state)


def test_planner_compute_costs_no_simulated_time_on_the_discrete_event_clock(tmp_path):
    """On SimClock(inf) the planner's real seconds do not become simulated hover: a mission whose
    planner takes 40 ms per move flies the same path in the same simulated time, and ends the same
    way, as with an instant planner (the old clock drained the battery while the thread worked)."""
    from onboard.planners import make_planner

    flown = []
    for sub, delay in (("instant", 0.0), ("slow", 0.04)):
        (tmp_path / sub).mkdir()
        cfg = mission_cfg(tmp_path / sub, budget=20, tta={"enabled": False})
        planner = SlowPlanner(make_planner(cfg.planner), delay)
        runner = MissionRunner(make_parts(cfg, planner=planner), cfg.output_dir)
        summary = run(runner)
        flown.append((summary["end_reason"], list(runner.state.trajectory), summary["flight_time_s"]))
    (reason_0, path_0, t_0), (reason_1, path_1, t_1) = flown
    assert reason_0 == reason_1 == "budget_end" and path_1 == path_0
    assert t_1 == pytest.approx(t_0, abs=1.0)
