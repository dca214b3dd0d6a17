"""Typed, validated configuration: device profiles (profiles/*.yaml) and missions (mission YAML).

Every field is checked when the file is read; a bad value raises `UserError` with one line that
names the file and the field, e.g. ``mission.yaml: budget: must be a positive integer, got -3``.
Relative paths in a mission are resolved against the mission file's directory.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from onboard.config_yaml import ConfigError, _read_yaml, _Section, read_dataclass, rule
from onboard.core.grid import FRAME_PX, GRID_N
from onboard.core.sppp import DEFAULT_TTA_MODE, FLIGHT_RULE, FLIGHT_RULES, TTA_MODES
from onboard.device_profile import (  # noqa: F401  (re-exported: the config API in one place)
    BUDGET_KEYS,
    DEFAULT_PROFILE,
    EXECUTION_PROVIDERS,
    PROFILES_DIR,
    DeviceProfile,
    TTAProfile,
    load_profile,
)
from onboard.planners import PLANNERS

PLANNER_NAMES = tuple(PLANNERS)  # one registry: a planner the benches fly, missions fly too
QUERY_KINDS = ("embedding", "name", "image", "text", "sound")  # name: an embedding stored in the bundle
SYNTHAVS_SPLITS = ("in", "out", "train")
ENERGY_CHECKS = ("refuse", "cap", "off")
DETECTION_SOURCES = ("sim", "udp")


# --------------------------------------------------------------------------------------------
# Missions: each default and bound once, on the field (read by config_yaml.read_dataclass)
# --------------------------------------------------------------------------------------------
POSITIVE = rule(gt=0)
NON_NEGATIVE = rule(ge=0)
FRACTION = rule(ge=0, le=1)
PORT = rule(ge=1, le=65535, what="a port number 1..65535")


@dataclass(frozen=True)
class AreaConfig:
    """The search area: a GeoTIFF (needs the optional `rasterio` extra) or an image plus bounds."""

    image: Path | None = None
    bounds: dict[str, float] | None = None  # min_lat, max_lat, min_lon, max_lon
    geotiff: Path | None = None


@dataclass(frozen=True)
class QueryConfig:
    kind: str  # embedding | name | image | text | sound | scenario
    path: Path | None = None
    text: str | None = None  # the text query, or the bundle embedding's name
    encoder: Path | None = None  # query-encoder bundle (BioCLIP image+text, CLAP sound) for raw queries


@dataclass(frozen=True)
class ScenarioConfig:
    """A generated SynthAVS episode: gives the area (tile + bounds), query, targets, start, GT map."""

    split: str = field(default="out", metadata=rule(choices=SYNTHAVS_SPLITS))
    index: int = field(default=0, metadata=NON_NEGATIVE)
    seed: int = 0


@dataclass(frozen=True)
class FlightConfig:
    altitude_m: float = field(default=60.0, metadata=POSITIVE)
    speed_m_s: float = field(default=12.0, metadata=rule(gt=0, le=30))
    arrival_radius_m: float = field(default=3.0, metadata=POSITIVE)
    # clock seconds beyond the leg's expected flight time: then stuck
    arrival_timeout_s: float = field(default=60.0, metadata=POSITIVE)
    ready_timeout_s: float = field(default=60.0, metadata=POSITIVE)
    takeoff_timeout_s: float = field(default=120.0, metadata=POSITIVE)
    # Sense only once over the cell and slower than this: the footprint is then centred on the cell
    # (PX4 is still ~3 m out at 4-5 m/s while it brakes). 2 m/s is 4 mm of blur at 1/500 s.
    sense_max_speed_m_s: float = field(default=2.0, metadata=POSITIVE)
    max_transit_m: float = field(default=2000.0, metadata=NON_NEGATIVE)  # refuse to arm farther from the area
    endurance_min: float = field(default=25.0, metadata=POSITIVE)  # on a full battery (a camera quadrotor)
    # refuse | cap (lower the budget to what fits) | off
    energy_check: str = field(default="refuse", metadata=rule(choices=ENERGY_CHECKS))


@dataclass(frozen=True)
class TTAConfig:
    enabled: bool = True
    period_steps: int | None = field(default=None, metadata=rule(ge=1))  # None: from the device profile
    # None: from the device profile (real seconds)
    deadline_s: float | None = field(default=None, metadata=POSITIVE)
    on_positive: bool = True
    # onboard (robust: habitat offsets, accepted only if they explain the data better) | reference (the paper's step)
    mode: str = field(default=DEFAULT_TTA_MODE, metadata=rule(choices=TTA_MODES))
    # the onboard mode's flight rule: union (the planner flies max(adapted map, query's map)) | estimate
    flight: str = field(default=FLIGHT_RULE, metadata=rule(choices=FLIGHT_RULES))


@dataclass(frozen=True)
class SafetyConfig:
    battery_reserve_pct: float = field(default=20.0, metadata=rule(ge=0, le=100))
    geofence_margin_m: float = field(default=30.0, metadata=NON_NEGATIVE)
    max_altitude_m: float = field(default=120.0, metadata=POSITIVE)
    link_timeout_s: float = field(default=3.0, metadata=POSITIVE)
    planner_stall_s: float = field(default=5.0, metadata=POSITIVE)  # real seconds a planner call may take
    hold_before_rtl_s: float = field(default=5.0, metadata=NON_NEGATIVE)
    software_fence_only: bool = False  # fly even if PX4 discarded the uploaded fence (logged loudly)


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole intrinsics of the detector's camera (pixels); nadir mount, image top = vehicle nose."""

    fx: float = field(default=800.0, metadata=POSITIVE)
    fy: float = field(default=800.0, metadata=POSITIVE)
    cx: float = field(default=640.0, metadata=NON_NEGATIVE)
    cy: float = field(default=360.0, metadata=NON_NEGATIVE)


