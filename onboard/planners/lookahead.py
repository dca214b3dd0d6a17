"""Look-ahead planner: receding-horizon beam search over the next H moves (no learning).

Each decision searches the paths of up to H moves from the current cell and executes the first
move of the best one (receding horizon: the search is redone after every move and after every
map update). A path scores the expected targets its sensor footprints would see: visiting a
cell collects its residual value, residual = (planner map ** `power`) x `decay` ** visits
(the visit decay: with the default 0 a visited cell is worth nothing, as the reference sensor
is perfect), and a cell the path itself enters twice is collected once (the second time x
`decay`). Rewards at depth d are discounted by `discount` ** d.

Value-to-go: a path's end cell adds `bonus` x the residual the path leaves behind, weighted by
exp(-manhattan distance / `reach`) around the end cell. It ranks the partial paths the beam
keeps at every depth (with bonus 0 it still breaks ties between equal paths) and, when the
budget goes on past the horizon, the final ones - so a search whose neighbourhood is exhausted
heads for the nearest rich region instead of dithering.

The beam keeps the `width` best partial paths per depth; paths that end in the same cell with
the same score (mostly the same cells in another order) are kept once. Vectorised with numpy
over the beam (docs/bench.md has the decision latency).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from onboard.core.episode import MOVES_4, MOVES_8, Cell, EpisodeState
from onboard.planners.base import Planner, check_map

# Defaults chosen on SynthAVS out, world seeds 1 and 2 (episodes 0-199 each), paired against IS
# (python -m onboard.bench.tune_lookahead; docs/bench.md). Reported on world seed 0.
HORIZON = 8
WIDTH = 32
DISCOUNT = 1.0
POWER = 1.0
BONUS = 0.3
REACH = 3.0
VISIT_DECAY = 0.0  # the sensor is perfect: a visited cell is known empty (IS's 0.05 did worse)
CONNECTIVITY = 8  # as the reference RL policy; the budget counts moves, diagonal or not
TIE_BREAK = 1e-6  # weight of the value-to-go when no bonus is set: breaks ties only


@lru_cache(maxsize=4)
def neighbour_table(n: int, connectivity: int) -> np.ndarray:
    """(n*n, moves) flat index of each neighbour, -1 outside the grid (read-only, shared)."""
    moves = MOVES_4 if connectivity == 4 else MOVES_8
    rr, cc = np.divmod(np.arange(n * n), n)
    table = np.full((n * n, len(moves)), -1, dtype=np.int64)
    for k, (dr, dc) in enumerate(moves):
        r2, c2 = rr + dr, cc + dc
        ok = (r2 >= 0) & (r2 < n) & (c2 >= 0) & (c2 < n)
        table[ok, k] = (r2 * n + c2)[ok]
    table.flags.writeable = False
    return table


@lru_cache(maxsize=8)
def reach_kernel(n: int, reach: float) -> np.ndarray:
    """(n*n, n*n) exp(-manhattan / reach) between cells (read-only, shared)."""
    rr, cc = np.divmod(np.arange(n * n), n)
    dist = np.abs(rr[:, None] - rr[None, :]) + np.abs(cc[:, None] - cc[None, :])
    k: np.ndarray = np.exp(-dist / reach)
    k.flags.writeable = False
    return k


class LookaheadPlanner(Planner):
    name = "lookahead"
    needs_map = True
    connectivity = CONNECTIVITY

    def __init__(
        self,
        horizon: int = HORIZON,
        width: int = WIDTH,
        discount: float = DISCOUNT,
        power: float = POWER,
        bonus: float = BONUS,
        reach: float = REACH,
        decay: float = VISIT_DECAY,
        connectivity: int = CONNECTIVITY,
    ) -> None:
        if horizon < 1 or width < 1:
            raise ValueError(f"horizon and width must be >= 1, got {horizon}, {width}")
        if connectivity not in (4, 8):
            raise ValueError(f"connectivity must be 4 or 8, got {connectivity}")
        # bonus <= 1: collecting a cell must never lower a path's rank (it adds v to the score and
        # removes at most bonus * v from the value-to-go); above 1 the search learns to hover
        if not (0 < discount <= 1 and power > 0 and 0 <= bonus <= 1 and reach > 0 and 0 <= decay <= 1):
            raise ValueError("need 0 < discount <= 1, power > 0, 0 <= bonus <= 1, reach > 0, 0 <= decay <= 1")
        self.horizon, self.width, self.discount = horizon, width, discount
        self.power, self.bonus, self.reach, self.decay = power, bonus, reach, decay
        self.connectivity = connectivity

    def reset(self, state: EpisodeState, score_map: np.ndarray | None, seed: int = 0) -> None:
        self._set_map(score_map, state)

    def update_map(self, score_map: np.ndarray, state: EpisodeState) -> None:
        self._set_map(score_map, state)

    def _set_map(self, score_map: np.ndarray | None, state: EpisodeState) -> None:
        arr = check_map(score_map, state.n)
        self.value = np.clip(arr, 0.0, None).ravel() ** self.power
        self._moves = MOVES_4 if self.connectivity == 4 else MOVES_8
        self._nbr = neighbour_table(state.n, self.connectivity)

    def residual(self, state: EpisodeState) -> np.ndarray:
        """Flat expected value left in each cell after the visits so far."""
        left: np.ndarray = self.value * self.decay ** state.visit_counts().ravel()
        return left

    def next_cell(self, state: EpisodeState) -> Cell:
        first = self.best_first_move(state)
        dr, dc = self._moves[first]
        return (state.position[0] + dr, state.position[1] + dc)

    def best_first_move(self, state: EpisodeState) -> int:
        """Index into the move list of the best path's first move."""
        n = state.n
        res = self.residual(state)
        remaining = state.budget - state.steps_taken
        depth = max(1, min(self.horizon, remaining))
        start = state.position[0] * n + state.position[1]
        nbr, kern = self._nbr, reach_kernel(n, self.reach)
        n_moves = nbr.shape[1]
        # Partial paths are ranked by collected value plus the value-to-go of their end cell;
        # with no bonus the value-to-go still breaks ties (equal collected value), so a beam
        # over an exhausted neighbourhood keeps the paths that lead towards value.
        guide = max(self.bonus, TIE_BREAK)
        tail = self.bonus if (self.bonus > 0 and remaining > depth) else TIE_BREAK

        pos = np.array([start])
        score = np.zeros(1)
        first = np.full(1, -1)
        seen = np.zeros((1, n * n), dtype=bool)  # cells the path has collected (start: visited)
        seen[0, start] = True
        for d in range(depth):
            cand = nbr[pos]  # (B, M)
            ok = cand >= 0
            safe = np.where(ok, cand, 0)
            rows = np.repeat(np.arange(len(pos)), n_moves).reshape(-1, n_moves)
            again = seen[rows, safe]
            fresh = np.where(again, 0.0, res[safe])
            gain = np.where(again, res[safe] * self.decay, fresh)
            new_score = score[:, None] + self.discount**d * gain
            left = np.where(seen, 0.0, res)  # (B, N): value the parent path leaves behind
            phi = np.einsum("bj,bmj->bm", left, kern[safe]) - fresh  # K[c, c] = 1
            rank = np.where(ok, new_score + guide * self.discount ** (d + 1) * phi, -np.inf)
            keep = ok.ravel()
            f_rows, f_moves = rows.ravel()[keep], np.tile(np.arange(n_moves), len(pos))[keep]
            f_pos, f_score = safe.ravel()[keep], new_score.ravel()[keep]
            f_phi, f_rank = phi.ravel()[keep], rank.ravel()[keep]
            # one path per (end cell, score): the rest are mostly the same cells in another order
            key = (f_pos.astype(np.int64) << 40) | np.round(f_score * 1e9).astype(np.int64)
            _, uniq = np.unique(key, return_index=True)
            if len(uniq) > self.width:
                uniq = uniq[np.argsort(-f_rank[uniq], kind="stable")[: self.width]]
            rows_k, pos = f_rows[uniq], f_pos[uniq]
            first = f_moves[uniq] if d == 0 else first[rows_k]
            score, phi_k = f_score[uniq], f_phi[uniq]
            seen = seen[rows_k]
            seen[np.arange(len(pos)), pos] = True
        total = score + tail * self.discount**depth * phi_k
        best = np.flatnonzero(total >= total.max() - 1e-12)
        return int(first[best].min())  # ties: the lowest move index


__all__ = ["LookaheadPlanner"]
