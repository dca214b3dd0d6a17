"""Detections and where they come from: the DetectionSource boundary and the simulated sensor.

A Detection is one sighting of a target on the ground (lat/lon), with a confidence, the time of
capture and, when the detector tracks objects, an id. Sources are asked once per step, on
arrival at a cell, for what they have seen since the last call.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from onboard.core.grid import GeoGrid, nearest_cell
from onboard.core.sensor import observing_cells
from onboard.vehicle.base import Telemetry


@dataclass(frozen=True)
class Detection:
    lat: float
    lon: float
    confidence: float
    stamp: float
    track_id: str | None = None


@dataclass
class SourceStats:
    received: int = 0
    garbage: int = 0  # lines that could not be parsed or georeferenced (counted, ignored)


class DetectionSource(ABC):
    """One boundary for every detector: `async with source: ... await source.collect(telemetry)`."""

    def __init__(self) -> None:
        self.stats = SourceStats()

    async def start(self) -> None:  # noqa: B027
        """Open sockets / processes (default: nothing)."""

    async def stop(self) -> None:  # noqa: B027
        """Close what start opened (default: nothing)."""

    @abstractmethod
    async def collect(self, telemetry: Telemetry) -> list[Detection]:
        """Detections made since the previous call (the vehicle is at `telemetry.position`)."""

    async def __aenter__(self) -> DetectionSource:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()


class SimSensorSource(DetectionSource):
    """The reference sensor in simulation: every ground-truth target inside the 22x22 px window
    of the cell under the vehicle (border targets are never seen), reported at its exact position
    with confidence 1 and the target index as track id."""

    def __init__(self, grid: GeoGrid, targets_px: np.ndarray) -> None:
        super().__init__()
        self.grid = grid
        self.targets_px = np.asarray(targets_px, dtype=float).reshape(-1, 2)
        self._seen_from = [set(observing_cells(r, c, grid.n, grid.frame_px)) for r, c in self.targets_px]

    async def collect(self, telemetry: Telemetry) -> list[Detection]:
        pos = telemetry.position
        if pos is None:
            return []
        cell = nearest_cell(*self.grid.latlon_to_pixel(pos.lat, pos.lon), self.grid.n, self.grid.frame_px)
        out = []
        for t, cells in enumerate(self._seen_from):
            if cell in cells:
                lat, lon = self.grid.pixel_to_latlon(*self.targets_px[t])
                out.append(Detection(lat, lon, 1.0, telemetry.stamp, track_id=f"sim-{t}"))
        self.stats.received += len(out)
        return out
