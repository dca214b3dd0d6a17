"""Run one search episode in simulation: planner + reference sensor (+ optional map updates).

Pure and deterministic given its inputs; used by every bench suite. The optional `adapter` is
called after every step with the episode state and returns a replacement planner map, a
NewMap (the planner flies `flown`; the RMSE snapshots read `estimate`) or None (the synth
bench plugs test-time adaptation in here).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from onboard.core.episode import Cell, EpisodeState
from onboard.core.grid import BORDER_PX, GRID_N
from onboard.core.metrics import EpisodeMetrics, episode_metrics, rmse
from onboard.core.scoremap import NewMap
from onboard.planners.base import Planner

Adapter = Callable[[EpisodeState], "np.ndarray | NewMap | None"]


def run_episode(
    targets: np.ndarray,
    start: Cell,
    budget: int,
    planner: Planner,
    score_map: np.ndarray | None = None,
    seed: int = 0,
    adapter: Adapter | None = None,
    gt_map: np.ndarray | None = None,
    border_px: int = BORDER_PX,
) -> tuple[EpisodeMetrics, EpisodeState]:
    start = planner.start_cell(start, score_map.shape[0] if score_map is not None else GRID_N)
    state = EpisodeState(
        targets=targets, start=start, budget=budget, connectivity=planner.connectivity, border_px=border_px
    )
    planner.reset(state, score_map, seed=seed)
    current = flown = score_map
    snapshots: dict[str, np.ndarray | None] = {"first": score_map}
    mid = budget // 2
    while not state.done:
        state.step(planner.next_cell(state))
        if adapter is not None:
            new = adapter(state)
            if new is not None:
                new = new if isinstance(new, NewMap) else NewMap(new, new)
                current, flown = new.estimate, new.flown
                planner.update_map(new.flown, state)
        if state.steps_taken == mid:
            snapshots["mid"] = current
    snapshots["last"] = current
    metrics = episode_metrics(state, initial_map=score_map)
    if gt_map is not None:
        for key in ("first", "mid", "last"):
            m = snapshots.get(key)
            if m is not None:
                setattr(metrics, f"rmse_{key}", rmse(m, gt_map))
        if flown is not None:
            metrics.rmse_flown_last = rmse(flown, gt_map)
    return metrics, state
