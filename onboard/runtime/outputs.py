"""Mission outputs: summary.json, the map at start and end (PNG), the map over the mission (GIF)
and GeoJSON of the search area, geofence, track and detections.

Drawing uses OpenCV; the GIF is assembled with Pillow. Everything is rebuilt from what the loop
recorded (trajectory, per-step counts, map versions saved under maps/), so it also works for a
resumed mission.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from onboard.core.episode import EpisodeState
from onboard.core.metrics import BENCH_FIGURES, aggregate, episode_metrics, rmse, steps_to_first
from onboard.core.sensor import observed_mask, observing_cells

if TYPE_CHECKING:
    from onboard.runtime.mission import MissionRunner

HEADER_PX = 30
GIF_FRAMES = 48
GIF_FRAME_MS = 150


def map_at(versions: list[int], step: int) -> int:
    """The map version (its apply step) in use at `step`."""
    return max(v for v in versions if v <= step)


def _load_map(out: Path, version: int) -> np.ndarray:
    return np.load(out / "maps" / f"map_{version:04d}.npy")


def gt_metrics(r: MissionRunner) -> tuple[dict, EpisodeState | None]:
    """Bench figures for the flown trajectory. Targets found need ground truth (simulation)."""
    traj = [tuple(c) for c in r.state.trajectory[: len(r.counts)]]
    initial = _load_map(r.out, 0)
    figures: dict = {"found_pct": None, "found_pct_bot5": None, "found_pct_bot2": None}
    state = None
    if not traj:  # ended before the first measurement (no vehicle, refused take-off ...)
        figures.update({"episodes": 1, "steps_to_first_mean": None, "explored_pct": 0.0,
                        "rmse_first": None, "rmse_mid": None, "rmse_last": None})  # fmt: skip
        return figures, None
    if r.p.gt_targets is not None:
        state = EpisodeState(targets=r.p.gt_targets, start=traj[0], budget=r.cfg.budget,
                             connectivity=r.state.connectivity)  # fmt: skip
        for cell in traj[1:]:
            state.step(cell)
        m = episode_metrics(state, initial_map=initial)
        if r.p.gt_map is not None:
            mid = min(r.cfg.budget // 2, len(traj) - 1)
            for key, step in (("first", 0), ("mid", mid), ("last", len(traj) - 1)):
                setattr(m, f"rmse_{key}", rmse(_load_map(r.out, map_at(r.map_versions, step)), r.p.gt_map))
        if len(state.targets):
            figures = aggregate([m])
        else:
            figures.update({k: v for k, v in aggregate([m]).items() if not k.startswith("found_pct")})
    else:
        figures.update({"episodes": 1, "rmse_first": None, "rmse_mid": None, "rmse_last": None})
    figures["steps_to_first_mean"] = steps_to_first(r.counts)  # from the measurements, not the truth
    figures["explored_pct"] = 100.0 * float(observed_mask(traj, r.grid.n).mean())
    return figures, state


def mission_summary(r: MissionRunner) -> dict:
    figures, state = gt_metrics(r)
    tta = r.scheduler.stats.report() if r.scheduler is not None else {}
    summary = {
        "suite": "mission",
        "split": r.cfg.name,
        "planner": r.cfg.planner,
        "budget": r.cfg.budget,
        "tta": r.scheduler is not None,
        "episodes": 1,
        **{k: figures.get(k) for k in BENCH_FIGURES},
        "wall_s": round(r.wall_s, 3),
        "steps": r.state.steps_taken,
        "end_reason": r.end_reason,
        "end_detail": r.end_detail,
        "sessions": r.session,
        "flight_time_s": round(r.flight.flight_time_s, 2),
        "distance_m": round(r.flight.distance_m, 1),
        "min_battery_pct": r.flight.min_battery_pct,
        "targets_detected": len(r.detections),
        "targets_total": None if state is None else len(state.targets),
        "tta_updates_applied": tta.get("tta_updates_applied", 0),
        "tta_fallbacks": tta.get("tta_fallbacks", 0),
        **{
            k: v
            for k, v in tta.items()
            if k not in ("tta_updates_applied", "tta_fallbacks", "staleness_steps")
        },
        "loop_lag_max_ms": round(max(r.lag_prev_max_ms, 1000.0 * r.lag.max_lag_s), 3),
        **{k: v for k, v in r.lag.report().items() if k != "loop_lag_max_ms"},
        "fusion": vars(r.fusion.stats),
        "detector_garbage_lines": r.p.source.stats.garbage,
        "clock_speedup": getattr(r.clock, "speedup", 1.0),
    }
    return summary


# drawing ----------------------------------------------------------------------------------
def render_frame(r: MissionRunner, step: int, gt_found: set[int] | None = None) -> np.ndarray:
    """RGB image of the map in use at `step`, the track so far and the detections so far."""
    px = r.grid.frame_px
    version = map_at(r.map_versions, step)
    m = _load_map(r.out, version)
    heat = cv2.applyColorMap((np.clip(m, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)
    heat = cv2.resize(
        heat, (px, px), interpolation=cv2.INTER_NEAREST
    )  # one block per cell: what the planner sees
    if r.p.satellite_rgb is not None:
        sat = cv2.cvtColor(np.ascontiguousarray(r.p.satellite_rgb[..., :3]), cv2.COLOR_RGB2BGR)
        img = cv2.addWeighted(cv2.resize(sat, (px, px)), 0.45, heat, 0.55, 0)
    else:
        img = heat
    traj = r.state.trajectory[: min(step + 1, len(r.counts))]
    pts = np.array([[int(r.grid.centres_px[c]), int(r.grid.centres_px[rr])] for rr, c in traj], np.int32)
    if len(pts) > 1:
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, (255, 255, 255), 2, cv2.LINE_AA)
    if len(pts):
        cv2.circle(img, tuple(int(v) for v in pts[0]), 6, (80, 220, 80), 2, cv2.LINE_AA)
        cv2.circle(img, tuple(int(v) for v in pts[-1]), 7, (255, 200, 0), -1, cv2.LINE_AA)
    if r.p.gt_targets is not None:
        for t, (tr, tc) in enumerate(r.p.gt_targets):
            colour = (0, 255, 0) if gt_found and t in gt_found else (200, 200, 200)
            cv2.drawMarker(img, (int(tc), int(tr)), colour, cv2.MARKER_TILTED_CROSS, 9, 1, cv2.LINE_AA)
    for d in r.detections:
        if d["step"] <= step:
            row, col = r.grid.latlon_to_pixel(d["lat"], d["lon"])
            cv2.circle(img, (int(col), int(row)), 9, (0, 255, 255), 2, cv2.LINE_AA)
    header = np.zeros((HEADER_PX, px, 3), np.uint8)
    found = sum(1 for d in r.detections if d["step"] <= step)
    text = f"step {step}/{r.cfg.budget}  map v@{version}  detected {found}  {r.cfg.planner}"
    cv2.putText(header, text, (6, 21), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return cv2.cvtColor(np.vstack([header, img]), cv2.COLOR_BGR2RGB)


def write_outputs(r: MissionRunner, summary: dict) -> dict[str, Path]:
    from PIL import Image

    out = r.out
    last = len(r.counts) - 1
    paths = {"summary": out / "summary.json", "map_start": out / "map_start.png", "map_end": out / "map_end.png",
             "gif": out / "mission.gif", "geojson": out / "mission.geojson", "events": out / "events.jsonl"}  # fmt: skip
    paths["summary"].write_text(json.dumps(summary, indent=2))
    if last < 0:
        return paths
    found_at = _gt_found_steps(r)
    cv2.imwrite(str(paths["map_start"]), cv2.cvtColor(render_frame(r, 0, found_at(0)), cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(paths["map_end"]), cv2.cvtColor(render_frame(r, last, found_at(last)), cv2.COLOR_RGB2BGR))
    steps = sorted(set(np.linspace(0, last, min(GIF_FRAMES, last + 1)).astype(int).tolist()) | set(
        v for v in r.map_versions if v <= last))  # fmt: skip
    # Fast-octree palettes per frame: Pillow's default quantiser takes ~0.1 s per textured frame.
    frames = [Image.fromarray(render_frame(r, s, found_at(s))).quantize(192, method=Image.Quantize.FASTOCTREE)
              for s in steps]  # fmt: skip
    frames[0].save(paths["gif"], save_all=True, append_images=frames[1:], duration=GIF_FRAME_MS, loop=0,
                   optimize=False)  # fmt: skip
    paths["geojson"].write_text(json.dumps(geojson(r)))
    return paths


def _gt_found_steps(r: MissionRunner):
    """step -> set of ground-truth targets found by then (None without ground truth)."""
    if r.p.gt_targets is None:
        return lambda step: None
    traj = [tuple(c) for c in r.state.trajectory[: len(r.counts)]]
    first_seen: dict[int, int] = {}
    for t, (row, col) in enumerate(np.asarray(r.p.gt_targets, float).reshape(-1, 2)):
        cells = set(observing_cells(row, col, r.grid.n, r.grid.frame_px))
        hit = next((i for i, cell in enumerate(traj) if cell in cells), None)
        if hit is not None:
            first_seen[t] = hit
    return lambda step: {t for t, i in first_seen.items() if i <= step}


def geojson(r: MissionRunner) -> dict:
    def ring(latlons):
        pts = [[lon, lat] for lat, lon in latlons]
        return [pts + [pts[0]]]

    feats = [
        {"type": "Feature", "properties": {"kind": "search_area", "name": r.cfg.name},
         "geometry": {"type": "Polygon", "coordinates": ring(r.grid.bounds.polygon())}},
        {"type": "Feature", "properties": {"kind": "geofence", "margin_m": r.fence.margin_m},
         "geometry": {"type": "Polygon", "coordinates": ring(r.fence.polygon())}},
        {"type": "Feature", "properties": {"kind": "track", "source": "telemetry"},
         "geometry": {"type": "LineString", "coordinates": [[lon, lat, alt] for _, lat, lon, alt in r.flight.track]}},
        {"type": "Feature", "properties": {"kind": "cells_visited", "steps": r.state.steps_taken},
         "geometry": {"type": "LineString", "coordinates": [list(reversed(r.grid.cell_to_latlon(c)))
                                                              for c in r.state.trajectory[: len(r.counts)]]}},
    ]  # fmt: skip
    for d in r.detections:
        feats.append({"type": "Feature", "properties": {"kind": "detection", **{k: d[k] for k in d if k not in ("lat", "lon")}},
                      "geometry": {"type": "Point", "coordinates": [d["lon"], d["lat"]]}})  # fmt: skip
    return {"type": "FeatureCollection", "features": feats}
