"""Build the mission's parts from its config: area, query, model bundle, map, TTA, vehicle, detections.

This is the I/O edge of the runtime: files are read and validated here (one-line UserErrors),
and the loop receives ready objects (MissionParts).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import cv2
import numpy as np

from onboard.clock import Clock, RealClock, SimClock
from onboard.config import AreaConfig, MissionConfig
from onboard.core.episode import Cell
from onboard.core.grid import GRID_N, GeoBounds, GeoGrid, nearest_cell
from onboard.core.sppp import FLIGHT_RULE, Sample
from onboard.device_profile import DeviceProfile
from onboard.errors import UserError
from onboard.perception.detections import DetectionSource
from onboard.planners.base import Planner
from onboard.runtime.mission import MissionParts
from onboard.runtime.sim_clock import PacedSimClock
from onboard.vehicle.base import Vehicle

if TYPE_CHECKING:  # the model side is imported lazily (torch, onnxruntime)
    from onboard.runtime.tta_scheduler import MapUpdate, UpdateResult
    from onboard.vision.bundle import ModelBundle
    from onboard.vision.encoder_protocol import TorchHeadEncoder
    from onboard.vision.tta_onboard import UpdateRecord

ASSETS = Path(__file__).resolve().parent.parent / "assets"
COMPACT_BUNDLE = ASSETS / "compact"
SIM_VEHICLES = ("sim", "")


@dataclass
class Scenario:
    """What the area, query and (in simulation) ground truth resolve to."""

    rgb: np.ndarray  # (H, W, 3) uint8
    bounds: GeoBounds
    query: np.ndarray | None  # embedding, if the scenario or the mission gives one directly
    targets_px: np.ndarray | None
    start_cell: tuple[int, int] | None
    gt_map: np.ndarray | None


def load_scenario(cfg: MissionConfig) -> Scenario:
    if cfg.scenario is not None:
        from onboard.sim.synthavs.episode import generate_episode

        sc = cfg.scenario
        if cfg.sim.targets:
            raise UserError(
                "sim.targets: not allowed with scenario (the SynthAVS episode provides the targets)"
            )
        try:
            ep = generate_episode(sc.split, sc.index, sc.seed)
        except ValueError as exc:
            raise UserError(f"scenario.synthavs: {exc}") from None
        return Scenario(
            ep.tile,
            ep.bounds,
            ep.query.astype(np.float64),
            ep.targets.astype(float),
            nearest_cell(*ep.start),
            ep.gt_map.astype(np.float64),
        )
    # Without a scenario the config has an area, and an area without a geotiff has image and bounds
    # (config._area); the casts only tell mypy so.
    area = cast(AreaConfig, cfg.area)
    if area.geotiff is not None:
        rgb, bounds = read_geotiff(area.geotiff)
    else:
        rgb = read_rgb(cast(Path, area.image))
        bounds = GeoBounds.from_dict(cast("dict[str, float]", area.bounds))
    targets = np.array(cfg.sim.targets, dtype=float).reshape(-1, 2) if cfg.sim.targets else None
    gt = None
    if cfg.gt_map is not None:
        gt = np.load(cfg.gt_map, allow_pickle=False)
        if gt.shape != (GRID_N, GRID_N) or not np.all(np.isfinite(gt)):
            raise UserError(
                f"gt_map: {cfg.gt_map} must be a finite ({GRID_N}, {GRID_N}) array, got {gt.shape}"
            )
    return Scenario(rgb, bounds, None, targets, None, gt)


def read_rgb(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise UserError(f"area.image: cannot read {path} as an image (PNG, JPEG, TIFF ...)")
    if min(bgr.shape[:2]) < GRID_N:
        raise UserError(
            f"area.image: {path} is {bgr.shape[1]}x{bgr.shape[0]} px, too small for a {GRID_N}x{GRID_N} grid"
        )
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def read_geotiff(path: Path) -> tuple[np.ndarray, GeoBounds]:
    """RGB bands and WGS84 bounds of a GeoTIFF (needs the optional rasterio extra)."""
    try:
        import rasterio
        from rasterio.warp import transform_bounds
    except ImportError:
        raise UserError(
            "area.geotiff needs rasterio: pip install 'search-tta-onboard[geotiff]' "
            "(or give area.image with area.bounds)"
        ) from None
    try:
        with rasterio.open(path) as ds:
            if ds.count < 3:
                raise UserError(f"area.geotiff: {path} has {ds.count} band(s), need RGB (3)")
            if ds.crs is None:
                raise UserError(f"area.geotiff: {path} has no CRS; cannot place it on the map")
            data = ds.read([1, 2, 3])
            west, south, east, north = transform_bounds(ds.crs, "EPSG:4326", *ds.bounds)
    except rasterio.errors.RasterioIOError as exc:
        raise UserError(f"area.geotiff: cannot read {path}: {exc}") from None
    rgb = np.moveaxis(data, 0, -1)
    if rgb.dtype != np.uint8:  # e.g. 16-bit reflectances: stretch the 2..98 percentiles to 8 bits
        lo, hi = np.percentile(rgb, (2, 98))
        rgb = np.clip((rgb - lo) / max(hi - lo, 1e-9) * 255, 0, 255).astype(np.uint8)
    return rgb, GeoBounds(south, north, west, east)


def load_query(cfg: MissionConfig, scenario: Scenario, bundle: ModelBundle) -> np.ndarray:
    q = cfg.query
    dim = bundle.manifest.embedding_dim
    if q.kind == "scenario":
        emb = scenario.query
    elif q.kind == "embedding":
        try:
            emb = np.load(cast(Path, q.path), allow_pickle=False)  # the config requires query.path
        except (OSError, ValueError) as exc:
            raise UserError(f"query.embedding: cannot read {q.path} as .npy ({exc})") from None
    elif q.kind == "name":
        named = bundle.query_embeddings() if bundle.find("query_embeddings") else {}
        if q.text not in named:
            raise UserError(
                f"query.name: bundle {bundle.root} has no query embedding {q.text!r} "
                f"(has: {', '.join(sorted(named)) or 'none'})"
            )
        emb = named[q.text]
    elif q.encoder is not None:
        from onboard.vision.query_embed import embed_query

        # the config requires query.text for a text query, query.path for an image or a sound
        emb = embed_query(q.encoder, q.kind, cast("str | Path", q.text if q.kind == "text" else q.path))
    else:
        raise UserError(
            f"query.{q.kind}: bundle {bundle.root} has no {q.kind} query encoder; give query.encoder "
            "(a BioCLIP / CLAP query bundle from `searchtta export`) or query.embedding (a .npy)"
        )
    emb = np.asarray(emb, dtype=np.float64).reshape(-1)
    if emb.shape != (dim,) or not np.all(np.isfinite(emb)) or not np.linalg.norm(emb) > 0:
        raise UserError(f"query: embedding must be {dim} finite values, not all zero; got shape {emb.shape}")
    unit: np.ndarray = emb / np.linalg.norm(emb)
    return unit


def build_parts(
    cfg: MissionConfig, profile: DeviceProfile, vehicle: str = "sim", speedup: float | None = None
) -> MissionParts:
    from onboard.planners import make_planner
    from onboard.vision.bundle import load_bundle
    from onboard.vision.encoder import SatelliteEncoder

    scenario = load_scenario(cfg)
    grid = GeoGrid(scenario.bounds)
    bundle_dir = cfg.bundle or COMPACT_BUNDLE
    if not (bundle_dir / "manifest.yaml").exists() and cfg.bundle is None:
        raise UserError(
            f"the compact model bundle is missing from this install ({bundle_dir}); give model.bundle"
        )
    bundle = load_bundle(bundle_dir)
    query = load_query(cfg, scenario, bundle)
    encoder = SatelliteEncoder.from_profile(bundle, profile)  # provider, precision, threads, spin-wait
    encoder.encode(scenario.rgb)
    base = encoder.score_map(query)
    if base.problem() is not None:
        raise UserError(f"the model's initial map is unusable: {base.problem()}")
    tta_update = (
        build_tta(
            encoder, query, profile, cfg.tta.mode, cfg.detections.false_positives_per_step, cfg.tta.flight
        )
        if cfg.tta.enabled
        else None
    )

    planner = make_planner(cfg.planner, threads=profile.threads)  # rl: its onnxruntime threads
    start = start_cell(cfg, scenario, grid, planner)
    clock, veh = make_vehicle(vehicle, cfg, grid, start, speedup)
    source = make_source(cfg, grid, scenario)
    return MissionParts(
        cfg=cfg,
        grid=grid,
        initial_map=base.planner,
        planner=planner,
        vehicle=veh,
        source=source,
        clock=clock,
        tta_update=tta_update,
        tta_period_steps=cfg.tta.period_steps or profile.tta.period_steps,
        tta_deadline_s=cfg.tta.deadline_s or profile.tta.deadline_s,
        start_cell=start,
        gt_targets=scenario.targets_px,
        gt_map=scenario.gt_map,
        satellite_rgb=cv2.resize(scenario.rgb, (grid.frame_px, grid.frame_px), interpolation=cv2.INTER_AREA),
        sinks=gcs_sinks(cfg, veh),
    )


def start_cell(cfg: MissionConfig, scenario: Scenario, grid: GeoGrid, planner: Planner) -> tuple[int, int]:
    """Where the mission starts: the mission's start_cell, else the scenario's, else the centre
    (a planner may insist on its own, e.g. the lawnmower's corner)."""
    start = cfg.start_cell or scenario.start_cell or (grid.n // 2, grid.n // 2)
    return planner.start_cell(cast(Cell, tuple(start)), grid.n)


def mission_start_latlon(cfg: MissionConfig) -> tuple[float, float]:
    """The start cell's centre, for putting a test vehicle's home there (sitl-lite --mission)."""
    from onboard.planners import make_planner

    scenario = load_scenario(cfg)
    grid = GeoGrid(scenario.bounds)
    return grid.cell_to_latlon(start_cell(cfg, scenario, grid, make_planner(cfg.planner)))


def build_tta(
    encoder: TorchHeadEncoder,
    query: np.ndarray,
    profile: DeviceProfile,
    mode: str = "onboard",
    fp_per_step: float = 0.0,
    flight: str = FLIGHT_RULE,
) -> MapUpdate:
    """The TTA update function for the scheduler's worker: samples, step -> NewMap (the map the
    planner flies and the engine's estimate: onboard/vision/tta_onboard.py new_map_of), Reverted,
    or Rejected(reason, gain) when the onboard mode rejects its update (the scheduler keeps the map). The bench builds
    its engines with the same make_engine (reference mode: the profile's scope, as `full` needs the
    whole encoder's weights and the tile)."""
    import torch

    from onboard.vision.tta_onboard import make_engine, new_map_of

    engine = make_engine(
        encoder,
        query,
        mode=mode,
        fp_per_step=fp_per_step,
        flight=flight,
        scope=profile.tta.scope,
        precision=profile.tta.precision,
    )

    from onboard.runtime.tta_scheduler import Rejected, Reverted

    class TTAUpdate:
        """The worker's update (samples, step -> map / Rejected / Reverted), with the warm-up
        TTAScheduler.warm_up runs before take-off."""

        def __call__(self, samples: list[Sample], step: int) -> UpdateResult:
            torch.set_num_threads(profile.threads)  # in the worker thread: the profile's compute share
            history: list[UpdateRecord] | None = getattr(engine, "history", None)  # onboard, habitat
            before = len(history) if history is not None else 0
            new_map = engine.update(samples, step)
            records = history[before:] if history is not None else []
            last = records[-1] if records else None
            gain: dict[str, float | None] = {"gain_nats": _nats(records[0] if records else None)}
            if len(records) > 1 and last is not None and last.source == "habitat":
                gain["habitat_gain_nats"] = _nats(last)  # the onboard step's fallback fitted too
            if new_map is None:  # the onboard mode rejected it: say why in the event log
                # only the onboard and habitat engines reject (TTAEngine.update always returns a map)
                assert last is not None
                return Rejected(last.reason, gain)
            if last is not None and last.reason == "reverted":  # back to the query's map: say so
                return Reverted(new_map, gain)
            return new_map_of(engine, new_map)  # the planner's map, and the estimate where another

        def warm_up(self, cell: tuple[int, int]) -> None:
            """One real update at `cell`, the engine put back as it was."""
            torch.set_num_threads(profile.threads)
            engine.warm_up(cell)

    return TTAUpdate()


def _nats(record: UpdateRecord | None) -> float | None:
    return None if record is None or record.gain is None else round(record.gain, 3)


def make_vehicle(
    url: str, cfg: MissionConfig, grid: GeoGrid, start: tuple[int, int], speedup: float | None
) -> tuple[Clock, Vehicle]:
    """SimVehicle on a sped-up PacedSimClock ("sim"), or MavsdkVehicle for a MAVLink URL (real time
    unless the vehicle is a simulator running `speedup` times faster)."""
    from onboard.vehicle.base import GeoPoint

    if url in SIM_VEHICLES:
        from onboard.vehicle.sim_vehicle import SimVehicle, SimVehicleParams

        speed = cfg.sim.speedup if speedup is None else speedup
        if not (speed > 0 and math.isfinite(speed)):
            raise UserError(f"--speedup must be a finite number > 0, got {speed}")
        clock: Clock = PacedSimClock(speedup=speed)  # stalls of the host do not become simulated hover time
        home = GeoPoint(*grid.cell_to_latlon(start), 0.0)
        params = SimVehicleParams(
            climb_rate_m_s=cfg.sim.climb_rate_m_s, endurance_min=cfg.flight.endurance_min
        )
        return clock, SimVehicle(clock, home, params)
    from onboard.vehicle.mavsdk_vehicle import MavsdkVehicle, MavsdkVehicleConfig  # lazy: native library

    # One time base: a MAVLink test vehicle sped up (sitl-lite --speedup S) is flown on a clock at the
    # same speed-up, so every flight wait, the battery and the track are the same flight as at 1x.
    # MAVLink's own timing (heartbeats, acks, the watchdog) stays wall time, as on a real PX4.
    if speedup is not None and not (speedup > 0 and math.isfinite(speedup)):
        raise UserError(f"--speedup must be a finite number > 0, got {speedup}")
    clock = RealClock() if speedup in (None, 1.0) else SimClock(speedup=speedup)
    return clock, MavsdkVehicle(
        MavsdkVehicleConfig(url=url, link_timeout_s=cfg.safety.link_timeout_s), clock=clock
    )


def gcs_sinks(cfg: MissionConfig, vehicle: Vehicle) -> list[Callable[[dict[str, Any]], None]]:
    """The ground-station link for a MAVLink vehicle (gcs.enabled): a companion of the vehicle's
    MAVSDK connection and a sink of the mission's records. None for the simulated vehicle."""
    companions = getattr(vehicle, "companions", None)
    if companions is None or not cfg.gcs.enabled:
        return []
    from onboard.runtime.board_status import BoardStatus
    from onboard.vehicle.mavsdk_gcs import MavsdkGcsLink

    link = MavsdkGcsLink(cfg.gcs, BoardStatus(storage_path=Path(cfg.output_dir)))
    companions.append(link)
    return [link]


def make_source(cfg: MissionConfig, grid: GeoGrid, scenario: Scenario) -> DetectionSource:
    from onboard.perception.detections import SimSensorSource
    from onboard.perception.udp_source import UdpDetectionSource

    if cfg.detections.source == "udp":
        return UdpDetectionSource(cfg.detections.udp_port, cfg.detections.camera)
    if scenario.targets_px is None:
        raise UserError(
            "detections.source sim needs ground-truth targets: give sim.targets (or use a scenario)"
        )
    return SimSensorSource(grid, scenario.targets_px)
