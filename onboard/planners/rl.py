"""`planner: rl` - the paper's attention policy (ARiADNE family), run through onnxruntime.

Observation (reference section 5, RL): one node per grid cell, nodes in x-major order (node =
col * n + row, as the reference's graph generator lays them out), features
[x / 640, y / 640, score, visited] with x, y the cell-centre pixel coordinates, score the planner
map with visited cells set to 0, visited 1 for every cell of the trajectory so far. The action is
one of 8 neighbour slots (UL, U, UR, L, R, DL, D, DR; up = north = row - 1), greedy (ties to the
lowest slot). The action mask is computed here, outside the ONNX graph: a slot is allowed when its
cell is on the grid, so the planner can never leave the grid.

Reference quirks (``reference_quirks=True``, never the default; reference section "Quirks"):
slots are packed as the reference's wrapper packs them (duplicates at the border dropped, the rest
padded with node 0), slot 0 and every slot holding node 0 are masked (node 0 is never entered;
slot 0 comes back only when nothing else is left), the first decision sees a placeholder map
(the reference's unrelated example map; here all zeros) and each map update reaches the policy
one step late.

The torch model (training, checkpoints) is onboard.planners.attention_policy; this module needs only
numpy and onnxruntime.
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from onboard.core.episode import MOVES_8, Cell, EpisodeState
from onboard.core.grid import FRAME_PX, cell_centres_px
from onboard.planners.base import Planner, check_map

COORD_SCALE = 640.0  # the reference divides node pixel coordinates by 640
K_SLOTS = 8
# (drow, dcol) of the 8 slots: UL, U, UR, L, R, DL, D, DR - the reference's neighbour order
SLOT_MOVES: tuple[Cell, ...] = MOVES_8
INPUT_NAMES = ("nodes", "current", "slot_nodes", "slot_mask")
OUTPUT_NAME = "logp"
POLICY_FILE = "policy.onnx"


def node_index(cell: Cell, n: int) -> int:
    """x-major node index of a (row, col) cell."""
    return int(cell[1]) * n + int(cell[0])


def node_cell(node: int, n: int) -> Cell:
    col, row = divmod(int(node), n)
    return row, col


@lru_cache(maxsize=4)
def slot_table(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n*n, 8) neighbour node of each slot (the node itself where off-grid) and (n*n, 8) on-grid
    flags, indexed by x-major node. Read-only, shared."""
    nodes = np.arange(n * n)
    col, row = np.divmod(nodes, n)
    table = np.repeat(nodes[:, None], K_SLOTS, axis=1)
    valid = np.zeros((n * n, K_SLOTS), dtype=bool)
    for k, (dr, dc) in enumerate(SLOT_MOVES):
        r2, c2 = row + dr, col + dc
        ok = (r2 >= 0) & (r2 < n) & (c2 >= 0) & (c2 < n)
        table[ok, k] = (c2 * n + r2)[ok]
        valid[:, k] = ok
    table.flags.writeable = False
    valid.flags.writeable = False
    return table, valid


