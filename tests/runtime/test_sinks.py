"""The loop's sinks on their own: each acts on its records and ignores the others; the publisher
hands them over in order."""

from __future__ import annotations

import json

import numpy as np

from onboard.clock import SimClock
from onboard.runtime.recorder import EventLog, read_events
from onboard.runtime.records import (
    Checkpoint,
    FoundTarget,
    MapApplied,
    SafetyReaction,
    StepTaken,
    TrackPoint,
    TTACounts,
)
from onboard.runtime.run_dir import RunDir
from onboard.runtime.safety import Reason
from onboard.runtime.sinks import (
    CheckpointFile,
    EventRecords,
    MapFiles,
    Progress,
    Publisher,
    TrackFile,
    read_track,
)

FOUND = FoundTarget(3, -33.79, 151.21, 0.9, 40.0, "t1")
STEP = StepTaken(
    step=3,
    cell=(4, 5),
    new_targets=1,
    detections=2,
    lat=-33.79,
    lon=151.21,
    battery_pct=88.0,
    plan_ms=1.23456,
    found=(FOUND,),
    targets_detected=1,
    tta=TTACounts(1, 0),
)
CKPT = Checkpoint(
    mission="m",
    finished=False,
    end_reason=None,
    session=1,
    start_cell=(4, 4),
    trajectory=((4, 4),),
    counts=(0,),
    detections=(),
    map_versions=(0,),
    tta=None,
    flight_time_s=0.0,
    distance_m=0.0,
    min_battery_pct=None,
    fusion={},
    source_garbage=0,
    wall_s=0.0,
    loop_lag_max_ms=0.0,
)
EVERY = [
    CKPT,
    STEP,
    MapApplied(3, np.eye(24)),
    TrackPoint(12.3456, -33.79, 151.21, 20.004),
    SafetyReaction(Reason.LINK_LOST, "no heartbeat", 3),
]


def run_dir(tmp_path) -> RunDir:
    run = RunDir(tmp_path / "run")
    run.create()
    return run


def test_the_publisher_hands_every_record_to_every_sink_in_order():
    got: list[tuple[str, object]] = []
    pub = Publisher(lambda r: got.append(("a", r)))
    pub.subscribe(lambda r: got.append(("b", r)))
    for rec in EVERY[:2]:
        pub(rec)
    assert got == [("a", CKPT), ("b", CKPT), ("a", STEP), ("b", STEP)]


def test_event_records_write_steps_detections_and_reactions_only(tmp_path):
    log = EventLog(tmp_path / "events.jsonl", SimClock(speedup=float("inf")))
    sink = EventRecords(log)
    for rec in EVERY:
        sink(rec)
    log.close()
    recs = read_events(tmp_path / "events.jsonl")
    assert [r["event"] for r in recs] == ["step", "detection", "safety_reaction"]
    step, det, react = recs
    assert {
        k: step[k]
        for k in ("step", "cell", "new_targets", "detections", "lat", "lon", "battery_pct", "plan_ms")
    } == {
        "step": 3,
        "cell": [4, 5],
        "new_targets": 1,
        "detections": 2,
        "lat": -33.79,
        "lon": 151.21,
        "battery_pct": 88.0,
        "plan_ms": 1.235,
    }
    assert (det["step"], det["confidence"], det["track_id"]) == (3, 0.9, "t1")
    assert (react["reason"], react["detail"], react["step"]) == ("link_lost", "no heartbeat", 3)


def test_file_sinks_write_their_own_files(tmp_path):
    run = run_dir(tmp_path)
    run.start_track()
    ckpt, track, maps = CheckpointFile(run), TrackFile(run), MapFiles(run)
    for rec in EVERY:
        for sink in (ckpt, track, maps):
            sink(rec)
    ckpt.close()
    track.close()
    saved = json.loads(run.checkpoint.read_text())
    assert Checkpoint.from_json(saved) == CKPT and saved["version"] == 1
    assert run.track.read_text().splitlines()[1:] == ["12.346,-33.79000000,151.21000000,20.00"]
    assert read_track(run.track) == [(12.346, -33.79, 151.21, 20.0)]
    assert sorted(p.name for p in run.maps.iterdir()) == ["map_0003.npy"]  # no temp file left
    np.testing.assert_array_equal(maps.load(3), np.eye(24))


def test_a_map_with_its_estimate_writes_both_files(tmp_path):
    """The union flight rule: maps/map_NNNN.npy is the map flown (resume replays it), and
    maps/estimate_NNNN.npy the estimate behind it; a plain map writes no estimate file."""
    run = run_dir(tmp_path)
    maps = MapFiles(run)
    maps(MapApplied(5, np.eye(24), 0.5 * np.eye(24)))
    maps(MapApplied(7, np.eye(24)))
    assert sorted(p.name for p in run.maps.iterdir()) == ["estimate_0005.npy", "map_0005.npy", "map_0007.npy"]
    np.testing.assert_array_equal(maps.load(5), np.eye(24))
    np.testing.assert_array_equal(np.load(run.estimate_file(5)), 0.5 * np.eye(24))


def test_progress_sees_each_step():
    steps: list[StepTaken] = []
    sink = Progress(steps.append)
    for rec in EVERY:
        sink(rec)
    assert steps == [STEP]
