"""outputs.py on a hand-made MissionResult (no flight): what summary.json, the GeoJSON, the PNGs and
the GIF say, checked against the record they were made from."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from onboard.core.grid import GeoGrid
from onboard.runtime.map_render import HEADER_PX
from onboard.runtime.outputs import gif_steps, mission_summary, render_frame, write_outputs
from onboard.runtime.records import FoundTarget, MapApplied, MissionResult
from onboard.runtime.run_dir import RunDir
from onboard.runtime.safety import Reason
from onboard.runtime.sinks import MapFiles
from tests.fakes.mission import BOUNDS

TRAJ = ((10, 10), (10, 11), (11, 11), (11, 12), (12, 12))


def result(tmp_path, **changes) -> MissionResult:
    grid = GeoGrid(BOUNDS)
    run = RunDir(tmp_path / "run")
    run.create()
    maps = MapFiles(run)
    maps(MapApplied(0, np.zeros((24, 24))))
    maps(MapApplied(2, np.full((24, 24), 0.5)))
    centres = grid.centres_px
    seen = (float(centres[11]), float(centres[12]))  # (row, col) px under trajectory entry 3
    unseen = (float(centres[20]), float(centres[3]))
    lat, lon = grid.cell_to_latlon((11, 12))
    fields = dict(
        run_dir=run,
        name="content",
        planner="is",
        budget=8,
        connectivity=4,
        steps=4,
        end_reason=Reason.BUDGET_END,
        end_detail="",
        sessions=2,
        trajectory=TRAJ,
        counts=(0, 0, 0, 1, 0),
        detections=(FoundTarget(3, lat, lon, 0.875, 31.5, "trk-1"),),
        map_versions=(0, 2),
        grid=grid,
        fence_polygon=((-33.81, 151.19), (-33.81, 151.23), (-33.77, 151.23), (-33.77, 151.19)),
        fence_margin_m=30.0,
        flight_time_s=123.456,
        distance_m=456.78,
        min_battery_pct=71.25,
        track=((0.0, -33.79, 151.21, 0.0), (2.0, -33.791, 151.211, 20.0)),
        tta={
            "tta_submitted": 2,
            "tta_updates_applied": 1,
            "tta_fallbacks": 1,
            "tta_latency_mean_s": 0.25,
            "staleness_steps": [1],
        },
        loop_lag={"loop_lag_max_ms": 3.0, "loop_lag_mean_ms": 0.5, "loop_lag_samples": 100},
        loop_lag_max_ms=7.5,
        fusion={"accepted": 1, "duplicates": 2},
        detector_garbage_lines=3,
        clock_speedup=50.0,
        wall_s=12.3456,
        started_wall=0.0,
        gt_targets=np.array([seen, unseen]),
        gt_map=np.ones((24, 24)),
        satellite_rgb=np.full((512, 512, 3), 90, np.uint8),
    )
    fields.update(changes)
    return MissionResult(**fields)


def test_summary_states_what_the_record_holds(tmp_path):
    s = mission_summary(result(tmp_path))
    assert (s["mission"], s["planner"], s["budget"], s["steps"], s["sessions"]) == ("content", "is", 8, 4, 2)
    assert s["end_reason"] == "budget_end" and type(s["end_reason"]) is str and s["tta"] is True
    assert s["targets_detected"] == 1 and s["targets_total"] == 2
    assert s["found_pct"] == 50.0 and s["bench"]["found_pct"] == 50.0  # the seen target of two
    assert s["steps_to_first_target"] == 3  # counts: first positive at index 3
    assert (s["rmse_first"], s["rmse_mid"], s["rmse_last"]) == (1.0, 0.5, 0.5)  # maps 0, 2, 2 against ones
    assert s["rmse_flown_last"] == 0.5  # no estimate files: the map flown is the estimate
    assert (s["flight_time_s"], s["distance_m"], s["min_battery_pct"]) == (123.46, 456.8, 71.25)
    assert (s["tta_submitted"], s["tta_updates_applied"], s["tta_fallbacks"]) == (2, 1, 1)
    assert "staleness_steps" not in s  # the list stays in the checkpoint
    assert s["loop_lag_max_ms"] == 7.5 and s["loop_lag_mean_ms"] == 0.5 and s["loop_lag_samples"] == 100
    assert s["fusion"] == {"accepted": 1, "duplicates": 2} and s["detector_garbage_lines"] == 3
    assert s["clock_speedup"] == 50.0 and s["wall_s"] == 12.346 == s["bench"]["wall_s"]
    assert 0 < s["explored_pct"] < 100


def test_without_ground_truth_or_tta_the_figures_that_need_them_are_null(tmp_path):
    s = mission_summary(result(tmp_path, gt_targets=None, gt_map=None, tta=None))
    assert s["found_pct"] is None and s["targets_total"] is None and s["rmse_first"] is None
    assert s["tta"] is False and s["tta_updates_applied"] == 0 and s["tta_fallbacks"] == 0
    assert s["steps_to_first_target"] == 3  # from the measurements, not the truth


def test_geojson_holds_the_area_fence_track_cells_and_detections(tmp_path):
    r = result(tmp_path)
    paths = write_outputs(r, mission_summary(r))
    feats = json.loads(paths["geojson"].read_text())["features"]
    by_kind = {f["properties"]["kind"]: f for f in feats}
    area = by_kind["search_area"]["geometry"]["coordinates"][0]
    assert area[0] == area[-1] and {tuple(p) for p in area} == {
        (lon, lat) for lat, lon in r.grid.bounds.polygon()
    }
    fence = by_kind["geofence"]
    assert fence["properties"]["margin_m"] == 30.0
    assert fence["geometry"]["coordinates"][0] == [[lon, lat] for lat, lon in r.fence_polygon] + [
        [151.19, -33.81]
    ]
    assert by_kind["track"]["geometry"]["coordinates"] == [[151.21, -33.79, 0.0], [151.211, -33.791, 20.0]]
    cells = by_kind["cells_visited"]
    assert cells["properties"]["steps"] == 4
    assert cells["geometry"]["coordinates"] == [list(reversed(r.grid.cell_to_latlon(c))) for c in TRAJ]
    det = by_kind["detection"]
    assert det["properties"] == {
        "kind": "detection",
        "step": 3,
        "confidence": 0.875,
        "stamp": 31.5,
        "track_id": "trk-1",
    }
    assert det["geometry"]["coordinates"] == [r.detections[0].lon, r.detections[0].lat]


def test_the_pngs_and_the_gif_are_the_frames_of_the_record(tmp_path):
    from PIL import Image, ImageSequence

    r = result(tmp_path)
    paths = write_outputs(r, mission_summary(r))
    assert json.loads(paths["summary"].read_text())["steps"] == 4
    start = cv2.cvtColor(cv2.imread(str(paths["map_start"])), cv2.COLOR_BGR2RGB)
    end = cv2.cvtColor(cv2.imread(str(paths["map_end"])), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(start, render_frame(r, 0, set()))  # PNG is lossless
    np.testing.assert_array_equal(end, render_frame(r, 4, {0}))  # the end map: TTA map, target 0 found
    assert (start != end).any()
    with Image.open(paths["gif"]) as gif:
        frames = list(ImageSequence.Iterator(gif))
        assert len(frames) == len(gif_steps(4, [0, 2])) == 5


def test_where_the_planner_flew_another_map_the_rmses_read_the_estimate_and_it_is_drawn(tmp_path):
    """The union flight rule: map_0002.npy is the map flown, estimate_0002.npy TTA's estimate
    behind it. As in the bench, rmse_* score the estimate and rmse_flown_last the map flown;
    estimate_end.png draws the estimate where map_end.png draws the map flown."""
    r = result(tmp_path)
    MapFiles(r.run_dir)(MapApplied(2, np.full((24, 24), 0.5), estimate=np.full((24, 24), 0.25)))
    s = mission_summary(r)
    assert (s["rmse_first"], s["rmse_mid"], s["rmse_last"]) == (1.0, 0.75, 0.75)  # estimates vs ones
    assert s["rmse_flown_last"] == 0.5 and s["bench"]["rmse_last"] == 0.75
    paths = write_outputs(r, s)
    assert paths["estimate_end"] == r.run_dir.estimate_end
    drawn = cv2.cvtColor(cv2.imread(str(paths["estimate_end"])), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(drawn, render_frame(r, 4, {0}, estimate=True))
    end = cv2.cvtColor(cv2.imread(str(paths["map_end"])), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(end, render_frame(r, 4, {0}))  # map_end still draws the map flown
    assert (drawn[HEADER_PX:] != end[HEADER_PX:]).any()
    np.testing.assert_array_equal(  # at step 0 there is no estimate file: the map itself
        render_frame(r, 0, set(), estimate=True)[HEADER_PX:], render_frame(r, 0, set())[HEADER_PX:]
    )
    r.run_dir.clear()
    assert not r.run_dir.estimate_end.exists()


def test_without_an_estimate_file_no_estimate_picture_is_written(tmp_path):
    r = result(tmp_path)
    paths = write_outputs(r, mission_summary(r))
    assert "estimate_end" not in paths and not r.run_dir.estimate_end.exists()


def test_a_record_without_a_measurement_writes_only_the_summary(tmp_path):
    r = result(
        tmp_path, trajectory=(), counts=(), detections=(), steps=0, end_reason=Reason.PREFLIGHT_REFUSED
    )
    s = mission_summary(r)
    assert s["explored_pct"] == 0.0 and s["found_pct"] is None and s["end_reason"] == "preflight_refused"
    assert set(write_outputs(r, s)) == {"summary", "events"}


@pytest.mark.parametrize("versions, step, version", [((0,), 3, 0), ((0, 2), 1, 0), ((0, 2), 2, 2)])
def test_each_frame_uses_the_map_in_use_at_its_step(tmp_path, versions, step, version):
    r = result(tmp_path, map_versions=versions)
    same = render_frame(result(tmp_path, map_versions=(version,)), step, set())
    np.testing.assert_array_equal(
        render_frame(r, step, set())[HEADER_PX:], same[HEADER_PX:]
    )  # below the header
