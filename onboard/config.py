"""Typed, validated configuration: device profiles (profiles/*.yaml) and missions (mission YAML).

Every field is checked when the file is read; a bad value raises `UserError` with one line that
names the file and the field, e.g. ``mission.yaml: budget: must be a positive integer, got -3``.
Relative paths in a mission are resolved against the mission file's directory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from onboard.config_yaml import ConfigError, _read_yaml, _Section
from onboard.core.sppp import DEFAULT_TTA_MODE, TTA_MODES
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


# --------------------------------------------------------------------------------------------
# Missions
# --------------------------------------------------------------------------------------------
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

    split: str = "out"
    index: int = 0
    seed: int = 0


@dataclass(frozen=True)
class FlightConfig:
    altitude_m: float = 60.0
    speed_m_s: float = 12.0
    arrival_radius_m: float = 3.0
    arrival_timeout_s: float = 60.0  # clock seconds beyond the leg's expected flight time: then stuck
    ready_timeout_s: float = 60.0
    takeoff_timeout_s: float = 120.0
    # Sense only once over the cell and slower than this: the footprint is then centred on the cell
    # (PX4 is still ~3 m out at 4-5 m/s while it brakes). 2 m/s is 4 mm of blur at 1/500 s.
    sense_max_speed_m_s: float = 2.0
    max_transit_m: float = 2000.0  # refuse to arm farther than this from the search area
    endurance_min: float = 25.0  # flight time on a full battery (a typical camera quadrotor)
    energy_check: str = "refuse"  # refuse | cap (lower the budget to what fits) | off


@dataclass(frozen=True)
class TTAConfig:
    enabled: bool = True
    period_steps: int | None = None  # None: from the device profile
    deadline_s: float | None = None  # None: from the device profile (real seconds)
    on_positive: bool = True
    mode: str = DEFAULT_TTA_MODE  # onboard (robust, held-out acceptance) | reference (the paper's step)


@dataclass(frozen=True)
class SafetyConfig:
    battery_reserve_pct: float = 20.0
    geofence_margin_m: float = 30.0
    max_altitude_m: float = 120.0
    link_timeout_s: float = 3.0
    planner_stall_s: float = 5.0  # real seconds a planner call may take
    hold_before_rtl_s: float = 5.0
    software_fence_only: bool = False  # fly even if PX4 discarded the uploaded fence (logged loudly)


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole intrinsics of the detector's camera (pixels); nadir mount, image top = vehicle nose."""

    fx: float = 800.0
    fy: float = 800.0
    cx: float = 640.0
    cy: float = 360.0


@dataclass(frozen=True)
class DetectionsConfig:
    source: str = "sim"  # sim: reference sensor over known targets; udp: external detector
    udp_port: int = 14600
    min_confidence: float = 0.5
    dedupe_radius_m: float = 5.0
    # What the detector is known to do; TTA's likelihood takes false positives as a floor (the
    # defaults are the paper's perfect sensor).
    recall: float = 1.0
    false_positives_per_step: float = 0.0
    camera: CameraConfig = field(default_factory=CameraConfig)


@dataclass(frozen=True)
class SimConfig:
    targets: tuple[tuple[float, float], ...] = ()  # ground truth [row, col] px, for the sim sensor
    speedup: float = 50.0
    climb_rate_m_s: float = 2.0


@dataclass(frozen=True)
class GcsConfig:
    """What the ground station is told over the vehicle's MAVLink link (MAVLink vehicles only)."""

    enabled: bool = True
    text_rate_hz: float = 2.0  # STATUSTEXT lines a second, sustained (bursts of GCS_TEXT_BURST)
    progress_period_s: float = 1.0  # NAMED_VALUE_INT / _FLOAT progress, wall seconds
    computer_status_period_s: float = 2.0  # ONBOARD_COMPUTER_STATUS, wall seconds (0: not sent)


@dataclass(frozen=True)
class LiveMapConfig:
    """The read-only live map web page (onboard/runtime/live_map.py)."""

    enabled: bool = False
    host: str = "127.0.0.1"
    port: int = 8765
    token: str | None = None  # None: none on loopback, a random one on any other address


@dataclass(frozen=True)
class MissionConfig:
    name: str
    area: AreaConfig | None  # None: from the scenario
    query: QueryConfig
    bundle: Path | None  # model bundle directory; None: the compact bundle shipped with the package
    planner: str = "is"
    budget: int = 256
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
    output_dir: Path = Path("runs/mission")
    scenario: ScenarioConfig | None = None
    gt_map: Path | None = None  # optional (24, 24) .npy ground-truth map, for RMSE
    source: Path | None = None  # the mission file itself


