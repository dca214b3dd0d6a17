"""Typed records of a mission: what the loop publishes as it flies, and what it returns.

The loop (onboard.runtime.mission) publishes a record for each thing that happened - a step taken
(`StepTaken`), a map applied (`MapApplied`), a track point (`TrackPoint`), a safety reaction
(`SafetyReaction`), the state to resume from (`Checkpoint`) - to its sinks (onboard.runtime.sinks:
checkpoint file, event log, track and map files, progress display). When it ends it returns a
`MissionResult`, the one input of onboard.runtime.outputs (summary.json, maps, GIF, GeoJSON).
All records are frozen; none refers back to the runner.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, TypeAlias

import numpy as np

from onboard.core.grid import GeoGrid
from onboard.runtime.run_dir import RunDir
from onboard.runtime.safety import Reason

Cell: TypeAlias = tuple[int, int]
JsonDict: TypeAlias = dict[str, Any]


@dataclass(frozen=True)
class FoundTarget:
    """A target the fusion accepted as new, with the step whose measurement found it."""

    step: int
    lat: float
    lon: float
    confidence: float
    stamp: float
    track_id: str | None

    def to_json(self) -> JsonDict:
        return {
            "step": self.step,
            "lat": self.lat,
            "lon": self.lon,
            "confidence": self.confidence,
            "stamp": self.stamp,
            "track_id": self.track_id,
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> FoundTarget:
        return cls(int(d["step"]), d["lat"], d["lon"], d["confidence"], d["stamp"], d["track_id"])


@dataclass(frozen=True)
class TTACounts:
    """TTA updates so far (for a progress display)."""

    applied: int
    fallbacks: int


@dataclass(frozen=True)
class StepTaken:
    """A measurement at `cell` (step 0: the start cell), fused."""

    step: int
    cell: Cell
    new_targets: int
    detections: int  # detections the source reported at this step
    lat: float | None
    lon: float | None
    battery_pct: float | None
    plan_ms: float
    found: tuple[FoundTarget, ...]  # the new targets among them
    targets_detected: int  # all targets found so far
    tta: TTACounts | None  # None: the mission flies without TTA


@dataclass(frozen=True, eq=False)
class MapApplied:
    """The planner's map from `step` on (step 0: the initial map), and TTA's estimate behind it
    where the planner flies another map (the onboard mode's union flight rule; None: the same)."""

    step: int
    score_map: np.ndarray
    estimate: np.ndarray | None = None


@dataclass(frozen=True)
class TrackPoint:
    t: float  # mission-clock seconds
    lat: float
    lon: float
    rel_alt_m: float


@dataclass(frozen=True)
class SafetyReaction:
    reason: Reason
    detail: str
    step: int


@dataclass(frozen=True)
class Checkpoint:
    """Everything --resume continues from (checkpoint.json); the map files and the track are beside it."""

    mission: str
    finished: bool
    end_reason: Reason | None
    session: int
    start_cell: Cell
    trajectory: tuple[Cell, ...]  # the cells measured, start included
    counts: tuple[int, ...]  # new targets per trajectory entry
    detections: tuple[FoundTarget, ...]
    map_versions: tuple[int, ...]  # steps at which a map was applied (0: the initial map)
    tta: JsonDict | None  # the scheduler's stats (TTAStats.report, latencies, last_submit_step)
    flight_time_s: float
    distance_m: float
    min_battery_pct: float | None
    fusion: JsonDict  # FusionStats' counts
    source_garbage: int
    wall_s: float
    loop_lag_max_ms: float

    def to_json(self, version: int) -> JsonDict:
        return {
            "version": version,
            "mission": self.mission,
            "finished": self.finished,
            "end_reason": None if self.end_reason is None else self.end_reason.value,
            "session": self.session,
            "start_cell": list(self.start_cell),
            "trajectory": [list(c) for c in self.trajectory],
            "counts": list(self.counts),
            "detections": [d.to_json() for d in self.detections],
            "map_versions": list(self.map_versions),
            "tta": self.tta,
            "flight": {
                "flight_time_s": self.flight_time_s,
                "distance_m": self.distance_m,
                "min_battery_pct": self.min_battery_pct,
            },
            "fusion": self.fusion,
            "source_garbage": self.source_garbage,
            "wall_s": self.wall_s,
            "loop_lag_max_ms": self.loop_lag_max_ms,
        }

    @classmethod
    def from_json(cls, ck: Mapping[str, Any]) -> Checkpoint:
        """KeyError / ValueError / TypeError for a checkpoint that lacks a field or has a bad one."""
        reason = ck["end_reason"]
        return cls(
            mission=str(ck["mission"]),
            finished=bool(ck["finished"]),
            end_reason=None if reason is None else Reason(reason),
            session=int(ck["session"]),
            start_cell=_cell(ck["start_cell"]),
            trajectory=tuple(_cell(c) for c in ck["trajectory"]),
            counts=tuple(int(c) for c in ck["counts"]),
            detections=tuple(FoundTarget.from_json(d) for d in ck["detections"]),
            map_versions=tuple(int(v) for v in ck["map_versions"]),
            tta=dict(ck["tta"]) if ck.get("tta") else None,
            flight_time_s=float(ck["flight"]["flight_time_s"]),
            distance_m=float(ck["flight"]["distance_m"]),
            min_battery_pct=ck["flight"].get("min_battery_pct"),
            fusion=dict(ck.get("fusion") or {}),
            source_garbage=int(ck.get("source_garbage") or 0),
            wall_s=float(ck["wall_s"]),
            loop_lag_max_ms=float(ck["loop_lag_max_ms"]),
        )


def _cell(c: Any) -> Cell:
    row, col = c
    return (int(row), int(col))


@dataclass(frozen=True, eq=False)
class MissionResult:
    """What a mission did, as onboard.runtime.outputs needs it (also for a resumed mission: the
    record covers every session)."""

    run_dir: RunDir
    name: str
    planner: str
    budget: int
    connectivity: int
    steps: int  # moves taken (the last one may lack its measurement if the mission ended there)
    end_reason: Reason | None
    end_detail: str
    sessions: int
    trajectory: tuple[Cell, ...]  # the cells measured, start included
    counts: tuple[int, ...]
    detections: tuple[FoundTarget, ...]
    map_versions: tuple[int, ...]
    grid: GeoGrid
    fence_polygon: tuple[tuple[float, float], ...]  # (lat, lon)
    fence_margin_m: float
    flight_time_s: float
    distance_m: float
    min_battery_pct: float | None
    track: tuple[tuple[float, float, float, float], ...]  # t, lat, lon, rel_alt_m
    tta: JsonDict | None  # TTAStats.report() (None: no TTA)
    loop_lag: JsonDict  # LoopLagMonitor.report() of this session
    loop_lag_max_ms: float  # over every session
    fusion: JsonDict
    detector_garbage_lines: int
    clock_speedup: float
    wall_s: float  # over every session
    started_wall: float  # perf_counter when the flight began (after start-up and warm-up)
    gt_targets: np.ndarray | None = None  # ground truth, in simulation
    gt_map: np.ndarray | None = None
    satellite_rgb: np.ndarray | None = None

    @property
    def measured(self) -> int:
        """Measurements recorded (start included): 0 if the mission ended before its first."""
        return len(self.counts)
