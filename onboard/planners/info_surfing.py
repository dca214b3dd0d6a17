"""Information Surfing, exactly the reference algorithm (reference section 5).

Each step: take the 11x11 window of the info map centred on the agent (zero outside the map;
values < 2e-4 set to 0) and build four 3x3 maps - the centre 3x3 of the window, the centre 3x3
of its 3x3 stride-1 max-pool, rows and cols 1..3 of its 6x6 stride-1 max-pool, and its 5x5
stride-3 max-pool - averaged with weight 0.25 each. The central-difference gradient at the
centre, normalised, picks the 4-neighbour move with the largest dot product; a move that
reverses the previous one or leaves the grid is invalid (next best valid one; if none, reverse).
After moving, the agent's cell in the info map is multiplied by 0.05. Zero gradient: a random
valid axis move from a seeded RNG (the reference's RNG is unseeded - a quirk not copied).
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from onboard.core.episode import MOVES_4, Cell, EpisodeState
from onboard.planners.base import Planner, check_map

WINDOW = 11
HALF = WINDOW // 2
ZERO_BELOW = 2e-4
VISIT_DECAY = 0.05


def _max_pool(a: np.ndarray, k: int, stride: int) -> np.ndarray:
    return sliding_window_view(a, (k, k))[::stride, ::stride].max(axis=(-1, -2))


def surf_maps(window: np.ndarray) -> np.ndarray:
    """The averaged 3x3 map from an 11x11 window (thresholding already applied)."""
    m1 = window[HALF - 1 : HALF + 2, HALF - 1 : HALF + 2]
    m2 = _max_pool(window, 3, 1)[HALF - 2 : HALF + 1, HALF - 2 : HALF + 1]  # 9x9 -> centre 3x3
    m3 = _max_pool(window, 6, 1)[1:4, 1:4]  # 6x6 -> rows/cols 1..3
    m4 = _max_pool(window, 5, 3)  # 3x3
    return 0.25 * (m1 + m2 + m3 + m4)


def local_window(info: np.ndarray, cell: Cell) -> np.ndarray:
    n = info.shape[0]
    padded = np.zeros((n + 2 * HALF, n + 2 * HALF))
    padded[HALF : HALF + n, HALF : HALF + n] = info
    r, c = cell
    win = padded[r : r + WINDOW, c : c + WINDOW].copy()
    win[win < ZERO_BELOW] = 0.0
    return win


# The gradient needs the averaged map only at its four edge-centres (i, j) of the 3x3; for each
# pool the window rows/cols feeding output (i, j) are: centre 3x3 -> HALF-1+i; 3x3 pool ->
# [HALF-2+i, HALF+1+i); 6x6 pool rows 1..3 -> [1+i, 7+i); 5x5 stride-3 -> [3i, 3i+5).
_EDGES = ((0, 1), (2, 1), (1, 0), (1, 2))


def _surf_value(win: np.ndarray, i: int, j: int) -> float:
    return 0.25 * (
        win[HALF - 1 + i, HALF - 1 + j]
        + win[HALF - 2 + i : HALF + 1 + i, HALF - 2 + j : HALF + 1 + j].max()
        + win[1 + i : 7 + i, 1 + j : 7 + j].max()
        + win[3 * i : 3 * i + 5, 3 * j : 3 * j + 5].max()
    )


def surf_gradient(info: np.ndarray, cell: Cell) -> np.ndarray:
    """Normalised (d/drow, d/dcol) central-difference gradient of surf_maps(); zeros if flat."""
    win = local_window(info, cell)
    up, down, left, right = (_surf_value(win, i, j) for i, j in _EDGES)
    g = np.array([(down - up) / 2.0, (right - left) / 2.0])
    norm = np.linalg.norm(g)
    return g / norm if norm > 0 else np.zeros(2)


class InformationSurfingPlanner(Planner):
    name = "is"
    needs_map = True
    connectivity = 4

    def reset(self, state: EpisodeState, score_map: np.ndarray | None, seed: int = 0) -> None:
        self.info = check_map(score_map, state.n).copy()
        self.rng = np.random.default_rng(seed)
        self.last_move: Cell | None = None

    def update_map(self, score_map: np.ndarray, state: EpisodeState) -> None:
        """Replace the info map and re-apply the visit decay for every position reached by a move."""
        info = check_map(score_map, state.n).copy()
        for r, c in state.trajectory[1:]:
            info[r, c] *= VISIT_DECAY
        self.info = info

    def _valid(self, state: EpisodeState, move: Cell) -> bool:
        r, c = state.position
        if not state.in_grid((r + move[0], c + move[1])):
            return False
        return self.last_move is None or move != (-self.last_move[0], -self.last_move[1])

    def next_cell(self, state: EpisodeState) -> Cell:
        g = surf_gradient(self.info, state.position)
        if not g.any():
            valid = [m for m in MOVES_4 if self._valid(state, m)]
            order = [valid[self.rng.integers(len(valid))]] if valid else []
        else:
            scores = [float(g @ np.array(m)) for m in MOVES_4]
            order = [MOVES_4[i] for i in np.argsort(scores, kind="stable")[::-1]]
            order = [m for m in order if self._valid(state, m)]
        if order:
            move = order[0]
        elif self.last_move is not None:
            move = (-self.last_move[0], -self.last_move[1])
        else:  # cannot happen on a grid >= 2x2; keep a defined answer anyway
            move = next(
                m for m in MOVES_4 if state.in_grid((state.position[0] + m[0], state.position[1] + m[1]))
            )
        self.last_move = move
        nxt = (state.position[0] + move[0], state.position[1] + move[1])
        self.info[nxt] *= VISIT_DECAY
        return nxt
