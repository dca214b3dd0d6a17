"""AVS-Bench suites from the real validation data (../shared/data/avs-bench).

- `avs-bench`: the 4,000-episode val_in / val_out target sets. No maps ship for them, so only
  map-free planners run there.
- `avs-gt`: the 776 ground-truth score maps with their targets (planners get the GT map).

Starts, as the reference evaluation: the names MSK_0001..MSK_0776 of envs_val_starts.json in
REVERSE order, entry `i % 776` for episode i, snapped to the nearest grid node. The lawnmower
always starts top-left (the planner overrides the start).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from onboard.core.grid import BORDER_PX, FRAME_PX, GRID_N, nearest_cell
from onboard.core.scoremap import min_max_normalise
from onboard.core.sensor import observing_cells
from onboard.errors import UserError

TARGET_VALUE = 208  # target squares drawn into the GT maps
SPLITS = {"val_in": "search_val_in.json", "val_out": "search_val_out.json"}
GT_DIR = "gt_maps_with_targets"


def find_data_dir(explicit: str | os.PathLike[str] | None = None) -> Path:
    """The AVS-Bench folder: --data, $SEARCHTTA_AVS_BENCH, or shared/data/avs-bench beside the repo."""
    candidates = []
    if explicit:
        candidates.append(Path(explicit))
    elif os.environ.get("SEARCHTTA_AVS_BENCH"):
        candidates.append(Path(os.environ["SEARCHTTA_AVS_BENCH"]))
    else:
        here = Path(__file__).resolve()
        for base in [Path.cwd(), *Path.cwd().parents, *here.parents]:
            candidates += [base / "shared/data/avs-bench", base / "../shared/data/avs-bench"]
    for c in candidates:
        if (c / "envs_val_starts.json").is_file():
            return c.resolve()
    where = candidates[0] if explicit or len(candidates) == 1 else "shared/data/avs-bench beside the repo"
    raise UserError(
        f"AVS-Bench data not found at {where}: the folder holds envs_val_starts.json, search_val_in.json, "
        f"search_val_out.json and {GT_DIR}/ (docs/bench.md, Data); fetch it with `searchtta data get "
        "avs-bench --out DIR`, then give --data DIR or $SEARCHTTA_AVS_BENCH"
    )


def _load_json(path: Path) -> object:  # whatever the JSON holds: callers check its shape
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{path}: file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: not valid JSON ({exc})") from None


def load_starts(data_dir: Path) -> list[tuple[int, int]]:
    """Start cells in the reference order (reversed name list), snapped to grid nodes."""
    raw = _load_json(data_dir / "envs_val_starts.json")
    if not isinstance(raw, dict) or not raw:
        raise UserError(f"{data_dir / 'envs_val_starts.json'}: expected a non-empty object")
    names = sorted(raw)[::-1]
    try:
        return [nearest_cell(float(raw[k][0]), float(raw[k][1])) for k in names]
    except (TypeError, ValueError, IndexError, KeyError):
        raise UserError(f"{data_dir / 'envs_val_starts.json'}: entries must be [row, col]") from None


@dataclass
class Episode:
    index: int
    name: str
    targets: np.ndarray  # [row, col] in the 512 frame
    start: tuple[int, int]
    gt_path: str | None = None  # avs-gt only: the PNG holding map + targets


def load_target_set(data_dir: Path, split: str) -> list[dict[str, Any]]:
    if split not in SPLITS:
        raise UserError(f"unknown split {split!r} for avs-bench; choose one of {', '.join(SPLITS)}")
    path = data_dir / SPLITS[split]
    entries = _load_json(path)
    if not isinstance(entries, list):
        raise UserError(f"{path}: expected a JSON list of episodes")
    for i, e in enumerate(entries):
        tp = e.get("target_positions") if isinstance(e, dict) else None
        if not isinstance(tp, list) or not all(
            isinstance(p, list) and len(p) == 2 and all(isinstance(v, int | float) for v in p) for p in tp
        ):
            raise UserError(f"{path}: episode {i}: target_positions must be a list of [row, col]")
    return entries


def avs_bench_episodes(data_dir: Path, split: str) -> list[Episode]:
    starts = load_starts(data_dir)
    entries = load_target_set(data_dir, split)
    return [
        Episode(
            i,
            str(e.get("sat_key", i)),
            np.asarray(e["target_positions"], float).reshape(-1, 2),
            starts[i % len(starts)],
        )
        for i, e in enumerate(entries)
    ]


def avs_gt_episodes(data_dir: Path) -> list[Episode]:
    starts = load_starts(data_dir)
    gt_dir = data_dir / GT_DIR
    files = sorted(gt_dir.glob("MSK_*.png"))
    if not files:
        raise UserError(f"{gt_dir}: no MSK_*.png ground-truth maps")
    return [
        Episode(i, f.name, np.zeros((0, 2)), starts[i % len(starts)], str(f)) for i, f in enumerate(files)
    ]


def load_gt_map(path: str, n: int = GRID_N) -> tuple[np.ndarray, np.ndarray]:
    """(24x24 planner map in [0,1], targets [row, col]) from a ground-truth PNG.

    Pixel value = score x 100; 9x9 squares of 208 mark targets (the centre of each connected
    component). Target squares are filled with the median score of the ring around them, the
    frame is area-averaged to n x n and min-max normalised (no blur: it is already the truth).
    """
    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise UserError(f"{path}: not a readable image")
    grey = img if img.ndim == 2 else img[..., 0]
    if grey.shape != (FRAME_PX, FRAME_PX):
        raise UserError(f"{path}: expected {FRAME_PX}x{FRAME_PX}, got {grey.shape[1]}x{grey.shape[0]}")
    mask = (grey == TARGET_VALUE).astype(np.uint8)
    count, labels, _, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    targets = np.array([[round(cy), round(cx)] for cx, cy in centroids[1:]], float).reshape(-1, 2)
    score = grey.astype(np.float32) / 100.0
    if count > 1:
        ring = cv2.dilate(mask, np.ones((3, 3), np.uint8)).astype(bool) & ~mask.astype(bool)
        ring_labels = cv2.dilate(labels.astype(np.float32), np.ones((3, 3), np.uint8)).astype(int)
        for k in range(1, count):
            vals = score[ring & (ring_labels == k)]
            score[labels == k] = float(np.median(vals)) if vals.size else 0.0
    small = cv2.resize(score, (n, n), interpolation=cv2.INTER_AREA)
    return min_max_normalise(small), targets


def path_free_bound(
    score_map: np.ndarray, targets: np.ndarray, budget: int, border_px: int = BORDER_PX
) -> float:
    """Found fraction if the top B+1 cells of the map were visited (the start plus B moves'
    worth of cells, no path constraint; ties by row-major order): an upper bound on what any
    planner flying this map can expect."""
    if len(targets) == 0:
        return float("nan")
    n = score_map.shape[0]
    order = np.argsort(-np.asarray(score_map, float).ravel(), kind="stable")[: budget + 1]
    chosen = {(int(i) // n, int(i) % n) for i in order}
    seen = [any(c in chosen for c in observing_cells(r, c, n, border=border_px)) for r, c in targets]
    return float(np.mean(seen))
