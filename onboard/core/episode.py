"""Episode state: budget, trajectory (visits and revisits), found targets, new targets per step.

Pure logic. The start cell is observed at t=0 (targets there count as found at step 0).
`budget` counts moves to an adjacent cell; finding all targets does not end the episode.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from onboard.core.grid import BORDER_PX, GRID_N
from onboard.core.sensor import observing_cells

Cell = tuple[int, int]

MOVES_4: tuple[Cell, ...] = ((-1, 0), (1, 0), (0, -1), (0, 1))  # up, down, left, right
MOVES_8: tuple[Cell, ...] = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


def validate_targets(targets: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
    arr = np.asarray(targets, dtype=float).reshape(-1, 2) if len(targets) else np.zeros((0, 2))
    if not np.all(np.isfinite(arr)):
        raise ValueError("target positions must be finite numbers")
    return arr


@dataclass
class EpisodeState:
    """Mutable state of one search episode on the n x n grid.

    Targets are pixel positions [row, col]; `cells_seeing[t]` lists the cells whose sensor
    window covers target t (empty for targets on the border, which are never found).
    """

    targets: np.ndarray
    start: Cell
    budget: int
    n: int = GRID_N
    connectivity: int = 4
    border_px: int = BORDER_PX  # reference: 2 (obstacle border); 0 lets the sensor see the frame edge
    trajectory: list[Cell] = field(default_factory=list)  # every position, start included
    new_per_step: list[int] = field(default_factory=list)  # new targets found on reaching trajectory[i]
    found: set[int] = field(default_factory=set)

    def __post_init__(self) -> None:
        if self.budget <= 0:
            raise ValueError(f"budget must be > 0, got {self.budget}")
        if self.connectivity not in (4, 8):
            raise ValueError(f"connectivity must be 4 or 8, got {self.connectivity}")
        r, c = self.start
        if not (0 <= r < self.n and 0 <= c < self.n):
            raise ValueError(f"start cell {self.start} outside the {self.n}x{self.n} grid")
        self.targets = validate_targets(self.targets)
        self._seen_by: dict[Cell, list[int]] = {}
        for t, (row, col) in enumerate(self.targets):
            for cell in observing_cells(row, col, self.n, border=self.border_px):
                self._seen_by.setdefault(cell, []).append(t)
        self.trajectory = [(r, c)]  # a tuple, whatever sequence the caller gave
        self._counts = np.zeros((self.n, self.n), dtype=np.int32)
        self._counts[r, c] += 1
        self.new_per_step = [self._observe((r, c))]

    # ---------------------------------------------------------------------------------------
    @property
    def position(self) -> Cell:
        return self.trajectory[-1]

    @property
    def steps_taken(self) -> int:
        return len(self.trajectory) - 1

    @property
    def done(self) -> bool:
        return self.steps_taken >= self.budget

    @property
    def moves(self) -> tuple[Cell, ...]:
        return MOVES_4 if self.connectivity == 4 else MOVES_8

    def in_grid(self, cell: Cell) -> bool:
        return 0 <= cell[0] < self.n and 0 <= cell[1] < self.n

    def step(self, cell: Cell) -> int:
        """Move to an adjacent cell; returns the number of new targets found there."""
        if self.done:
            raise RuntimeError("budget exhausted")
        cell = (int(cell[0]), int(cell[1]))
        d = (cell[0] - self.position[0], cell[1] - self.position[1])
        if d not in self.moves:
            raise ValueError(f"{cell} is not a {self.connectivity}-neighbour of {self.position}")
        if not self.in_grid(cell):
            raise ValueError(f"{cell} outside the {self.n}x{self.n} grid")
        self.trajectory.append(cell)
        self._counts[cell] += 1
        new = self._observe(cell)
        self.new_per_step.append(new)
        return new

    def _observe(self, cell: Cell) -> int:
        new = [t for t in self._seen_by.get(cell, ()) if t not in self.found]
        self.found.update(new)
        return len(new)

    # ---------------------------------------------------------------------------------------
    def visit_counts(self) -> np.ndarray:
        counts: np.ndarray = self._counts.copy()
        return counts