@lru_cache(maxsize=4)
def reference_slot_table(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The reference wrapper's packing: neighbours clipped to the grid, duplicates dropped (first
    kept), the list padded with node 0; mask True = allowed, with slot 0 and node 0 masked."""
    table = np.zeros((n * n, K_SLOTS), dtype=np.int64)
    allowed = np.zeros((n * n, K_SLOTS), dtype=bool)
    for node in range(n * n):
        row, col = node_cell(node, n)
        packed: list[int] = []
        for dr, dc in SLOT_MOVES:
            r2, c2 = min(max(row + dr, 0), n - 1), min(max(col + dc, 0), n - 1)
            nb = c2 * n + r2
            if (r2, c2) != (row, col) and nb not in packed:
                packed.append(nb)
        table[node, : len(packed)] = packed
        allowed[node] = table[node] != 0  # padding and node 0 look alike: both masked
        allowed[node, 0] = False  # "don't stay at current position" - slot 0 is a real neighbour
        if not allowed[node].any():
            allowed[node, 0] = True
    table.flags.writeable = False
    allowed.flags.writeable = False
    return table, allowed


def node_features(score_map: np.ndarray, visited: np.ndarray) -> np.ndarray:
    """(n*n, 4) float32 node features in x-major order from a row-major map and visited flags."""
    n = score_map.shape[0]
    centres = cell_centres_px(n, FRAME_PX).astype(np.float32) / COORD_SCALE
    seen = np.asarray(visited, dtype=bool)
    score = np.where(seen, 0.0, score_map).astype(np.float32)
    feats = np.empty((n, n, 4), dtype=np.float32)  # indexed [col, row]: x-major when flattened
    feats[:, :, 0] = centres[:, None]  # x = column centre
    feats[:, :, 1] = centres[None, :]  # y = row centre
    feats[:, :, 2] = score.T
    feats[:, :, 3] = seen.T
    return feats.reshape(n * n, 4)


def observation(
    score_map: np.ndarray, visited: np.ndarray, position: Cell, reference_quirks: bool = False
) -> dict[str, np.ndarray]:
    """One observation (batch of 1) as the ONNX graph takes it."""
    n = score_map.shape[0]
    cur = node_index(position, n)
    table, allowed = reference_slot_table(n) if reference_quirks else slot_table(n)
    return {
        "nodes": node_features(score_map, visited)[None],
        "current": np.array([cur], dtype=np.int64),
        "slot_nodes": table[cur][None].astype(np.int64),
        "slot_mask": allowed[cur][None].copy(),
    }


def default_policy_path() -> Path:
    return Path(str(resources.files("onboard.assets") / "policy" / POLICY_FILE))


def open_policy(path: Path | str | None = None, threads: int = 1) -> Any:
    """An onnxruntime session on the policy (default: the shipped one), `threads` intra-op."""
    import onnxruntime as ort

    p = Path(path) if path is not None else default_policy_path()
    if not p.is_file():
        raise FileNotFoundError(f"RL policy {p} not found (export it with `searchtta export train-policy`)")
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(str(p), opts, providers=["CPUExecutionProvider"])


@lru_cache(maxsize=2)
def _shared_session(path: str, threads: int) -> Any:
    return open_policy(path, threads)


class RLPlanner(Planner):
    """Greedy attention policy over the 8 neighbour slots (8-connected moves)."""

    name = "rl"
    needs_map = True
    connectivity = 8

    def __init__(
        self, policy: Path | str | None = None, threads: int = 1, reference_quirks: bool = False
    ) -> None:
        if threads < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        self.path = str(policy if policy is not None else default_policy_path())
        self.threads = threads
        self.reference_quirks = reference_quirks
        self._session: Any = None
        self._map: np.ndarray = np.zeros((0, 0))
        self._pending: np.ndarray | None = None

    @property
    def session(self) -> Any:
        if self._session is None:  # one session per process and file: episodes share it
            self._session = _shared_session(self.path, self.threads)
        return self._session

    def reset(self, state: EpisodeState, score_map: np.ndarray | None, seed: int = 0) -> None:
        arr = check_map(score_map, state.n)
        nodes = self.session.get_inputs()[0].shape[1]  # open (and fail on a missing policy) first
        if isinstance(nodes, int) and nodes != state.n * state.n:
            side = int(round(nodes**0.5))
            raise ValueError(
                f"rl policy is for a {side}x{side} grid ({nodes} nodes), this map is "
                f"{state.n}x{state.n} ({self.path})"
            )
        if self.reference_quirks:  # the first decision sees a placeholder, the real map comes next
            self._map, self._pending = np.zeros_like(arr), arr
        else:
            self._map, self._pending = arr, None

    def update_map(self, score_map: np.ndarray, state: EpisodeState) -> None:
        arr = check_map(score_map, state.n)
        if self.reference_quirks:
            self._pending = arr  # reaches the policy one decision late
        else:
            self._map = arr

    def log_probs(self, state: EpisodeState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(slot log-probabilities, slot nodes, slot mask) for the current state."""
        obs = observation(self._map, state.visit_counts() > 0, state.position, self.reference_quirks)
        logp = self.session.run([OUTPUT_NAME], obs)[0][0]
        return logp, obs["slot_nodes"][0], obs["slot_mask"][0]

    def next_cell(self, state: EpisodeState) -> Cell:
        logp, nodes, mask = self.log_probs(state)
        if self.reference_quirks and self._pending is not None:
            self._map, self._pending = self._pending, None
        slot = int(np.argmax(np.where(mask, logp, -np.inf)))  # masked slots can never win
        return node_cell(int(nodes[slot]), state.n)


__all__ = ["RLPlanner", "node_features", "observation", "slot_table", "reference_slot_table"]
