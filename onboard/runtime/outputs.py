"""Mission outputs: summary.json, the map at start and end (PNG), the map over the mission (GIF)
and GeoJSON of the search area, geofence, track and detections; where the planner's last map is
not TTA's estimate (the union flight rule), the estimate at the end too (estimate_end.png).

Drawing uses OpenCV (onboard.runtime.map_render: header, legend); the GIF is assembled with
Pillow. The one input is the mission's frozen record (onboard.runtime.records.MissionResult:
trajectory, per-step counts, detections, map versions saved under maps/, flight statistics), so
it also works for a resumed mission; nothing here reads the mission loop's state.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from onboard.core.episode import EpisodeState
from onboard.core.metrics import (
    BENCH_FIGURES,
    BENCH_KEYS,
    aggregate,
    episode_metrics,
    explored_fraction,
    rmse,
    steps_to_first,
)
from onboard.core.sensor import observing_cells
from onboard.runtime.map_render import (
    PALETTE_COLOURS,
    FrameInfo,
    FrameRenderer,
    colour_map,
    map_version_words,
)
from onboard.runtime.records import MissionResult
from onboard.runtime.run_dir import RunDir

GIF_FRAMES = 48
GIF_FRAME_MS = 150
GIF_COLOURS = 160  # one palette for the whole GIF ...
GIF_SCALE_COLOURS = 32  # ... of which the colour scale


def map_at(versions: list[int], step: int) -> int:
    """The map version (its apply step) in use at `step`."""
    return max(v for v in versions if v <= step)


def _load_map(run: RunDir, version: int) -> np.ndarray:
    return np.asarray(np.load(run.map_file(version)), dtype=np.float64)


def _load_estimate(run: RunDir, version: int) -> np.ndarray:
    """TTA's estimate behind map `version`: its estimate file where the planner flew another map
    (the union flight rule), else the map flown itself - the map the bench's RMSE columns score."""
    path = run.estimate_file(version)
    return np.asarray(np.load(path), dtype=np.float64) if path.exists() else _load_map(run, version)


