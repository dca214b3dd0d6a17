"""Search metrics (reference section 6): per episode, then aggregated over episodes."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from onboard.core.episode import EpisodeState
from onboard.core.grid import BORDER_PX, FRAME_PX, GRID_N, cell_of_pixel
from onboard.core.sensor import observed_mask

# The figures every bench / mission summary reports (architecture.md, "Bench JSON keys").
BENCH_FIGURES = (
    "found_pct",
    "found_pct_bot5",
    "found_pct_bot2",
    "steps_to_first_mean",
    "explored_pct",
    "rmse_first",
    "rmse_mid",
    "rmse_last",
)
BENCH_KEYS = ("suite", "split", "planner", "budget", "tta", "episodes", *BENCH_FIGURES, "wall_s")


@dataclass
class EpisodeMetrics:
    found: int
    total: int
    found_frac: float
    steps_to_first: int | None  # first step at which the found count is >= 1 (0: start window)
    explored_frac: float
    map_quality: float | None  # mean initial map value at the targets' cells
    rmse_first: float | None = None
    rmse_mid: float | None = None
    rmse_last: float | None = None
    # the map the planner flew at the end (the onboard union flight rule flies another map than the
    # estimate that rmse_* score; else the same figure)
    rmse_flown_last: float | None = None
    bound_frac: float | None = None  # avs-gt: found fraction of the path-free bound (top B+1 cells)


def episode_metrics(state: EpisodeState, initial_map: np.ndarray | None = None) -> EpisodeMetrics:
    """Metrics of a finished EpisodeState (see onboard.core.episode)."""
    total = len(state.targets)
    found = len(state.found)
    return EpisodeMetrics(
        found=found,
        total=total,
        found_frac=found / total if total else float("nan"),
        steps_to_first=steps_to_first(state.new_per_step),
        explored_frac=explored_fraction(state.trajectory, state.n, border=state.border_px),
        map_quality=None if initial_map is None else map_quality(initial_map, state.targets, state.n),
    )


def explored_fraction(
    cells: Iterable[Sequence[int]], n: int = GRID_N, frame_px: int = FRAME_PX, border: int = BORDER_PX
) -> float:
    """Observed free pixels / free pixels of the frame: the obstacle border (never observed) is
    left out of both, as the reference divides covered free pixels by free pixels."""
    if not 0 <= 2 * border < frame_px:
        raise ValueError(f"border {border} px leaves no free pixels in a {frame_px} px frame")
    inner = slice(border, frame_px - border)
    return float(observed_mask(cells, n, frame_px)[inner, inner].mean())


def steps_to_first(new_per_step: Sequence[int]) -> int | None:
    """First step index at which the cumulative found count becomes >= 1.

    The reference records it only when the count equals exactly 1, so it misses episodes whose
    first step finds two targets at once - a quirk not copied.
    """
    cum = np.cumsum(new_per_step)
    hits = np.nonzero(cum >= 1)[0]
    return int(hits[0]) if hits.size else None


def map_quality(
    initial_map: np.ndarray, targets: np.ndarray, n: int = GRID_N, frame_px: int = FRAME_PX
) -> float:
    """Mean of the initial (min-max) planner map at the targets' cells."""
    if len(targets) == 0:
        return float("nan")
    vals = [initial_map[cell_of_pixel(r, c, n, frame_px)] for r, c in targets]
    return float(np.mean(vals))


def rmse(pred: np.ndarray, truth: np.ndarray) -> float:
    pred, truth = np.asarray(pred, float), np.asarray(truth, float)
    if pred.shape != truth.shape:
        raise ValueError(f"rmse needs equal shapes, got {pred.shape} and {truth.shape}")
    return float(np.sqrt(np.mean((pred - truth) ** 2)))


def _mean(values: Sequence[float | None]) -> float | None:
    vals = [v for v in values if v is not None and not math.isnan(v)]
    return float(np.mean(vals)) if vals else None


def bottom_mean(found: np.ndarray, quality: np.ndarray, frac: float) -> float | None:
    """Mean found fraction over the episodes whose map quality lies in the lowest `frac`.

    At least one episode is kept; ties at the cut-off are broken by episode order (stable sort).
    """
    ok = ~np.isnan(quality)
    if not ok.any():
        return None
    f, q = found[ok], quality[ok]
    k = max(1, int(math.ceil(frac * len(q))))
    idx = np.argsort(q, kind="stable")[:k]
    return float(f[idx].mean())


def aggregate(episodes: Sequence[EpisodeMetrics]) -> dict[str, float | int | None]:
    """Bench figures in percent (found, bottom 5 % / 2 %, explored) plus means."""
    if not episodes:
        raise ValueError("no episodes to aggregate")
    found = np.array([e.found_frac for e in episodes])
    quality = np.array([np.nan if e.map_quality is None else e.map_quality for e in episodes])
    bot5, bot2 = bottom_mean(found, quality, 0.05), bottom_mean(found, quality, 0.02)
    return {
        "episodes": len(episodes),
        "found_pct": 100.0 * float(found.mean()),
        "found_pct_bot5": None if bot5 is None else 100.0 * bot5,
        "found_pct_bot2": None if bot2 is None else 100.0 * bot2,
        "steps_to_first_mean": _mean([e.steps_to_first for e in episodes]),
        "explored_pct": 100.0 * float(np.mean([e.explored_frac for e in episodes])),
        "rmse_first": _mean([e.rmse_first for e in episodes]),
        "rmse_mid": _mean([e.rmse_mid for e in episodes]),
        "rmse_last": _mean([e.rmse_last for e in episodes]),
    }