def _cell(s: _Section, key: str) -> tuple[int, int] | None:
    v = s._get(key, None, False)
    if v is None:
        return None
    if not (
        isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) and not isinstance(x, bool) for x in v)
    ):
        raise s.error(key, f"must be [row, col] integers, got {v!r}")
    if not all(0 <= x < 24 for x in v):
        raise s.error(key, f"must lie in the 24x24 grid (0..23), got {v!r}")
    return int(v[0]), int(v[1])


def _targets(s: _Section, base: Path) -> tuple[tuple[float, float], ...]:
    if s.has("targets") and s.has("targets_file"):
        raise s.error("targets", "give either targets or targets_file, not both")
    raw = s._get("targets", None, False)
    if s.has("targets_file"):
        p = s.path("targets_file", base)
        try:
            import json

            raw = json.loads(p.read_text())
        except (OSError, ValueError) as exc:
            raise s.error("targets_file", f"cannot read JSON targets: {exc}") from None
        raw = raw.get("targets") if isinstance(raw, dict) else raw
    if raw is None:
        return ()
    ok = isinstance(raw, list) and all(
        isinstance(t, list) and len(t) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                      and math.isfinite(x) and 0 <= x < 512 for x in t)
        for t in raw
    )  # fmt: skip
    if not ok:
        raise s.error("targets", "must be a list of [row, col] pixel positions in 0..511")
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


def _port(s: _Section, key: str, default: int) -> int:
    port = s._get(key, default, False)
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise s.error(key, f"must be a port number 1..65535, got {port!r}")
    return port


def _gcs(g: _Section) -> GcsConfig:
    gcs = GcsConfig(
        enabled=g.boolean("enabled", True),
        text_rate_hz=g.num("text_rate_hz", 2.0, lo=0.0, lo_open=True, hi=20.0),
        progress_period_s=g.num("progress_period_s", 1.0, lo=0.1),
        computer_status_period_s=g.num("computer_status_period_s", 2.0, lo=0.0),
    )
    g.check_unknown()
    return gcs


def _live_map(lm: _Section) -> LiveMapConfig:
    import ipaddress

    host = lm.text("host", "127.0.0.1")
    if host != "localhost":
        try:
            ipaddress.ip_address(host)
        except ValueError:
            raise lm.error(
                "host", f"must be an IP address (127.0.0.1, 0.0.0.0, ...) or localhost, got {host!r}"
            ) from None
    token = lm.text("token")
    if token is not None and len(token) < 8:
        raise lm.error("token", "must be at least 8 characters")
    live_map = LiveMapConfig(enabled=lm.boolean("enabled", False), host=host, port=_port(lm, "port", 8765),
                             token=token)  # fmt: skip
    lm.check_unknown()
    return live_map


