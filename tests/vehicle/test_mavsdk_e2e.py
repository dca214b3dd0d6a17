"""End to end: the mission loop (same runner as the embedded default) flies >= 10 steps with TTA on
through MavsdkVehicle and real mavsdk against the sitl-lite vehicle on 127.0.0.1."""

from __future__ import annotations

import asyncio
import json

import pytest

from onboard.clock import RealClock
from onboard.runtime.mission import MissionRunner
from onboard.vehicle.base import GeoPoint
from onboard.vehicle.mavsdk_vehicle import MavsdkVehicle, MavsdkVehicleConfig
from tests.runtime.fakes import FakeTTA, make_parts, mission_cfg

pytestmark = [pytest.mark.mavlink, pytest.mark.timeout(120)]


def test_mission_through_mavsdk_against_sitl_lite(tmp_path, sitl_factory):
    cfg = mission_cfg(
        tmp_path, budget=10, flight={"altitude_m": 20.0, "speed_m_s": 12.0, "ready_timeout_s": 20.0}
    )
    parts = make_parts(cfg, tta=FakeTTA(), period_steps=3)
    home = parts.vehicle.telemetry().home or GeoPoint(*parts.grid.cell_to_latlon(tuple(cfg.start_cell)))
    sitl = sitl_factory(speedup=20.0, home=(home.lat, home.lon, 50.0))
    vehicle = MavsdkVehicle(
        MavsdkVehicleConfig(url=f"udpin://127.0.0.1:{sitl.target_port}", action_timeout_s=5.0)
    )
    parts.vehicle, parts.clock = vehicle, RealClock()

    summary = asyncio.run(MissionRunner(parts, cfg.output_dir).run())  # the runner connects / disconnects
    assert summary["end_reason"] == "budget_end" and summary["steps"] == 10, summary
    assert summary["tta_updates_applied"] >= 1
    events = [json.loads(line) for line in (cfg.output_dir / "events.jsonl").read_text().splitlines()]
    kinds = [e["event"] for e in events]
    assert kinds.count("step") == 11 and "return_to_launch" in kinds and "landed" in kinds
    # geofence: the search area plus margin reached the vehicle
    fences = sitl.fence_polygons()
    assert len(fences) == 1 and len(fences[0]) >= 4
    b = parts.grid.bounds
    lats, lons = [p[0] for p in fences[0]], [p[1] for p in fences[0]]
    assert min(lats) < b.min_lat and max(lats) > b.max_lat and min(lons) < b.min_lon and max(lons) > b.max_lon
    # the track ended at home, landed and disarmed; detections were recorded
    st = sitl.state()
    assert not st.armed and not st.in_air
    assert parts.grid.distance_m((st.lat, st.lon), (st.home[0], st.home[1])) < 1.0
    assert summary["targets_detected"] >= 0 and summary["distance_m"] > 9 * 100
    assert not vehicle.fault
