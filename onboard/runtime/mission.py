"""The onboard mission loop (asyncio): plan -> fly to the next cell -> sense -> fuse -> TTA.

Reads like a short vehicle script (`MissionRunner._fly`): wait until ready, arm, take off, then
one step per cell until the budget is spent, then return to launch and land. Around it run the
telemetry watch (safety reasons), the loop-lag monitor, the liveness feeder and the TTA worker.
Vehicle moves and safety reactions are in onboard.runtime.flight_ops; they are the same for every
Vehicle (SimVehicle in-process, MavsdkVehicle for PX4).

The loop publishes typed records (onboard.runtime.records) to its sinks (onboard.runtime.sinks:
checkpoint, event log, track and map files, progress) and returns a frozen `MissionResult`, the
input of onboard.runtime.outputs; nothing outside reads the runner's state.

Timing: flight and safety waits are in mission-clock seconds (simulated and possibly sped up
with SimVehicle or a sped-up sitl-lite); planner-stall and TTA deadlines are real seconds, because
they bound compute. Every wait the loop plans is promised to the liveness feeder first, which
feeds the vehicle's stall watchdog only while the loop keeps its promises (liveness.py).

Why ~480 lines: besides the loop (a short script) the runner owns what must see its state
between steps - the checkpoint restore and planner replay of a resumed mission, the TTA map
hand-over at step boundaries and the frozen result; records, sinks and vehicle moves are apart.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from onboard.clock import Clock
from onboard.config import MissionConfig
from onboard.core.episode import EpisodeState
from onboard.core.grid import GeoGrid
from onboard.core.sppp import tta_samples
from onboard.perception.detections import Detection, DetectionSource
from onboard.perception.fusion import Fusion
from onboard.periods import COMMAND_PROMISE_S
from onboard.planners.base import Planner
from onboard.runtime.flight_ops import FlightOps, MissionAbort
from onboard.runtime.lag import LoopLagMonitor
from onboard.runtime.liveness import Liveness
from onboard.runtime.recorder import EventLog
from onboard.runtime.records import (
    Checkpoint,
    FoundTarget,
    MapApplied,
    MissionResult,
    SafetyReaction,
    StepTaken,
    TrackPoint,
    TTACounts,
)
from onboard.runtime.run_dir import RunDir
from onboard.runtime.safety import FlightStats, Geofence, Reason, TelemetryWatch
from onboard.runtime.sinks import (
    CheckpointFile,
    EventRecords,
    MapFiles,
    Publisher,
    Sink,
    TrackFile,
    read_track,
)
from onboard.runtime.tta_scheduler import MapUpdate, TTAScheduler
from onboard.vehicle.base import Vehicle, VehicleError

__all__ = ["MissionAbort", "MissionParts", "MissionRunner", "read_track"]


@dataclass
class MissionParts:
    """Everything the loop needs, already built (see onboard.runtime.assemble)."""

    cfg: MissionConfig
    grid: GeoGrid
    initial_map: np.ndarray
    planner: Planner
    vehicle: Vehicle
    source: DetectionSource
    clock: Clock
    tta_update: MapUpdate | None
    tta_period_steps: int
    tta_deadline_s: float
    start_cell: tuple[int, int]
    gt_targets: np.ndarray | None = None  # known only in simulation (for found_pct)
    gt_map: np.ndarray | None = None  # ground-truth score map, where the scenario has one (RMSE)
    satellite_rgb: np.ndarray | None = None  # 512x512x3 uint8, for the drawn outputs
    # Called with every record the mission logs (ground-station link, live map): see EventLog.subscribe
    sinks: list[Callable[[dict[str, Any]], None]] = field(default_factory=list)


class MissionRunner:
    def __init__(self, parts: MissionParts, out_dir: Path, checkpoint: dict[str, Any] | None = None) -> None:
        self.p, self.cfg, self.out = parts, parts.cfg, Path(out_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.run_dir = RunDir(self.out)  # every file name of the run
        self.run_dir.create()
        self.clock, self.vehicle, self.grid = parts.clock, parts.vehicle, parts.grid
        self.log = EventLog(self.run_dir.events, self.clock)
        for display in parts.sinks:
            self.log.subscribe(display)
        self.maps, self.ckpt_file, self.track_file = (
            MapFiles(self.run_dir),
            CheckpointFile(self.run_dir),
            TrackFile(self.run_dir),
        )
        self.publish = Publisher(self.ckpt_file, EventRecords(self.log), self.track_file, self.maps)
        self.fence = Geofence(self.grid, self.cfg.safety.geofence_margin_m, self.cfg.safety.max_altitude_m)
        self.lag = LoopLagMonitor()
        self.live = Liveness(self.vehicle, self.clock, self.log)
        self.flight = FlightStats()
        self.watch = TelemetryWatch(
            self.vehicle, self.clock, self.cfg.safety, self.fence, self.flight, self.log
        )
        self.watch.track_sink = lambda p: self.publish(TrackPoint(*p))
        self.ops = FlightOps(
            self.cfg,
            self.grid,
            self.vehicle,
            self.clock,
            self.fence,
            self.watch,
            self.live,
            self.log,
            parts.start_cell,
        )
        self.fusion = Fusion(
            self.grid, self.cfg.detections.min_confidence, self.cfg.detections.dedupe_radius_m
        )
        self.end_reason: Reason | None = None
        self.end_detail = ""
        self.finished = False  # run() has returned (or raised)
        self.session = 1
        self.wall_prev_s = 0.0  # wall seconds of the sessions before this one
        self.wall_s = 0.0  # ... and with this one, once it ended
        self.started_wall = time.perf_counter()
        self.lag_prev_max_ms = 0.0
        self.detections: list[FoundTarget] = []  # accepted (new) targets with the step that found them
        self.map_versions: list[int] = [0]  # steps at which a map was applied (0: the initial map)
        self.current_map = np.asarray(parts.initial_map, dtype=np.float64)
        self._planner_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="planner")
        self.state = EpisodeState(
            targets=np.zeros((0, 2)),
            start=parts.start_cell,
            budget=self.cfg.budget,
            connectivity=parts.planner.connectivity,
        )
        parts.planner.reset(self.state, self.current_map, seed=self.cfg.seed)
        self.counts: list[int] = []  # new targets per trajectory entry (the TTA samples' c_i)
        self.budget_cap: int | None = None  # set by the pre-flight energy check (flight.energy_check: cap)
        self.plan_ms = 0.0
        self.publish(MapApplied(0, self.current_map))
        last_submit = 0
        if checkpoint is not None:
            last_submit = self._restore(Checkpoint.from_json(checkpoint))
        self.scheduler: TTAScheduler | None = None
        if parts.tta_update is not None and self.cfg.tta.enabled:
            self.scheduler = TTAScheduler(
                parts.tta_update,
                parts.tta_period_steps,
                parts.tta_deadline_s,
                self.log,
                on_positive=self.cfg.tta.on_positive,
                n=self.grid.n,
                last_submit_step=last_submit,
            )
            if checkpoint is not None and checkpoint.get("tta"):
                self.scheduler.stats.restore(checkpoint["tta"])
            scheduler = self.scheduler
            self.lag.busy = lambda: scheduler.busy  # the loop's lag while an update runs (issue 16)

    def subscribe(self, sink: Sink) -> None:
        """Also hand every record to `sink` (e.g. onboard.runtime.sinks.Progress)."""
        self.publish.subscribe(sink)

    # ---------------------------------------------------------------------------------------
    async def run(self) -> MissionResult:
        t_wall0 = time.perf_counter()
        self.log(
            "mission_start",
            session=self.session,
            name=self.cfg.name,
            budget=self.cfg.budget,
            planner=self.cfg.planner,
            resumed_at_step=self.state.steps_taken,
        )
        if self.scheduler is not None:  # pre-flight, before lag is measured: one-off start-up costs
            self.scheduler.warm_up(self.state.position)
        # Move everything loaded so far (torch, models, scenario) out of the collector's reach: a
        # full collection over it takes 100+ ms with the GIL held, in whichever thread triggers it.
        gc.collect()
        gc.freeze()
        self.started_wall = time.perf_counter()
        tasks = [
            asyncio.create_task(self.lag.run(), name="loop-lag"),
            asyncio.create_task(self.live.run(), name="liveness"),
        ]
        try:
            try:
                self.live.promise_wall(COMMAND_PROMISE_S)  # connecting (the vehicle's own timeouts bound it)
                async with self.vehicle, self.p.source:
                    tasks.append(asyncio.create_task(self.watch.run(), name="telemetry-watch"))
                    try:
                        await self._fly()
                    except MissionAbort as abort:
                        await self._react(abort.reason, abort.detail)
                    except Exception as exc:  # a bug or an unexpected failure in flight: bring it back
                        self.log(
                            "runtime_error",
                            error=f"{type(exc).__name__}: {exc}",
                            traceback=traceback.format_exc()[-2000:],
                        )
                        await self._react(Reason.RUNTIME_ERROR, f"{type(exc).__name__}: {exc}")
            except (VehicleError, OSError) as exc:  # connect / disconnect / detector socket failed
                self.end_reason = self.end_reason or Reason.VEHICLE_ERROR
                self.end_detail = f"{type(exc).__name__}: {exc}"
                self.log("mission_abort", reason=self.end_reason, detail=self.end_detail)
        finally:
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError):
                    await t
            if self.scheduler is not None:
                await self.scheduler.close()
            self._planner_pool.shutdown(wait=False, cancel_futures=True)
            self.wall_s = self.wall_prev_s + time.perf_counter() - t_wall0
            self.publish(self._checkpoint(finished=self.end_reason is not None))
            self.ckpt_file.close()  # the final checkpoint is on disk before we return
            self.log(
                "mission_end",
                reason=self.end_reason,
                steps=self.state.steps_taken,
                wall_s=round(self.wall_s, 3),
                **self.lag.report(),
            )
            self.log.close()
            self.track_file.close()
            self.finished = True
        return self.result()

    async def _fly(self) -> None:
        """The vehicle script: ready, armed, in the air, one step per cell, home."""
        v, f, ops = self.vehicle, self.cfg.flight, self.ops
        try:
            self.live.promise(f.ready_timeout_s)
            await v.wait_ready(f.ready_timeout_s)
            tel = v.telemetry()
            if tel.home is not None:  # the fence holds home and the corridor to the area (PX4 needs it)
                self.fence.include(tel.home.lat, tel.home.lon)
            if not tel.in_air:  # refused here: nothing armed (exit 2)
                left = self.state.budget - self.state.steps_taken
                fits = ops.preflight(tel, self.state.position, self.p.planner.connectivity, left)
                self.budget_cap = None if fits is None else self.state.steps_taken + fits
                self.live.promise_wall(COMMAND_PROMISE_S)
                await v.upload_geofence(self.fence.polygon())
                await v.arm()
                await ops.confirm_fence()
                self.log("takeoff", altitude_m=f.altitude_m)
                self.live.promise(f.takeoff_timeout_s)
                await v.takeoff(f.altitude_m)
        except VehicleError as exc:
            raise MissionAbort(Reason.PREFLIGHT_FAILED, str(exc)) from None
        self.watch.armed_checks = True
        v.arm_watchdog()  # whenever the runtime flies the vehicle, a resumed mission included
        self.log("watchdog_armed")
        await ops.fly_to(self.state.position)
        if not self.counts:  # the start cell is observed at t=0
            await self._sense(0, self.state.position)
        while not self.state.done and (self.budget_cap is None or self.state.steps_taken < self.budget_cap):
            ops.check_watch()
            self._apply_new_map()
            cell = await self._plan()
            await ops.fly_to(cell)
            self.state.step(cell)
            await self._sense(self.state.steps_taken, cell)
        self.end_reason = Reason.BUDGET_END
        self.log("budget_end", steps=self.state.steps_taken)
        await ops.return_and_land()

    # steps -------------------------------------------------------------------------------
    async def _plan(self) -> tuple[int, int]:
        loop = asyncio.get_running_loop()
        t0 = time.perf_counter()
        stall_s = self.cfg.safety.planner_stall_s
        self.live.promise_wall(stall_s)
        fut = loop.run_in_executor(self._planner_pool, self.p.planner.next_cell, self.state)
        # asyncio.wait, not wait_for: on Python < 3.12 wait_for loses a cancellation (Ctrl-C, a
        # supervisor stopping the mission) when the planner's thread finishes at the same moment.
        with self.clock.computing():  # a discrete-event test clock stands still while the planner computes
            done, _ = await asyncio.wait({fut}, timeout=stall_s)
        if not done:
            raise MissionAbort(Reason.PLANNER_STALL, f"no next cell within {stall_s:g} s")
        try:
            cell = fut.result()
        except Exception as exc:  # a planner bug must not crash the flight: hold, then return
            raise MissionAbort(Reason.PLANNER_STALL, f"planner raised {type(exc).__name__}: {exc}") from None
        cell = (int(cell[0]), int(cell[1]))
        d = (cell[0] - self.state.position[0], cell[1] - self.state.position[1])
        if d not in self.state.moves or not self.state.in_grid(cell):
            raise MissionAbort(
                Reason.PLANNER_STALL, f"planner returned invalid move {self.state.position} -> {cell}"
            )
        self.plan_ms = 1000.0 * (time.perf_counter() - t0)
        return cell

    async def _sense(self, step: int, cell: tuple[int, int]) -> None:
        tel = self.vehicle.telemetry()
        dets: list[Detection] = await self.p.source.collect(tel)
        m = self.fusion.fuse(dets, step, cell)
        self.counts.append(m.new_targets)
        found = tuple(
            FoundTarget(step, d.lat, d.lon, d.confidence, d.stamp, d.track_id) for d in m.new_detections
        )
        self.detections.extend(found)
        self.publish(self._checkpoint(finished=False))  # before anything else: a measurement is never lost
        pos, s = tel.position, self.scheduler.stats if self.scheduler else None
        self.publish(
            StepTaken(
                step=step,
                cell=cell,
                new_targets=m.new_targets,
                detections=len(dets),
                lat=pos.lat if pos else None,
                lon=pos.lon if pos else None,
                battery_pct=tel.battery_pct,
                plan_ms=self.plan_ms,
                found=found,
                targets_detected=len(self.detections),
                tta=None if s is None else TTACounts(s.applied, s.fallbacks),
            )
        )
        if self.scheduler is not None:
            samples = tta_samples(self.state.trajectory, self.counts)  # the bench's rule: start c = 0
            self.scheduler.on_step(step, samples, m.new_targets > 0)

    def _apply_new_map(self) -> None:
        if self.scheduler is None:
            return
        new = self.scheduler.take_new_map(self.state.steps_taken)
        if new is None:
            return
        self.current_map = new.flown
        self.p.planner.update_map(new.flown, self.state)
        self.map_versions.append(self.state.steps_taken)
        estimate = None if np.array_equal(new.estimate, new.flown) else new.estimate  # a file only if another
        self.publish(MapApplied(self.state.steps_taken, new.flown, estimate))

    async def _react(self, reason: Reason, detail: str) -> None:
        self.end_reason, self.end_detail = reason, detail
        self.publish(SafetyReaction(reason, detail, self.state.steps_taken))
        await self.ops.react(reason, detail)

    # records --------------------------------------------------------------------------------
    def _checkpoint(self, finished: bool) -> Checkpoint:
        s = self.scheduler.stats if self.scheduler else None
        tta = None
        if s is not None and self.scheduler is not None:
            tta = {
                **s.report(),
                "latencies_s": list(s.latencies_s),
                "last_submit_step": self.scheduler.last_submit_step,
            }
        return Checkpoint(
            mission=self.cfg.name,
            finished=finished,
            end_reason=self.end_reason,
            session=self.session,
            start_cell=self.p.start_cell,
            trajectory=tuple(self.state.trajectory[: len(self.counts)]),
            counts=tuple(self.counts),
            detections=tuple(self.detections),
            map_versions=tuple(self.map_versions),
            tta=tta,
            flight_time_s=self.flight.flight_time_s,
            distance_m=self.flight.distance_m,
            min_battery_pct=self.flight.min_battery_pct,
            fusion=dict(vars(self.fusion.stats)),
            source_garbage=self.p.source.stats.garbage,
            wall_s=self.wall_s,
            loop_lag_max_ms=self._lag_max_ms(),
        )

    def _lag_max_ms(self) -> float:
        return max(self.lag_prev_max_ms, 1000.0 * self.lag.max_lag_s)

    def result(self) -> MissionResult:
        """What the mission did so far (all sessions), for onboard.runtime.outputs."""
        ck = self._checkpoint(finished=self.end_reason is not None)
        return MissionResult(
            run_dir=self.run_dir,
            name=self.cfg.name,
            planner=self.cfg.planner,
            budget=self.cfg.budget,
            connectivity=self.state.connectivity,
            steps=self.state.steps_taken,
            end_reason=self.end_reason,
            end_detail=self.end_detail,
            sessions=self.session,
            trajectory=ck.trajectory,
            counts=ck.counts,
            detections=ck.detections,
            map_versions=ck.map_versions,
            grid=self.grid,
            fence_polygon=tuple(self.fence.polygon()),
            fence_margin_m=self.fence.margin_m,
            flight_time_s=self.flight.flight_time_s,
            distance_m=self.flight.distance_m,
            min_battery_pct=self.flight.min_battery_pct,
            track=tuple(self.flight.track),
            tta=None if self.scheduler is None else self.scheduler.stats.report(),
            loop_lag=self.lag.report(),
            loop_lag_max_ms=self._lag_max_ms(),
            fusion=ck.fusion,
            detector_garbage_lines=ck.source_garbage,
            clock_speedup=self.clock.rate,
            wall_s=self.wall_s,
            started_wall=self.started_wall,
            gt_targets=self.p.gt_targets,
            gt_map=self.p.gt_map,
            satellite_rgb=self.p.satellite_rgb,
        )

    # resume ---------------------------------------------------------------------------------
    def _restore(self, ck: Checkpoint) -> int:
        """Rebuild state from a checkpoint; returns the step of the last TTA submission."""
        if ck.mission != self.cfg.name:
            raise ValueError(f"it belongs to mission {ck.mission!r}, not {self.cfg.name!r}")
        if not ck.trajectory or ck.trajectory[0] != tuple(self.p.start_cell):
            raise ValueError("checkpoint trajectory does not start at the mission's start cell")
        self.map_versions = list(ck.map_versions)
        self._replay(list(ck.trajectory))
        self.counts = list(ck.counts)
        self.detections = list(ck.detections)
        for d in self.detections:
            self.fusion.remember(Detection(d.lat, d.lon, d.confidence, d.stamp, d.track_id))
        self.flight.flight_time_s, self.flight.distance_m = ck.flight_time_s, ck.distance_m
        self.flight.min_battery_pct = ck.min_battery_pct
        for name, count in ck.fusion.items():  # every statistic continues over the sessions
            if hasattr(self.fusion.stats, name):
                setattr(self.fusion.stats, name, int(count))
        self.p.source.stats.garbage = ck.source_garbage
        self.flight.track = read_track(self.run_dir.track)
        self.session = ck.session + 1
        self.wall_prev_s = self.wall_s = ck.wall_s
        self.lag_prev_max_ms = ck.loop_lag_max_ms
        return int(ck.tta["last_submit_step"]) if ck.tta else 0

    def _replay(self, traj: list[tuple[int, int]]) -> None:
        """Rebuild the planner's state (its memory, its RNG) by replaying its decisions: the same
        maps at the same steps, each move checked against the recorded one. So the resumed mission
        plans exactly as the unkilled one would have, for every planner, with nothing planner-
        specific in the checkpoint. A divergence (a planner or map that changed) is logged and the
        recorded moves are kept (they were flown)."""
        planner, versions = self.p.planner, set(self.map_versions) - {0}
        diverged = None
        for cell in traj[1:]:
            self._replay_map(versions)
            planned = tuple(int(x) for x in planner.next_cell(self.state))
            if planned != cell and diverged is None:
                diverged = (self.state.steps_taken, planned, cell)
            self.state.step(cell)
        self._replay_map(versions)
        if diverged is not None:
            self.log(
                "resume_replay_diverged",
                level="WARNING",
                step=diverged[0],
                planned=list(diverged[1]),
                flown=list(diverged[2]),
                detail="the planner would now choose differently; flown moves kept",
            )

    def _replay_map(self, versions: set[int]) -> None:
        step = self.state.steps_taken
        if step in versions:
            self.current_map = self.maps.load(step)
            self.p.planner.update_map(self.current_map, self.state)
