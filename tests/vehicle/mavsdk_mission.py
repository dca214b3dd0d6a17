"""Shared set-up for the runtime-level MAVLink tests: the real mission parts (SynthAVS scenario,
shipped compact bundle, real TTA engine, as `searchtta run` builds them) flown by MavsdkVehicle
through real mavsdk against sitl-lite on 127.0.0.1.

Time: sitl-lite flies `speedup` times faster than real time, so the mission clock (runtime and
vehicle stamps) is a SimClock at the same speed-up - one mission-clock second is one simulated
second of the vehicle, as with SimVehicle. MAVLink timing (heartbeats, command acks, MAVSDK's and
the vehicle's link timeouts) stays wall time, as on a real PX4.
"""

from __future__ import annotations

import asyncio
import json
from dataclasses import dataclass
from pathlib import Path

from onboard.clock import RealClock, SimClock
from onboard.config import load_profile, parse_mission
from onboard.runtime.assemble import build_parts
from onboard.runtime.mission import MissionParts, MissionRunner, read_track
from onboard.runtime.outputs import mission_summary
from onboard.vehicle.mavsdk_vehicle import MavsdkVehicle, MavsdkVehicleConfig
from tests.vehicle.conftest import free_udp_port

SPEEDUP = 20.0
HOME_AMSL_M = 300.0


@dataclass
class Flight:
    runner: MissionRunner
    parts: MissionParts
    vehicle: MavsdkVehicle
    sitl: object  # SitlLite
    port: int

    def events(self) -> list[dict]:
        return [json.loads(line) for line in (self.runner.out / "events.jsonl").read_text().splitlines()]

    def kinds(self) -> list[str]:
        return [e["event"] for e in self.events()]

    def track(self) -> list[tuple[float, float, float, float]]:
        return read_track(self.runner.out / "track.csv")


def mission_dict(tmp_path: Path, **overrides) -> dict:
    data = {
        "name": "mavsdk-e2e",
        "scenario": {"synthavs": {"split": "out", "index": 3}},
        "budget": 10,
        "tta": {"period_steps": 3},
        "flight": {"altitude_m": 20.0, "speed_m_s": 12.0, "ready_timeout_s": 20.0, "arrival_timeout_s": 20.0},
        # Runtime staleness is on the mission clock (20x): 40 s is 2 wall seconds. The vehicle's own
        # link timeout (wall, MavsdkVehicleConfig.link_timeout_s) still applies underneath.
        "safety": {"hold_before_rtl_s": 2.0, "planner_stall_s": 5.0, "link_timeout_s": 40.0},
        "output_dir": str(tmp_path / "out"),
    }
    for key, value in overrides.items():
        data[key] = (
            {**data[key], **value} if isinstance(value, dict) and isinstance(data.get(key), dict) else value
        )
    return data


def prepare(
    tmp_path: Path,
    sitl_factory,
    sitl_kwargs: dict | None = None,
    vehicle_kwargs: dict | None = None,
    speedup: float = SPEEDUP,
    **overrides,
) -> Flight:
    """The mission's real parts with MavsdkVehicle and a started sitl-lite whose home is the start cell."""
    cfg = parse_mission(mission_dict(tmp_path, **overrides), "mission.yaml", tmp_path)
    port = free_udp_port()
    url = f"udpin://127.0.0.1:{port}"
    parts = build_parts(cfg, load_profile(cfg.profile), vehicle=url)  # the runtime's own assembly
    lat, lon = parts.grid.cell_to_latlon(parts.start_cell)
    sitl_kwargs = {"home": (lat, lon, HOME_AMSL_M), **(sitl_kwargs or {})}
    sitl = sitl_factory(target_port=port, speedup=speedup, **sitl_kwargs)
    clock = SimClock(speedup=speedup) if speedup != 1.0 else RealClock()
    vcfg = {"url": url, "action_timeout_s": 5.0, **(vehicle_kwargs or {})}
    vehicle = MavsdkVehicle(MavsdkVehicleConfig(**vcfg), clock=clock)
    parts.vehicle, parts.clock = vehicle, clock
    return Flight(MissionRunner(parts, cfg.output_dir), parts, vehicle, sitl, port)


def fly(flight: Flight, *concurrent) -> dict:
    """Run the mission (the runner connects and disconnects the vehicle) with optional fault coroutines."""

    async def main():
        results = await asyncio.gather(flight.runner.run(), *concurrent)
        return mission_summary(results[0])

    return asyncio.run(main())


def adapter_threads() -> list[str]:
    """Python threads of the MAVSDK adapter still alive (its watchdog, its executor)."""
    import threading

    return [t.name for t in threading.enumerate() if t.name.startswith(("vehicle-watchdog", "mavsdk"))]


async def at_step(flight: Flight, step: int, fault) -> float:
    """Once the mission has taken `step` steps run `fault()`; returns the wall time it ran."""
    import time

    runner = flight.runner
    while runner.state.steps_taken < step and runner.end_reason is None:
        await asyncio.sleep(0.005)
    fault()
    return time.monotonic()