def gt_metrics(r: MissionResult) -> tuple[dict[str, Any], EpisodeState | None]:
    """Bench figures for the flown trajectory. Targets found need ground truth (simulation)."""
    traj = list(r.trajectory)
    initial = _load_map(r.run_dir, 0)
    figures: dict[str, Any] = {"found_pct": None, "found_pct_bot5": None, "found_pct_bot2": None}
    state = None
    if not traj:  # ended before the first measurement (no vehicle, refused take-off ...)
        figures.update(
            {
                "episodes": 1,
                "steps_to_first_mean": None,
                "explored_pct": 0.0,
                "rmse_first": None,
                "rmse_mid": None,
                "rmse_last": None,
                "rmse_flown_last": None,
            }
        )
        return figures, None
    if r.gt_targets is not None:
        state = EpisodeState(
            targets=r.gt_targets, start=traj[0], budget=r.budget, connectivity=r.connectivity
        )
        for cell in traj[1:]:
            state.step(cell)
        m = episode_metrics(state, initial_map=initial)
        figures["rmse_flown_last"] = None
        if r.gt_map is not None:  # as the bench: rmse_* score the estimate, rmse_flown_last the map flown
            mid = min(r.budget // 2, len(traj) - 1)
            for key, step in (("first", 0), ("mid", mid), ("last", len(traj) - 1)):
                version = map_at(list(r.map_versions), step)
                setattr(m, f"rmse_{key}", rmse(_load_estimate(r.run_dir, version), r.gt_map))
            last = map_at(list(r.map_versions), len(traj) - 1)
            figures["rmse_flown_last"] = rmse(_load_map(r.run_dir, last), r.gt_map)
        if len(state.targets):
            figures.update(aggregate([m]))
        else:
            figures.update({k: v for k, v in aggregate([m]).items() if not k.startswith("found_pct")})
    else:
        figures.update(
            {"episodes": 1, "rmse_first": None, "rmse_mid": None, "rmse_last": None, "rmse_flown_last": None}
        )
    figures["steps_to_first_mean"] = steps_to_first(list(r.counts))  # from the measurements, not the truth
    figures["explored_pct"] = 100.0 * explored_fraction(traj, r.grid.n)  # the bench's definition
    return figures, state


def mission_summary(r: MissionResult) -> dict[str, Any]:
    """summary.json: what this mission did (top level) and the same flight in the bench's format.

    A single mission is one episode, so figures over a share of episodes (bottom 5 % / 2 %) do
    not exist for it: they appear only in `bench`, as null, where the bench format needs them.
    """
    figures, state = gt_metrics(r)
    tta = r.tta or {}
    wall_s = round(r.wall_s, 3)
    bench = {
        "suite": "mission",
        "split": r.name,
        "planner": r.planner,
        "budget": r.budget,
        "tta": r.tta is not None,
        **{k: figures.get(k) for k in BENCH_FIGURES},
        "found_pct_bot5": None,
        "found_pct_bot2": None,
        "episodes": 1,
        "wall_s": wall_s,
    }
    summary = {
        "mission": r.name,
        "planner": r.planner,
        "budget": r.budget,
        "tta": r.tta is not None,
        "steps": r.steps,
        "end_reason": None if r.end_reason is None else r.end_reason.value,
        "end_detail": r.end_detail,
        "sessions": r.sessions,
        "targets_detected": len(r.detections),
        "targets_total": None if state is None else len(state.targets),
        "found_pct": figures.get("found_pct"),
        "steps_to_first_target": figures.get("steps_to_first_mean"),
        "explored_pct": figures.get("explored_pct"),
        **{k: figures.get(k) for k in ("rmse_first", "rmse_mid", "rmse_last", "rmse_flown_last")},
        "flight_time_s": round(r.flight_time_s, 2),
        "distance_m": round(r.distance_m, 1),
        "min_battery_pct": r.min_battery_pct,
        "tta_updates_applied": tta.get("tta_updates_applied", 0),
        "tta_fallbacks": tta.get("tta_fallbacks", 0),
        **{
            k: v
            for k, v in tta.items()
            if k not in ("tta_updates_applied", "tta_fallbacks", "staleness_steps")
        },
        "loop_lag_max_ms": round(r.loop_lag_max_ms, 3),
        **{k: v for k, v in r.loop_lag.items() if k != "loop_lag_max_ms"},
        "fusion": r.fusion,
        "detector_garbage_lines": r.detector_garbage_lines,
        "clock_speedup": r.clock_speedup,
        "wall_s": wall_s,
        "bench": {k: bench[k] for k in BENCH_KEYS},
    }
    return summary


# drawing ----------------------------------------------------------------------------------
def frame_renderer(r: MissionResult) -> FrameRenderer:
    return FrameRenderer(
        r.grid.frame_px, r.name, r.planner, r.satellite_rgb, has_ground_truth=r.gt_targets is not None
    )


def render_frame(
    r: MissionResult,
    step: int,
    gt_found: set[int] | None = None,
    renderer: FrameRenderer | None = None,
    estimate: bool = False,
) -> np.ndarray:
    """RGB image of the map in use at `step`, the track so far, detections so far, with header and
    legend; `estimate`: TTA's estimate behind that map instead of the map flown."""
    renderer = renderer or frame_renderer(r)
    versions = list(r.map_versions)
    version = map_at(versions, step)
    traj = r.trajectory[: step + 1]
    centres = r.grid.centres_px
    track = np.array([[int(centres[c]), int(centres[rr])] for rr, c in traj], np.int32).reshape(-1, 2)
    detections = []
    for d in r.detections:
        if d.step <= step:
            row, col = r.grid.latlon_to_pixel(d.lat, d.lon)
            detections.append((int(col), int(row)))
    targets = []
    if r.gt_targets is not None:
        found = gt_found or set()
        targets = [(int(tc), int(tr), t in found) for t, (tr, tc) in enumerate(r.gt_targets)]
    info = FrameInfo(
        step=step,
        budget=r.budget,
        map_words=map_version_words(versions, version) + (" - TTA's estimate" if estimate else ""),
        track_px=track,
        detections_px=detections,
        targets_px=targets,
    )
    score_map = (_load_estimate if estimate else _load_map)(r.run_dir, version)
    return renderer.frame(score_map, info)


def gif_steps(last: int, versions: list[int]) -> list[int]:
    """Frames: evenly spaced steps, every map change, and the last step."""
    even = np.linspace(0, last, min(GIF_FRAMES, last + 1)).astype(int).tolist()
    return sorted(set(even) | {v for v in versions if v <= last} | {last})


def gif_palette(frames: list[np.ndarray]) -> Any:  # a PIL palette image
    """One palette for the whole GIF: the legend's symbol colours and the colour scale exactly,
    the rest from a median cut of the first, middle and last frames."""
    from PIL import Image

    fixed = np.array(PALETTE_COLOURS, np.uint8).reshape(-1, 3)
    scale = colour_map(np.linspace(0.0, 1.0, GIF_SCALE_COLOURS)[None, :])[0]
    sample = np.vstack([frames[0], frames[len(frames) // 2], frames[-1]])
    rest = GIF_COLOURS - len(fixed) - len(scale)
    cut = Image.fromarray(sample).quantize(rest, method=Image.Quantize.MEDIANCUT)
    cut_colours = np.array((cut.getpalette() or [])[: 3 * rest], np.uint8).reshape(-1, 3)
    colours = np.vstack([fixed, scale, cut_colours])
    palette = Image.new("P", (1, 1))
    palette.putpalette(colours.reshape(-1).tolist())
    return palette


def write_gif(frames: list[np.ndarray], path: Path) -> None:
    """One palette for all frames and no dithering, so unchanged pixels stay identical from frame
    to frame; the writer then stores each frame as its changed rectangle with unchanged pixels
    transparent (Pillow's optimize). The 256-step demo: about 1 MB instead of 6."""
    from PIL import Image

    palette = gif_palette(frames)
    images = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=GIF_FRAME_MS, loop=0, optimize=True
    )


def write_outputs(r: MissionResult, summary: dict[str, Any]) -> dict[str, Path]:
    """Writes summary.json and, once the mission has a measurement, the maps, GIF and GeoJSON.
    Returns the files written (a mission that ended before its first measurement has no maps)."""
    run = r.run_dir
    last = r.measured - 1
    paths = {"summary": run.summary, "events": run.events}
    paths["summary"].write_text(json.dumps(summary, indent=2))
    if last < 0:
        return paths
    paths.update(run.outputs())
    found_at = _gt_found_steps(r)
    renderer = frame_renderer(r)
    for key, step in (("map_start", 0), ("map_end", last)):
        frame = render_frame(r, step, found_at(step), renderer)
        cv2.imwrite(str(paths[key]), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    if run.estimate_file(map_at(list(r.map_versions), last)).exists():  # the planner flew another map
        paths["estimate_end"] = run.estimate_end
        frame = render_frame(r, last, found_at(last), renderer, estimate=True)
        cv2.imwrite(str(run.estimate_end), cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    frames = [render_frame(r, s, found_at(s), renderer) for s in gif_steps(last, list(r.map_versions))]
    write_gif(frames, paths["gif"])
    paths["geojson"].write_text(json.dumps(geojson(r)))
    return paths


def _gt_found_steps(r: MissionResult) -> Callable[[int], set[int] | None]:
    """step -> set of ground-truth targets found by then (None without ground truth)."""
    if r.gt_targets is None:
        return lambda step: None
    traj = list(r.trajectory)
    first_seen: dict[int, int] = {}
    for t, (row, col) in enumerate(np.asarray(r.gt_targets, float).reshape(-1, 2)):
        cells = set(observing_cells(row, col, r.grid.n, r.grid.frame_px))
        hit = next((i for i, cell in enumerate(traj) if cell in cells), None)
        if hit is not None:
            first_seen[t] = hit
    return lambda step: {t for t, i in first_seen.items() if i <= step}


def geojson(r: MissionResult) -> dict[str, Any]:
    def ring(latlons: Iterable[tuple[float, float]]) -> list[list[list[float]]]:
        pts = [[lon, lat] for lat, lon in latlons]
        return [pts + [pts[0]]]

    feats = [
        {
            "type": "Feature",
            "properties": {"kind": "search_area", "name": r.name},
            "geometry": {"type": "Polygon", "coordinates": ring(r.grid.bounds.polygon())},
        },
        {
            "type": "Feature",
            "properties": {"kind": "geofence", "margin_m": r.fence_margin_m},
            "geometry": {"type": "Polygon", "coordinates": ring(r.fence_polygon)},
        },
        {
            "type": "Feature",
            "properties": {"kind": "track", "source": "telemetry"},
            "geometry": {
                "type": "LineString",
                "coordinates": [[lon, lat, alt] for _, lat, lon, alt in r.track],
            },
        },
        {
            "type": "Feature",
            "properties": {"kind": "cells_visited", "steps": r.steps},
            "geometry": {
                "type": "LineString",
                "coordinates": [list(reversed(r.grid.cell_to_latlon(c))) for c in r.trajectory],
            },
        },
    ]
    for d in r.detections:
        props = {k: v for k, v in d.to_json().items() if k not in ("lat", "lon")}
        feats.append(
            {
                "type": "Feature",
                "properties": {"kind": "detection", **props},
                "geometry": {"type": "Point", "coordinates": [d.lon, d.lat]},
            }
        )
    return {"type": "FeatureCollection", "features": feats}
