"""The simulated reference sensor: the targets inside the 22x22 px window of the cell below."""

from __future__ import annotations

import asyncio

import numpy as np

from onboard.core.grid import GeoBounds, GeoGrid
from onboard.core.sensor import observing_cells
from onboard.perception.detections import SimSensorSource
from onboard.vehicle.base import GeoPoint, Telemetry

GRID = GeoGrid(GeoBounds(-33.81, -33.79, 151.19, 151.21))


def test_sim_sensor_matches_the_reference_window_and_border_rule():
    targets = np.array([[32.0, 32.0], [42.0, 32.0], [43.0, 32.0], [1.0, 100.0], [200.0, 400.0]])
    src = SimSensorSource(GRID, targets)
    for cell in [(1, 1), (2, 1), (0, 4), (9, 18), (5, 5)]:
        lat, lon = GRID.cell_to_latlon(cell)
        tel = Telemetry(position=GeoPoint(lat + 1e-6, lon - 1e-6, 60.0), stamp=3.0)  # a metre off centre
        dets = asyncio.run(src.collect(tel))
        expected = {f"sim-{t}" for t, (r, c) in enumerate(targets) if cell in observing_cells(r, c)}
        assert {d.track_id for d in dets} == expected
        assert all(d.confidence == 1.0 and d.stamp == 3.0 for d in dets)
    assert asyncio.run(src.collect(Telemetry())) == []  # no position yet: nothing seen