@dataclass(frozen=True)
class DetectionsConfig:
    # sim: reference sensor over known targets; udp: external detector
    source: str = field(default="sim", metadata=rule(choices=DETECTION_SOURCES))
    udp_port: int = field(default=14600, metadata=PORT)
    min_confidence: float = field(default=0.5, metadata=FRACTION)
    dedupe_radius_m: float = field(default=5.0, metadata=NON_NEGATIVE)
    # What the detector is known to do; TTA's likelihood takes false positives as a floor (the
    # defaults are the paper's perfect sensor).
    recall: float = field(default=1.0, metadata=rule(gt=0, le=1))
    false_positives_per_step: float = field(default=0.0, metadata=rule(ge=0, le=5))
    camera: CameraConfig = field(default_factory=CameraConfig)


@dataclass(frozen=True)
class SimConfig:
    targets: tuple[tuple[float, float], ...] = ()  # ground truth [row, col] px, for the sim sensor
    speedup: float = field(default=50.0, metadata=POSITIVE)
    climb_rate_m_s: float = field(default=2.0, metadata=POSITIVE)


@dataclass(frozen=True)
class GcsConfig:
    """What the ground station is told over the vehicle's MAVLink link (MAVLink vehicles only)."""

    enabled: bool = True
    # STATUSTEXT lines a second, sustained (bursts of GCS_TEXT_BURST)
    text_rate_hz: float = field(default=2.0, metadata=rule(gt=0, le=20))
    progress_period_s: float = field(default=1.0, metadata=rule(ge=0.1))  # NAMED_VALUE_* progress, wall s
    # ONBOARD_COMPUTER_STATUS, wall seconds (0: not sent)
    computer_status_period_s: float = field(default=2.0, metadata=NON_NEGATIVE)


def _ip_or_localhost(host: str) -> str | None:
    if host == "localhost":
        return None
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return f"must be an IP address (127.0.0.1, 0.0.0.0, ...) or localhost, got {host!r}"
    return None


def _token_length(token: str) -> str | None:
    return "must be at least 8 characters" if len(token) < 8 else None


@dataclass(frozen=True)
class LiveMapConfig:
    """The read-only live map web page (onboard/runtime/live_map.py)."""

    enabled: bool = False
    host: str = field(default="127.0.0.1", metadata=rule(check=_ip_or_localhost))
    port: int = field(default=8765, metadata=PORT)
    # None: none on loopback, a random one on any other address
    token: str | None = field(default=None, metadata=rule(check=_token_length))


