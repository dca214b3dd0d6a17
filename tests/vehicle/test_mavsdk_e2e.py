"""End to end at the runtime level: the mission loop (the runner `searchtta run` uses) with the real
parts - SynthAVS scenario, shipped compact bundle, real TTA engine in its worker - flies >= 10 steps
through MavsdkVehicle and real mavsdk against the sitl-lite vehicle on 127.0.0.1."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.core.episode import EpisodeState
from onboard.runtime.outputs import write_outputs
from tests.vehicle.conftest import udp_port_is_free
from tests.vehicle.mavsdk_mission import adapter_threads, fly, prepare

pytestmark = [pytest.mark.mavlink, pytest.mark.timeout(120)]


def test_mission_with_real_tta_through_mavsdk_against_sitl_lite(tmp_path, sitl_factory):
    f = prepare(tmp_path, sitl_factory)
    summary = fly(f)
    r, grid, sitl = f.runner, f.parts.grid, f.sitl
    assert summary["end_reason"] == "budget_end" and summary["steps"] == 10, summary
    ev, kinds = f.events(), f.kinds()
    assert kinds.count("step") == 11  # the start cell plus 10 steps

    # TTA: at least one real update was submitted, and each one was applied, rejected by the onboard
    # mode (it did not explain the observations better: the last map stays) or fell back with a reason
    assert summary["tta"] is True and summary["tta_submitted"] >= 1
    applied = [e for e in ev if e["event"] == "tta_applied"]
    fallbacks = [e for e in ev if e["event"] == "tta_fallback"]
    rejected = [e for e in ev if e["event"] == "tta_rejected"]
    assert len(applied) == summary["tta_updates_applied"] and len(fallbacks) == summary["tta_fallbacks"]
    assert len(rejected) == summary.get("tta_rejected", 0)
    assert applied or fallbacks or rejected
    assert all(e.get("reason") for e in fallbacks)
    assert len(r.map_versions) == 1 + len(applied)
    if applied:  # the adapted map reached the planner and differs from the model's first map
        assert not np.allclose(np.load(r.out / "maps" / "map_0000.npy"), r.current_map)

    # detections: exactly what the reference sensor sees from the cells flown (positions from MAVSDK)
    state = EpisodeState(targets=f.parts.gt_targets, start=f.parts.start_cell, budget=r.cfg.budget)
    for cell in r.state.trajectory[1:]:
        state.step(cell)
    assert r.counts == state.new_per_step
    assert summary["targets_detected"] == len(state.found) == kinds.count("detection")
    for d in r.detections:
        assert grid.bounds.min_lat <= d.lat <= grid.bounds.max_lat
        assert grid.bounds.min_lon <= d.lon <= grid.bounds.max_lon

    # each step was sensed at its cell centre (within the arrival radius)
    steps = [e for e in ev if e["event"] == "step"]
    for e, cell in zip(steps, r.state.trajectory, strict=True):
        assert (
            grid.distance_m((e["lat"], e["lon"]), grid.cell_to_latlon(cell)) <= r.cfg.flight.arrival_radius_m
        )

    # geofence: the vehicle kept one inclusion polygon = the search area and home plus the margin
    fences = sitl.fence_polygons()
    assert len(fences) == 1
    np.testing.assert_allclose(fences[0], r.fence.polygon(), atol=2e-7)  # MAVLink int32 1e-7 deg
    margin = r.cfg.safety.geofence_margin_m
    home_ll = sitl.state().home[:2]
    for lat, lon in [*grid.bounds.polygon(), home_ll]:  # the area's corners and home lie >= margin inside
        assert r.fence.clearance_m(lat, lon) >= margin - 1.0
    assert "fence" not in " ".join(sitl.texts_sent).lower().replace("geofence uploaded", "")

    # track: from home at mission altitude over the cells, inside the fence, back home
    track = f.track()
    assert len(track) >= 10
    assert all(r.fence.violation(_geo(p)) is None for p in track)
    t_rtl = next(e["t"] for e in ev if e["event"] == "return_to_launch")
    search = [p[3] for p in track if p[0] < t_rtl and p[3] > 5.0]  # RTL itself climbs to RTL_RETURN_ALT
    assert search and max(search) == pytest.approx(r.cfg.flight.altitude_m, abs=1.5)
    home = sitl.state().home
    assert grid.distance_m(track[-1][1:3], home[:2]) < 5.0
    legs = sum(
        grid.distance_m(grid.cell_to_latlon(a), grid.cell_to_latlon(b))
        for a, b in zip(r.state.trajectory, r.state.trajectory[1:], strict=False)
    )
    assert summary["distance_m"] >= 0.9 * legs

    # return to launch, landing, disarm at home; the vehicle never faulted
    assert kinds.index("budget_end") < kinds.index("return_to_launch") < kinds.index("landed")
    st = sitl.state()
    assert not st.armed and not st.in_air
    assert grid.distance_m((st.lat, st.lon), home[:2]) < 1.0
    assert f.vehicle.fault is None
    paths = write_outputs(r.result(), summary)  # the usual outputs from a MAVLink flight
    assert all(p.stat().st_size > 0 for p in paths.values())
    assert udp_port_is_free(f.port) and adapter_threads() == []  # MAVSDK's socket, watchdog, executor


def _geo(p):
    from onboard.vehicle.base import GeoPoint

    return GeoPoint(p[1], p[2], p[3])
