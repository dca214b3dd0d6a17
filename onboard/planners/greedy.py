"""Greedy nearest-high-score baseline: head for the nearest unvisited cell whose score is
within `keep` of the best unvisited score, one 4-connected step at a time (ties: lowest index)."""

from __future__ import annotations

import numpy as np

from onboard.core.episode import Cell, EpisodeState
from onboard.planners.base import Planner, check_map


class GreedyPlanner(Planner):
    name = "greedy"
    needs_map = True
    connectivity = 4

    def __init__(self, keep: float = 0.8) -> None:
        self.keep = keep

    def reset(self, state: EpisodeState, score_map: np.ndarray | None, seed: int = 0) -> None:
        self.map = check_map(score_map, state.n).copy()
        rr, cc = np.mgrid[0 : state.n, 0 : state.n]
        self._rr, self._cc = rr, cc

    def update_map(self, score_map: np.ndarray, state: EpisodeState) -> None:
        self.map = check_map(score_map, state.n).copy()

    def next_cell(self, state: EpisodeState) -> Cell:
        visited = state.visit_counts() > 0
        r, c = state.position
        scores = np.where(visited, -np.inf, self.map)
        best = scores.max()
        if not np.isfinite(best):  # everything visited: sweep to the best cell anyway
            scores, best = self.map, self.map.max()
        candidates = scores >= self.keep * best if best > 0 else scores >= best
        dist = np.abs(self._rr - r) + np.abs(self._cc - c)
        dist = np.where(candidates & (dist > 0), dist, np.iinfo(np.int64).max)
        tr, tc = np.unravel_index(int(np.argmin(dist)), dist.shape)
        dr, dc = int(np.sign(tr - r)), int(np.sign(tc - c))
        if dr and (abs(tr - r) >= abs(tc - c) or not dc):
            return (r + dr, c)
        if dc:
            return (r, c + dc)
        # target is the current cell (all candidates visited at distance 0): any valid move
        return (r + 1, c) if r + 1 < state.n else (r - 1, c)
