"""Lawnmower (paper baseline): start at the top-left cell, boustrophedon along rows
(left-to-right, then right-to-left on the next row, ...); ignores the map. When the grid is
covered it sweeps back the way it came."""

from __future__ import annotations

import numpy as np

from onboard.core.episode import Cell, EpisodeState
from onboard.planners.base import Planner


def boustrophedon(n: int) -> list[Cell]:
    path: list[Cell] = []
    for r in range(n):
        cols = range(n) if r % 2 == 0 else range(n - 1, -1, -1)
        path.extend((r, c) for c in cols)
    return path


class LawnmowerPlanner(Planner):
    name = "lawnmower"
    needs_map = False

    def start_cell(self, default: Cell, n: int) -> Cell:
        return (0, 0)

    def reset(self, state: EpisodeState, score_map: np.ndarray | None, seed: int = 0) -> None:
        forward = boustrophedon(state.n)
        self._path = forward + forward[-2::-1]  # there and back again
        if state.position != self._path[0]:
            raise ValueError(f"lawnmower starts at the top-left cell, episode starts at {state.position}")

    def next_cell(self, state: EpisodeState) -> Cell:
        i = state.steps_taken + 1
        period = len(self._path) - 1
        k = i % period if i >= len(self._path) else i
        return self._path[k]
