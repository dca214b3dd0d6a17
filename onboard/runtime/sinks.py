"""Where the mission loop's records go (onboard.runtime.records): each sink is a callable that
takes every record and acts on the kinds it knows.

- `CheckpointFile`: checkpoint.json, replaced atomically, flushed to disk off the loop;
- `EventRecords`: the records the event log carries (steps, detections, safety reactions);
- `TrackFile`: track.csv, appended;
- `MapFiles`: maps/map_NNNN.npy, one per applied map;
- `Progress`: a callback per step (the progress bar).
The loop publishes, in this order for a step: the checkpoint (a recorded measurement is never
lost), then the step itself.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TypeAlias

import numpy as np

from onboard.runtime.recorder import CHECKPOINT_VERSION, EventLog, fsync_file, write_json_atomic
from onboard.runtime.records import Checkpoint, MapApplied, SafetyReaction, StepTaken, TrackPoint
from onboard.runtime.run_dir import RunDir

Record: TypeAlias = Checkpoint | StepTaken | MapApplied | TrackPoint | SafetyReaction
Sink: TypeAlias = Callable[[Record], None]


class Publisher:
    """Hands every record to each sink, in the order subscribed."""

    def __init__(self, *sinks: Sink) -> None:
        self._sinks: list[Sink] = list(sinks)

    def subscribe(self, sink: Sink) -> None:
        self._sinks.append(sink)

    def __call__(self, record: Record) -> None:
        for sink in self._sinks:
            sink(record)


class CheckpointFile:
    """checkpoint.json: written in the page cache on the loop (a kill is then safe), flushed to
    disk in a worker thread (power loss; a loaded disk can take 100+ ms to fsync)."""

    def __init__(self, run_dir: RunDir) -> None:
        self.path = run_dir.checkpoint
        self._disk = ThreadPoolExecutor(max_workers=1, thread_name_prefix="fsync")

    def __call__(self, record: Record) -> None:
        if isinstance(record, Checkpoint):
            write_json_atomic(self.path, record.to_json(CHECKPOINT_VERSION), fsync=False)
            self._disk.submit(fsync_file, self.path)

    def close(self) -> None:
        """Wait until the last checkpoint is on disk."""
        self._disk.shutdown(wait=True)


class EventRecords:
    """The loop's typed records as event-log lines ("step", "detection", "safety_reaction")."""

    def __init__(self, log: EventLog) -> None:
        self.log = log

    def __call__(self, record: Record) -> None:
        if isinstance(record, StepTaken):
            self.log(
                "step",
                step=record.step,
                cell=record.cell,
                new_targets=record.new_targets,
                detections=record.detections,
                lat=record.lat,
                lon=record.lon,
                battery_pct=record.battery_pct,
                plan_ms=round(record.plan_ms, 3),
            )
            for d in record.found:
                self.log(
                    "detection",
                    step=d.step,
                    lat=d.lat,
                    lon=d.lon,
                    confidence=d.confidence,
                    track_id=d.track_id,
                )
        elif isinstance(record, SafetyReaction):
            self.log("safety_reaction", reason=record.reason, detail=record.detail, step=record.step)


class TrackFile:
    """track.csv: the track in its own append-only file (in the checkpoint it would be rewritten
    each step)."""

    def __init__(self, run_dir: RunDir) -> None:
        self._fh = run_dir.track.open("a", encoding="utf-8")

    def __call__(self, record: Record) -> None:
        if isinstance(record, TrackPoint):
            self._fh.write(f"{record.t:.3f},{record.lat:.8f},{record.lon:.8f},{record.rel_alt_m:.2f}\n")
            self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def read_track(path: Path) -> list[tuple[float, float, float, float]]:
    """The recorded track; a line torn by a kill (and the header) is skipped."""
    out = []
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                t, lat, lon, alt = (float(x) for x in line.split(","))
            except ValueError:
                continue
            out.append((t, lat, lon, alt))
    return out


def _save_atomic(p: Path, values: np.ndarray) -> None:
    tmp = p.with_name(f".{p.name}.tmp.npy")
    np.save(tmp, np.asarray(values, dtype=np.float64))
    tmp.replace(p)


class MapFiles:
    """maps/map_NNNN.npy for every applied map, and maps/estimate_NNNN.npy for TTA's estimate
    behind it where that is another map (replaced atomically: a kill leaves old or new)."""

    def __init__(self, run_dir: RunDir) -> None:
        self.run_dir = run_dir

    def __call__(self, record: Record) -> None:
        if isinstance(record, MapApplied):
            if record.estimate is not None:  # first: a map file is never there without its estimate
                _save_atomic(self.run_dir.estimate_file(record.step), record.estimate)
            _save_atomic(self.run_dir.map_file(record.step), record.score_map)

    def load(self, step: int) -> np.ndarray:
        return np.asarray(np.load(self.run_dir.map_file(step)), dtype=np.float64)


class Progress:
    """`on_step(record)` after every step (a progress display: keep it quick, it runs on the loop)."""

    def __init__(self, on_step: Callable[[StepTaken], None]) -> None:
        self.on_step = on_step

    def __call__(self, record: Record) -> None:
        if isinstance(record, StepTaken):
            self.on_step(record)
