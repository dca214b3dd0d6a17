"""Fakes for the runtime tests: a scenario built from plain arrays, a fake TTA update, and a
planner wrapper that can inject faults at a given step."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from onboard.clock import SimClock
from onboard.config import MissionConfig, parse_mission
from onboard.core.grid import GeoBounds, GeoGrid
from onboard.core.scoremap import NewMap
from onboard.perception.detections import SimSensorSource
from onboard.planners import make_planner
from onboard.runtime.mission import MissionParts
from onboard.runtime.sim_clock import PacedSimClock
from onboard.vehicle.base import GeoPoint
from onboard.vehicle.sim_vehicle import SimVehicle, SimVehicleParams

LAT0, LON0 = -33.80, 151.20
SPAN_DEG_LAT = 2560.0 / 111_320.0
BOUNDS = GeoBounds(LAT0, LAT0 + SPAN_DEG_LAT, LON0, LON0 + SPAN_DEG_LAT / math.cos(math.radians(LAT0)))
TARGETS = np.array([[140.0, 150.0], [300.0, 320.0], [305.0, 330.0], [60.0, 470.0], [1.0, 1.0]])


def blob_map(centre=(8.0, 9.0), sigma=4.0, n=24) -> np.ndarray:
    rr, cc = np.mgrid[0:n, 0:n]
    m = np.exp(-((rr - centre[0]) ** 2 + (cc - centre[1]) ** 2) / (2 * sigma**2))
    return (m - m.min()) / (m.max() - m.min())


def mission_cfg(tmp_path, **overrides) -> MissionConfig:
    emb = tmp_path / "query.npy"
    np.save(emb, np.ones(512, np.float32) / math.sqrt(512))
    img = tmp_path / "area.png"
    img.write_bytes(b"\x89PNG")  # the loop never reads it; assemble does
    data = {
        "name": "test",
        "area": {"image": str(img), "bounds": dataclasses.asdict(BOUNDS)},
        "query": {"embedding": str(emb)},
        "planner": "is",
        "budget": 40,
        "start_cell": [12, 12],
        "safety": {"hold_before_rtl_s": 2.0, "planner_stall_s": 2.0},
        "output_dir": str(tmp_path / "out"),
    }
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    return parse_mission(data, "mission.yaml", tmp_path)


class FakeTTA:
    """update(samples, step) -> a map peaked where targets were found (or a chosen failure; "pair":
    that map flown with another as its estimate)."""

    def __init__(self, mode: str = "ok", delay_s: float = 0.005) -> None:
        self.mode, self.delay_s = mode, delay_s
        self.calls: list[tuple[int, int]] = []  # (step, number of samples)

    def __call__(self, samples, step) -> np.ndarray | NewMap:
        self.calls.append((step, len(samples)))
        time.sleep(self.delay_s)
        if self.mode == "raise":
            raise RuntimeError("adapter exploded")
        m = blob_map(centre=(15.0, 15.0))
        if self.mode == "nan":
            m[3, 4] = np.nan
        if self.mode == "pair":  # the union flight rule: fly one map, keep another as the estimate
            return NewMap(m, blob_map(centre=(4.0, 4.0)))
        return m


async def at_step(runner, step: int, fault) -> None:
    """Run `fault()` on the event loop once the mission has taken `step` steps."""
    import asyncio

    while runner.state.steps_taken < step and runner.end_reason is None:
        await asyncio.sleep(0)
    fault()


class FaultyPlanner:
    """Delegates to a real planner; at step `at` runs `fault()` in the planner's thread (a stall)."""

    def __init__(self, inner, at: int, fault) -> None:
        self.inner, self.at, self.fault = inner, at, fault
        self.connectivity = inner.connectivity
        self.name = inner.name

    def reset(self, state, score_map, seed=0):
        self.inner.reset(state, score_map, seed)

    def update_map(self, score_map, state):
        self.inner.update_map(score_map, state)

    def next_cell(self, state):
        if state.steps_taken == self.at:
            self.fault()
        return self.inner.next_cell(state)


# speedup=inf: SimClock's discrete-event clock (every sleep ends at its own deadline; the planner's
# thread costs no simulated time, a TTA thread runs beside the flight). Tests that time a fault
# against the mission in wall seconds use a finite speed-up (PacedSimClock).
def make_parts(
    cfg: MissionConfig,
    speedup: float = math.inf,
    tta=None,
    planner=None,
    vehicle_params=None,
    period_steps: int = 5,
    deadline_s: float = 2.0,
) -> MissionParts:
    grid = GeoGrid(BOUNDS)
    clock = SimClock(speedup=speedup) if math.isinf(speedup) else PacedSimClock(speedup=speedup)
    home = GeoPoint(*grid.cell_to_latlon(tuple(cfg.start_cell)))
    vehicle = SimVehicle(clock, home, vehicle_params or SimVehicleParams())
    return MissionParts(
        cfg=cfg,
        grid=grid,
        initial_map=blob_map(),
        planner=planner or make_planner(cfg.planner),
        vehicle=vehicle,
        source=SimSensorSource(grid, TARGETS),
        clock=clock,
        tta_update=tta,
        tta_period_steps=period_steps,
        tta_deadline_s=deadline_s,
        start_cell=tuple(cfg.start_cell),
        gt_targets=TARGETS,
        satellite_rgb=np.full((512, 512, 3), 90, np.uint8),
    )
