"""The checkpoint round trip: every statistic a mission keeps survives a resume (the record, its JSON
and a runner rebuilt from it)."""

from __future__ import annotations

import asyncio
import json

from onboard.runtime.mission import MissionRunner
from onboard.runtime.outputs import mission_summary
from onboard.runtime.recorder import CHECKPOINT_VERSION, read_checkpoint
from onboard.runtime.records import Checkpoint, FoundTarget
from onboard.runtime.safety import Reason
from tests.fakes.mission import FakeTTA, make_parts, mission_cfg

CHECKPOINT_KEYS = [
    "version",
    "mission",
    "finished",
    "end_reason",
    "session",
    "start_cell",
    "trajectory",
    "counts",
    "detections",
    "map_versions",
    "tta",
    "flight",
    "fusion",
    "source_garbage",
    "wall_s",
    "loop_lag_max_ms",
]


def test_the_record_and_its_json_hold_the_same_values():
    ck = Checkpoint(
        mission="m",
        finished=True,
        end_reason=Reason.LOW_BATTERY,
        session=3,
        start_cell=(4, 5),
        trajectory=((4, 5), (4, 6), (5, 6)),
        counts=(0, 1, 0),
        detections=(
            FoundTarget(1, -33.8, 151.2, 0.9, 12.5, "t7"),
            FoundTarget(1, -33.7, 151.3, 0.6, 12.5, None),
        ),
        map_versions=(0, 2),
        tta={"tta_submitted": 2, "latencies_s": [0.1, 0.2], "last_submit_step": 2},
        flight_time_s=93.5,
        distance_m=412.0,
        min_battery_pct=61.5,
        fusion={"accepted": 2, "duplicates": 4, "low_confidence": 1, "outside_area": 0, "invalid": 1},
        source_garbage=3,
        wall_s=17.25,
        loop_lag_max_ms=8.5,
    )
    data = json.loads(json.dumps(ck.to_json(CHECKPOINT_VERSION)))  # through the file format
    assert list(data) == CHECKPOINT_KEYS
    assert data["end_reason"] == "low_battery" and data["detections"][0] == {
        "step": 1,
        "lat": -33.8,
        "lon": 151.2,
        "confidence": 0.9,
        "stamp": 12.5,
        "track_id": "t7",
    }
    assert Checkpoint.from_json(data) == ck
    unfinished = Checkpoint.from_json({**data, "end_reason": None, "finished": False})
    assert unfinished.end_reason is None and not unfinished.finished


def test_a_checkpoint_from_before_min_battery_was_kept_still_loads():
    data = {**_minimal(), "flight": {"flight_time_s": 1.0, "distance_m": 2.0}}
    assert Checkpoint.from_json(data).min_battery_pct is None


def _minimal() -> dict:
    return {
        "mission": "m",
        "finished": False,
        "end_reason": None,
        "session": 1,
        "start_cell": [1, 2],
        "trajectory": [[1, 2]],
        "counts": [0],
        "detections": [],
        "map_versions": [0],
        "tta": None,
        "flight": {"flight_time_s": 0.0, "distance_m": 0.0, "min_battery_pct": None},
        "fusion": {},
        "source_garbage": 0,
        "wall_s": 0.0,
        "loop_lag_max_ms": 0.0,
    }


def test_a_runner_rebuilt_from_a_checkpoint_continues_every_statistic(tmp_path):
    cfg = mission_cfg(tmp_path, budget=40)
    first = MissionRunner(make_parts(cfg, speedup=2000, tta=FakeTTA(), period_steps=4), cfg.output_dir)
    result = asyncio.run(first.run())
    saved = read_checkpoint(cfg.output_dir)
    assert saved is not None and saved["finished"] and saved["session"] == 1
    # the statistics are not trivial, so a field lost on the way would show
    assert (
        saved["tta"]["tta_submitted"] >= 2 and saved["tta"]["latencies_s"] and len(saved["map_versions"]) >= 2
    )
    assert saved["fusion"]["accepted"] == len(saved["detections"]) >= 1
    assert saved["flight"]["min_battery_pct"] < 100.0 and saved["flight"]["distance_m"] > 0

    again = MissionRunner(
        make_parts(cfg, speedup=2000, tta=FakeTTA(), period_steps=4), cfg.output_dir, checkpoint=saved
    )
    again.end_reason = Reason(saved["end_reason"])
    rebuilt = again._checkpoint(finished=True).to_json(CHECKPOINT_VERSION)
    assert rebuilt == {**saved, "session": 2}  # everything else exactly as saved
    assert (
        again.state.trajectory == first.state.trajectory
        and again.current_map.tolist() == first.current_map.tolist()
    )
    before, after = mission_summary(result), mission_summary(again.result())
    for key in (
        "steps",
        "targets_detected",
        "found_pct",
        "flight_time_s",
        "distance_m",
        "min_battery_pct",
        "tta_submitted",
        "tta_updates_applied",
        "tta_fallbacks",
        "tta_latency_mean_s",
        "fusion",
        "detector_garbage_lines",
        "wall_s",
        "loop_lag_max_ms",
        "rmse_last",
    ):
        assert after[key] == before[key], key
    assert after["sessions"] == 2
