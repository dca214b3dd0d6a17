"""Pre-flight checks: distance to the area, and the flight-time estimate against a real (simulated) flight."""

from __future__ import annotations

import asyncio
import json

import pytest

from onboard.core.grid import GeoGrid
from onboard.runtime import preflight
from onboard.runtime.mission import MissionRunner
from onboard.runtime.outputs import mission_summary
from tests.fakes.mission import BOUNDS, make_parts, mission_cfg


def test_leg_time_trapezoid_and_triangle():
    assert preflight.leg_time_s(120.0, 12.0, 3.0) == pytest.approx(120 / 12 + 4.0)  # reaches 12 m/s
    assert preflight.leg_time_s(12.0, 12.0, 3.0) == pytest.approx(2 * 2.0)  # never reaches it: 2*sqrt(L/a)
    assert preflight.leg_time_s(0.0, 12.0) == 0.0


def test_area_problem_names_the_distance_and_accepts_nearby():
    grid = GeoGrid(BOUNDS)
    centre = BOUNDS.centre
    assert preflight.area_problem(grid, 2000.0, centre, centre) is None
    montreal = (45.4671, -73.7578)
    why = preflight.area_problem(grid, 2000.0, montreal, montreal)
    assert why is not None and "km from the search area" in why and "refusing to arm" in why
    d = preflight.distance_to_area_m(grid, montreal)
    assert 15_000_000 < d < 17_500_000  # Sydney-area box to Montreal: ~16,000 km
    north = (BOUNDS.max_lat + 1500.0 / 111_320.0, centre[1])
    assert preflight.distance_to_area_m(grid, north) == pytest.approx(1500.0, rel=0.01)
    assert preflight.area_problem(grid, 1000.0, north, north) is not None
    assert (
        preflight.area_problem(grid, 2000.0, None, None) == "the vehicle reports no position; refusing to arm"
    )


def test_estimate_bounds_the_simulated_flight(tmp_path):
    """The estimate is what the drone does: the legs' estimate is within 15 % of the flown legs, and
    the whole estimate (return sized for the farthest corner) is not below the flight."""
    cfg = mission_cfg(tmp_path, budget=20, tta={"enabled": False})
    # a finite speed-up (PacedSimClock): the flight as the simulated vehicle paces it
    runner = MissionRunner(make_parts(cfg, speedup=200), cfg.output_dir)
    summary = mission_summary(asyncio.run(runner.run()))
    assert summary["end_reason"] == "budget_end"
    ev = [json.loads(line) for line in (cfg.output_dir / "events.jsonl").read_text().splitlines()]
    steps = [e["t"] for e in ev if e["event"] == "step"]
    grid, start = runner.grid, tuple(cfg.start_cell)
    home = grid.cell_to_latlon(start)
    est = preflight.estimate_flight(cfg, grid, start, 4, home, home, 20)
    assert est.legs_s == pytest.approx(steps[-1] - steps[0], rel=0.15)
    assert est.total_s >= summary["flight_time_s"]


def test_too_big_a_budget_is_refused_before_arming_or_capped(tmp_path):
    cfg = mission_cfg(tmp_path, budget=400, flight={"endurance_min": 10.0})
    runner = MissionRunner(make_parts(cfg), cfg.output_dir)
    summary = mission_summary(asyncio.run(runner.run()))
    assert summary["end_reason"] == "preflight_refused" and "at most" in summary["end_detail"]
    assert runner.vehicle.commands == []  # nothing armed
    fits = int(summary["end_detail"].split("at most ")[1].split()[0])
    assert 0 < fits < 400

    (tmp_path / "cap").mkdir()
    capped = mission_cfg(
        tmp_path / "cap",
        budget=400,
        flight={"endurance_min": 10.0, "energy_check": "cap"},
        output_dir=str(tmp_path / "cap" / "out"),
    )
    runner = MissionRunner(make_parts(capped, speedup=400), capped.output_dir)
    summary = mission_summary(asyncio.run(runner.run()))
    assert summary["end_reason"] == "budget_end" and summary["steps"] == fits
    assert summary["min_battery_pct"] >= capped.safety.battery_reserve_pct  # the cap was honest
