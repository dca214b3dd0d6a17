"""The planner interface: given the episode state, choose the next adjacent cell.

Planners that use a score map receive the 24x24 planner map (min-max normalised, row-major,
row = image y) at `reset` and any replacement (e.g. from test-time adaptation) through
`update_map`, which is given the trajectory so far.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from onboard.core.episode import Cell, EpisodeState
from onboard.core.scoremap import map_problem


class Planner(ABC):
    name: str = "planner"
    needs_map: bool = True
    connectivity: int = 4

    @abstractmethod
    def reset(self, state: EpisodeState, score_map: np.ndarray | None, seed: int = 0) -> None: ...

    @abstractmethod
    def next_cell(self, state: EpisodeState) -> Cell:
        """The adjacent cell to move to next (must be a valid move from state.position)."""

    def update_map(self, score_map: np.ndarray, state: EpisodeState) -> None:  # noqa: B027
        """Replace the planner map (default: planners that ignore maps do nothing)."""

    def start_cell(self, default: Cell, n: int) -> Cell:
        """The cell this planner starts from (lawnmower overrides: top-left)."""
        return default


def check_map(score_map: np.ndarray | None, n: int) -> np.ndarray:
    """A planner's input map as float64, or ValueError saying why it is unusable (the shared guard,
    onboard/core/scoremap.map_problem; a flat map is allowed)."""
    if score_map is None:
        raise ValueError("this planner needs a score map")
    arr = np.asarray(score_map, dtype=np.float64)
    why = map_problem(arr, n, min_range=0.0)
    if why is not None:
        raise ValueError(f"score map unusable: {why}")
    return arr