@dataclass(frozen=True)
class MissionConfig:
    name: str
    area: AreaConfig | None  # None: from the scenario
    query: QueryConfig
    bundle: Path | None  # model bundle directory; None: the compact bundle shipped with the package
    planner: str = field(default="is", metadata=rule(choices=PLANNER_NAMES))
    budget: int = field(default=256, metadata=rule(ge=1))
    start_cell: tuple[int, int] | None = None
    seed: int = 0
    flight: FlightConfig = field(default_factory=FlightConfig)
    tta: TTAConfig = field(default_factory=TTAConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    detections: DetectionsConfig = field(default_factory=DetectionsConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    gcs: GcsConfig = field(default_factory=GcsConfig)
    live_map: LiveMapConfig = field(default_factory=LiveMapConfig)
    profile: str = DEFAULT_PROFILE
    output_dir: Path = Path("runs/mission")  # parse_mission: runs/<name>
    scenario: ScenarioConfig | None = None
    gt_map: Path | None = None  # optional (GRID_N, GRID_N) .npy ground-truth map, for RMSE
    source: Path | None = None  # the mission file itself


def _cell(s: _Section, key: str) -> tuple[int, int] | None:
    v = s._get(key, None, False)
    if v is None:
        return None
    if not (isinstance(v, list) and len(v) == 2 and all(_is_int(x) for x in v)):
        raise s.error(key, f"must be [row, col] integers, got {v!r}")
    if not all(0 <= x < GRID_N for x in v):
        raise s.error(key, f"must lie in the {GRID_N}x{GRID_N} grid (0..{GRID_N - 1}), got {v!r}")
    return int(v[0]), int(v[1])


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_frame_px(x: Any) -> bool:
    """A finite pixel coordinate inside the satellite frame."""
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and 0 <= x < FRAME_PX


def _targets(s: _Section, base: Path) -> tuple[tuple[float, float], ...]:
    s.used.add("targets_file")  # read only when given
    if s.has("targets") and s.has("targets_file"):
        raise s.error("targets", "give either targets or targets_file, not both")
    raw = s._get("targets", None, False)
    if s.has("targets_file"):
        try:
            raw = json.loads(s.path("targets_file", base, required=True).read_text())
        except (OSError, ValueError) as exc:
            raise s.error("targets_file", f"cannot read JSON targets: {exc}") from None
        raw = raw.get("targets") if isinstance(raw, dict) else raw
    if raw is None:
        return ()
    ok = isinstance(raw, list) and all(
        isinstance(t, list) and len(t) == 2 and all(map(_is_frame_px, t)) for t in raw
    )
    if not ok:
        raise s.error("targets", f"must be a list of [row, col] pixel positions in 0..{FRAME_PX - 1}")
    return tuple((float(r), float(c)) for r, c in raw)


def _area(a: _Section, base: Path) -> AreaConfig:
    if a.has("geotiff") == a.has("image"):
        raise a.error("image", "give either area.geotiff or area.image with area.bounds")
    bounds = None
    if a.has("image"):
        b = a.sub("bounds")
        if not a.has("bounds"):
            raise a.error("bounds", "is required with area.image (min_lat, max_lat, min_lon, max_lon)")
        bounds = {k: b.num(k, required=True) for k in ("min_lat", "max_lat", "min_lon", "max_lon")}
        b.check_unknown()
        if not (-90 <= bounds["min_lat"] < bounds["max_lat"] <= 90):
            raise b.error("max_lat", "need -90 <= min_lat < max_lat <= 90")
        if not (-180 <= bounds["min_lon"] < bounds["max_lon"] <= 180):
            raise b.error("max_lon", "need -180 <= min_lon < max_lon <= 180")
    area = AreaConfig(image=a.path("image", base), bounds=bounds, geotiff=a.path("geotiff", base))
    a.check_unknown()
    return area


def _query(q: _Section, base: Path) -> QueryConfig:
    given = [k for k in QUERY_KINDS if q.has(k)]
    if len(given) != 1:
        raise q.error("embedding", f"give exactly one of {', '.join(QUERY_KINDS)}, got {given or 'none'}")
    kind = given[0]
    encoder = q.path("encoder", base)
    if encoder is not None and kind in ("embedding", "name"):
        raise q.error("encoder", f"only for image, text or sound queries, not with query.{kind}")
    if kind in ("text", "name"):
        query = QueryConfig(kind=kind, text=q.text(kind), encoder=encoder)
    else:
        query = QueryConfig(kind=kind, path=q.path(kind, base), encoder=encoder)
    q.check_unknown()
    return query


def _scenario(sc: _Section, base: Path) -> ScenarioConfig:
    if not sc.has("synthavs"):
        raise sc.error("synthavs", "is required (split, index, seed of a SynthAVS episode)")
    scenario = read_dataclass(ScenarioConfig, sc.sub("synthavs"), base)
    sc.check_unknown()
    return scenario


def parse_mission(data: Any, where: str, base: Path) -> MissionConfig:
    """Validate a mission mapping (as read from YAML). `base` resolves relative paths."""
    s = _Section(data, where)
    scenario = None
    if s.has("scenario"):
        scenario = _scenario(s.sub("scenario"), base)
        for key in ("area", "query"):
            if s.has(key):
                raise s.error(key, "not allowed with scenario (the SynthAVS episode provides it)")
        area, query = None, QueryConfig(kind="scenario")
    else:
        area, query = _area(s.sub("area"), base), _query(s.sub("query"), base)
    s.used.update({"area", "query"})

    m = s.sub("model")
    bundle = m.path("bundle", base)
    m.check_unknown()

    si = s.sub("sim")
    sim = read_dataclass(SimConfig, si, base, targets=_targets(si, base))

    name = s.text("name", Path(where).stem)
    cfg = read_dataclass(
        MissionConfig,
        s,
        base,
        name=name,
        area=area,
        query=query,
        bundle=bundle,
        sim=sim,
        start_cell=_cell(s, "start_cell"),
        output_dir=Path(s.text("output_dir", f"runs/{name}")).expanduser(),
        scenario=scenario,
        source=None,
    )
    tta = s.sub("tta")
    if tta.has("flight") and cfg.tta.mode != "onboard":
        raise tta.error(
            "flight",
            f"is the onboard mode's flight rule; tta.mode {cfg.tta.mode} flies its own map (remove the key)",
        )
    if cfg.flight.altitude_m > cfg.safety.max_altitude_m:
        limit, got = cfg.safety.max_altitude_m, cfg.flight.altitude_m
        raise s.error("flight.altitude_m", f"must be <= safety.max_altitude_m ({limit:g}), got {got:g}")
    return cfg


def load_mission(path: str | Path) -> MissionConfig:
    """Read and validate a mission YAML file (raises ConfigError with a one-line reason)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"mission file not found: {path}")
    cfg = parse_mission(_read_yaml(path), path.name, path.resolve().parent)
    return dataclasses.replace(cfg, source=path.resolve())
