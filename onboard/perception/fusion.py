"""Fusion: detections -> per-cell measurements for the planner and for TTA.

A measurement is the number of NEW targets found on the step that reached a cell (the
reference's c_i). A target seen twice counts once: detections with a track id are matched by id,
others by distance to every target confirmed so far. Detections outside the search area, below
the confidence threshold or not finite are dropped (counted by reason).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from onboard.core.grid import GeoGrid
from onboard.perception.detections import Detection


@dataclass(frozen=True)
class Measurement:
    step: int
    cell: tuple[int, int]
    new_targets: int
    new_detections: tuple[Detection, ...] = ()


@dataclass
class FusionStats:
    accepted: int = 0
    duplicates: int = 0
    low_confidence: int = 0
    outside_area: int = 0
    invalid: int = 0


@dataclass
class Fusion:
    grid: GeoGrid
    min_confidence: float = 0.5
    dedupe_radius_m: float = 5.0
    targets: list[Detection] = field(default_factory=list)  # confirmed distinct targets
    stats: FusionStats = field(default_factory=FusionStats)

    def __post_init__(self) -> None:
        self._ids = {d.track_id for d in self.targets if d.track_id is not None}

    def fuse(self, detections: list[Detection], step: int, cell: tuple[int, int]) -> Measurement:
        new: list[Detection] = []
        for det in detections:
            if not all(math.isfinite(x) for x in (det.lat, det.lon, det.confidence)):
                self.stats.invalid += 1
            elif det.confidence < self.min_confidence:
                self.stats.low_confidence += 1
            elif self.grid.latlon_to_cell(det.lat, det.lon) is None:
                self.stats.outside_area += 1
            elif self._is_known(det):
                self.stats.duplicates += 1
            else:
                self.remember(det)
                new.append(det)
                self.stats.accepted += 1
        return Measurement(step, cell, len(new), tuple(new))

    def remember(self, det: Detection) -> None:
        """Add an already-confirmed target (restoring from a checkpoint)."""
        self.targets.append(det)
        if det.track_id is not None:
            self._ids.add(det.track_id)

    def _is_known(self, det: Detection) -> bool:
        if det.track_id is not None:
            return det.track_id in self._ids
        return any(
            self.grid.distance_m((det.lat, det.lon), (t.lat, t.lon)) <= self.dedupe_radius_m
            for t in self.targets
        )