def parse_mission(data: Any, where: str, base: Path) -> MissionConfig:
    """Validate a mission mapping (as read from YAML). `base` resolves relative paths."""
    s = _Section(data, where)
    scenario = None
    if s.has("scenario"):
        sc = s.sub("scenario")
        sy = sc.sub("synthavs")
        if not sc.has("synthavs"):
            raise sc.error("synthavs", "is required (split, index, seed of a SynthAVS episode)")
        idx = sy._get("index", 0, False)
        if isinstance(idx, bool) or not isinstance(idx, int) or idx < 0:
            raise sy.error("index", f"must be a non-negative integer, got {idx!r}")
        seed_ = sy._get("seed", 0, False)
        if isinstance(seed_, bool) or not isinstance(seed_, int):
            raise sy.error("seed", f"must be an integer, got {seed_!r}")
        scenario = ScenarioConfig(
            split=sy.text("split", "out", choices=SYNTHAVS_SPLITS), index=idx, seed=seed_
        )
        sy.check_unknown()
        sc.check_unknown()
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

    f = s.sub("flight")
    flight = FlightConfig(
        altitude_m=f.num("altitude_m", 60.0, lo=0.0, lo_open=True),
        speed_m_s=f.num("speed_m_s", 12.0, lo=0.0, lo_open=True, hi=30.0),
        arrival_radius_m=f.num("arrival_radius_m", 3.0, lo=0.0, lo_open=True),
        arrival_timeout_s=f.num("arrival_timeout_s", 60.0, lo=0.0, lo_open=True),
        ready_timeout_s=f.num("ready_timeout_s", 60.0, lo=0.0, lo_open=True),
        takeoff_timeout_s=f.num("takeoff_timeout_s", 120.0, lo=0.0, lo_open=True),
        sense_max_speed_m_s=f.num("sense_max_speed_m_s", 2.0, lo=0.0, lo_open=True),
        max_transit_m=f.num("max_transit_m", 2000.0, lo=0.0),
        endurance_min=f.num("endurance_min", 25.0, lo=0.0, lo_open=True),
        energy_check=f.text("energy_check", "refuse", choices=ENERGY_CHECKS),
    )
    f.check_unknown()

    t = s.sub("tta")
    tta = TTAConfig(
        enabled=t.boolean("enabled", True),
        period_steps=t.pos_int("period_steps"),
        deadline_s=t.num("deadline_s", lo=0.0, lo_open=True),
        on_positive=t.boolean("on_positive", True),
        mode=t.text("mode", DEFAULT_TTA_MODE, choices=TTA_MODES),
    )
    t.check_unknown()

    sf = s.sub("safety")
    safety = SafetyConfig(
        battery_reserve_pct=sf.num("battery_reserve_pct", 20.0, lo=0.0, hi=100.0),
        geofence_margin_m=sf.num("geofence_margin_m", 30.0, lo=0.0),
        max_altitude_m=sf.num("max_altitude_m", 120.0, lo=0.0, lo_open=True),
        link_timeout_s=sf.num("link_timeout_s", 3.0, lo=0.0, lo_open=True),
        planner_stall_s=sf.num("planner_stall_s", 5.0, lo=0.0, lo_open=True),
        hold_before_rtl_s=sf.num("hold_before_rtl_s", 5.0, lo=0.0),
        software_fence_only=sf.boolean("software_fence_only", False),
    )
    sf.check_unknown()
    if flight.altitude_m > safety.max_altitude_m:
        raise f.error("altitude_m", f"must be <= safety.max_altitude_m ({safety.max_altitude_m:g}), "
                                    f"got {flight.altitude_m:g}")  # fmt: skip

    d = s.sub("detections")
    c = d.sub("camera")
    camera = CameraConfig(**{k: c.num(k, getattr(CameraConfig, k), lo=0.0, lo_open=k.startswith("f"))
                             for k in ("fx", "fy", "cx", "cy")})  # fmt: skip
    c.check_unknown()
    port = d._get("udp_port", 14600, False)
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise d.error("udp_port", f"must be a port number 1..65535, got {port!r}")
    detections = DetectionsConfig(
        source=d.text("source", "sim", choices=("sim", "udp")),
        udp_port=port,
        min_confidence=d.num("min_confidence", 0.5, lo=0.0, hi=1.0),
        dedupe_radius_m=d.num("dedupe_radius_m", 5.0, lo=0.0),
        recall=d.num("recall", 1.0, lo=0.0, hi=1.0, lo_open=True),
        false_positives_per_step=d.num("false_positives_per_step", 0.0, lo=0.0, hi=5.0),
        camera=camera,
    )
    d.check_unknown()

    si = s.sub("sim")
    sim = SimConfig(
        targets=_targets(si, base),
        speedup=si.num("speedup", 50.0, lo=0.0, lo_open=True),
        climb_rate_m_s=si.num("climb_rate_m_s", 2.0, lo=0.0, lo_open=True),
    )
    si.used.add("targets_file")
    si.check_unknown()

    gcs, live_map = _gcs(s.sub("gcs")), _live_map(s.sub("live_map"))

    seed = s._get("seed", 0, False)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise s.error("seed", f"must be an integer, got {seed!r}")
    name = s.text("name", Path(where).stem)
    out = Path(s.text("output_dir", f"runs/{name}")).expanduser()
    cfg = MissionConfig(
        name=name,
        area=area,
        query=query,
        bundle=bundle,
        planner=s.text("planner", "is", choices=PLANNER_NAMES),
        budget=s.pos_int("budget", 256),
        start_cell=_cell(s, "start_cell"),
        seed=seed,
        flight=flight,
        tta=tta,
        safety=safety,
        detections=detections,
        sim=sim,
        gcs=gcs,
        live_map=live_map,
        profile=s.text("profile", DEFAULT_PROFILE),
        output_dir=out,
        scenario=scenario,
        gt_map=s.path("gt_map", base),
    )
    s.check_unknown()
    return cfg


def load_mission(path: str | Path) -> MissionConfig:
    """Read and validate a mission YAML file (raises ConfigError with a one-line reason)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"mission file not found: {path}")
    cfg = parse_mission(_read_yaml(path), path.name, path.resolve().parent)
    return _replace(cfg, source=path.resolve())


def _replace(cfg: MissionConfig, **changes: Any) -> MissionConfig:
    import dataclasses

    return dataclasses.replace(cfg, **changes)
