"""Information Surfing, exactly the reference algorithm (reference section 5).

Each step: take the 11x11 window of the info map centred on the agent (zero outside the map;
values < 2e-4 set to 0) and build four 3x3 maps - the centre 3x3 of the window, the centre 3x3
of its 3x3 stride-1 max-pool, rows and cols 1..3 of its 6x6 stride-1 max-pool, and its 5x5
stride-3 max-pool - averaged with weight 0.25 each. The central-difference gradient at the
centre, normalised, scores the actions [stay, N, E, S, W] by their dot product with it (stay =
0); the best is taken, ties to the lowest index. A move that leaves the grid is invalid; one
that reverses the previous move is invalid once at least two moves were made (the reference
lets step 1 reverse step 0). If the best is invalid, the moves ranked above "stay" are walked
in descending order (a stable sort); if none is valid, the previous move is reversed.
After moving, the agent's cell in the info map is multiplied by 0.05; a replacement map is
rebuilt with 0.05 per visit of every trajectory entry, the start cell included.

Deliberate deviations (reference quirks not copied): the reference's moves at steps 0-1 may
leave the grid - here no move ever does (with no previous move to reverse, the best-ranked
in-grid move is taken); its zero-gradient move uses an unseeded RNG - here a random valid axis
move from a seeded RNG.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from onboard.core.episode import MOVES_4, Cell, EpisodeState
from onboard.planners.base import Planner, check_map

WINDOW = 11
HALF = WINDOW // 2
ZERO_BELOW = 2e-4
VISIT_DECAY = 0.05


def _max_pool(a: np.ndarray, k: int, stride: int) -> np.ndarray:
    pooled: np.ndarray = sliding_window_view(a, (k, k))[::stride, ::stride].max(axis=(-1, -2))
    return pooled


def surf_maps(window: np.ndarray) -> np.ndarray:
    """The averaged 3x3 map from an 11x11 window (thresholding already applied)."""
    m1 = window[HALF - 1 : HALF + 2, HALF - 1 : HALF + 2]
    m2 = _max_pool(window, 3, 1)[HALF - 2 : HALF + 1, HALF - 2 : HALF + 1]  # 9x9 -> centre 3x3
    m3 = _max_pool(window, 6, 1)[1:4, 1:4]  # 6x6 -> rows/cols 1..3
    m4 = _max_pool(window, 5, 3)  # 3x3
    averaged: np.ndarray = 0.25 * (m1 + m2 + m3 + m4)
    return averaged


def local_window(info: np.ndarray, cell: Cell) -> np.ndarray:
    n = info.shape[0]
    padded = np.zeros((n + 2 * HALF, n + 2 * HALF))
    padded[HALF : HALF + n, HALF : HALF + n] = info
    r, c = cell
    win: np.ndarray = padded[r : r + WINDOW, c : c + WINDOW].copy()
    win[win < ZERO_BELOW] = 0.0
    return win


# The gradient needs the averaged map only at its four edge-centres (i, j) of the 3x3; for each
# pool the window rows/cols feeding output (i, j) are: centre 3x3 -> HALF-1+i; 3x3 pool ->
# [HALF-2+i, HALF+1+i); 6x6 pool rows 1..3 -> [1+i, 7+i); 5x5 stride-3 -> [3i, 3i+5).
_EDGES = ((0, 1), (2, 1), (1, 0), (1, 2))


def _surf_value(win: np.ndarray, i: int, j: int) -> float:
    value: float = 0.25 * (
        win[HALF - 1 + i, HALF - 1 + j]
        + win[HALF - 2 + i : HALF + 1 + i, HALF - 2 + j : HALF + 1 + j].max()
        + win[1 + i : 7 + i, 1 + j : 7 + j].max()
        + win[3 * i : 3 * i + 5, 3 * j : 3 * j + 5].max()
    )
    return value


def surf_gradient(info: np.ndarray, cell: Cell) -> np.ndarray:
    """Normalised (d/drow, d/dcol) central-difference gradient of surf_maps(); zeros if flat."""
    win = local_window(info, cell)
    up, down, left, right = (_surf_value(win, i, j) for i, j in _EDGES)
    g = np.array([(down - up) / 2.0, (right - left) / 2.0])
    norm = np.linalg.norm(g)
    return g / norm if norm > 0 else np.zeros(2)


# The reference's action list: index 0 is "stay", then N, E, S, W as (d_row, d_col).
ACTIONS: tuple[Cell, ...] = ((0, 0), (-1, 0), (0, 1), (1, 0), (0, -1))
STAY = 0


def action_ranking(gradient: np.ndarray) -> list[int]:
    """Indices into ACTIONS by descending dot product with the gradient (stable: ties keep the
    lowest index first); "stay" scores 0."""
    scores = [float(gradient @ np.array(a)) for a in ACTIONS]
    return sorted(range(len(ACTIONS)), key=lambda i: -scores[i])


def last_move(state: EpisodeState) -> Cell | None:
    if state.steps_taken == 0:
        return None
    (r0, c0), (r1, c1) = state.trajectory[-2], state.trajectory[-1]
    return (r1 - r0, c1 - c0)


class InformationSurfingPlanner(Planner):
    name = "is"
    needs_map = True
    connectivity = 4

    def reset(self, state: EpisodeState, score_map: np.ndarray | None, seed: int = 0) -> None:
        self.info = check_map(score_map, state.n).copy()
        self.rng = np.random.default_rng(seed)

    def update_map(self, score_map: np.ndarray, state: EpisodeState) -> None:
        """Replace the info map and re-apply the visit decay once per trajectory entry, the start
        cell included (as the reference rebuilds it)."""
        info = check_map(score_map, state.n).copy()
        for r, c in state.trajectory:
            info[r, c] *= VISIT_DECAY
        self.info = info

    def _valid(self, state: EpisodeState, move: Cell) -> bool:
        r, c = state.position
        if move == (0, 0) or not state.in_grid((r + move[0], c + move[1])):
            return False
        prev = last_move(state)
        reversal = prev is not None and move == (-prev[0], -prev[1])
        return not (reversal and state.steps_taken >= 2)

    def choose_move(self, state: EpisodeState) -> Cell:
        g = surf_gradient(self.info, state.position)
        prev = last_move(state)
        if not g.any():
            valid = [m for m in MOVES_4 if self._valid(state, m)]
            if valid:
                return valid[self.rng.integers(len(valid))]
        else:
            ranking = action_ranking(g)
            above_stay = ranking[: ranking.index(STAY)]
            for i in above_stay:
                if self._valid(state, ACTIONS[i]):
                    return ACTIONS[i]
        if prev is not None:
            return (-prev[0], -prev[1])
        # No previous move (step 0) and nothing above "stay" stays in the grid: the reference
        # would leave the grid here; take the best-ranked in-grid move instead.
        order: Sequence[int] = action_ranking(g) if g.any() else range(1, len(ACTIONS))
        r, c = state.position
        return next(
            ACTIONS[i] for i in order if i != STAY and state.in_grid((r + ACTIONS[i][0], c + ACTIONS[i][1]))
        )

    def next_cell(self, state: EpisodeState) -> Cell:
        move = self.choose_move(state)
        nxt = (state.position[0] + move[0], state.position[1] + move[1])
        self.info[nxt] *= VISIT_DECAY
        return nxt
