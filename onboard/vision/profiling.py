"""Measurement primitives for `searchtta profile`: timers, a realistic TTA sample set, a torch-trunk
encoder for architecture-only timing, and the reference TTA procedure the speed-up is measured
against.

    timing = time_median(lambda: engine.update(samples, step), repeats=5)   # Timing(median_s, runs_s)
    samples = random_walk_samples(grid=24, steps=150, positives=4, seed=0)
    ref = ReferenceUpdate(full_model, pixels, query, regions)               # the reference procedure
    planner_map = ref.update(samples, step)

The reference procedure (reference section 4 and its quirks list): reset the WHOLE encoder to
its base weights, run the full forward over every token, take the SPPP loss at the visited
patches, backward through all ~304 M parameters, one Adam step, then a full forward for the new
map. It is timed on the same machine in the same run as the runtime's head-scope update, so the
speed-up is a measured ratio. (The reference also re-encodes the query at every update; that is
not included here, which flatters the reference.)
"""

from __future__ import annotations

import resource
import statistics
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from onboard.core.episode import MOVES_4
from onboard.core.grid import GRID_N
from onboard.core.regions import Regions
from onboard.core.scoremap import LOGIT_SCALE, ScoreMap, to_grid
from onboard.core.sppp import learning_rate, negative_weights, sample_indices, sppp_loss
from onboard.vision.encoder import Encoder
from onboard.vision.preprocess import preprocess_rgb
from onboard.vision.vit import ClipVisionHead, ClipVisionTransformer

Sample = tuple[tuple[int, int], int]


@dataclass(frozen=True)
class Timing:
    median_s: float
    runs_s: tuple[float, ...]

    def to_dict(self) -> dict[str, float | list[float]]:
        return {"median_s": round(self.median_s, 6), "runs_s": [round(t, 6) for t in self.runs_s]}


def time_median(fn: Callable[[], object], repeats: int = 5, warmup: int = 0) -> Timing:
    """Median wall time of `fn` over `repeats` calls, after `warmup` untimed calls."""
    if repeats < 1:
        raise ValueError("repeats must be >= 1")
    for _ in range(warmup):
        fn()
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - t0)
    return Timing(statistics.median(runs), tuple(runs))


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, MiB.

    Linux: VmHWM of /proc/self/status, the high-water mark of this process's own address space.
    Not ru_maxrss there: a child started by fork + exec inherits its parent's peak in it (the
    kernel keeps the pre-exec address space's high-water mark), so a fresh process measuring its
    own memory would report the parent's. Elsewhere ru_maxrss (KiB; bytes on macOS)."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024  # kB
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024 * 1024) if sys.platform == "darwin" else peak / 1024


def random_walk_samples(
    grid: int = GRID_N, steps: int = 150, positives: int = 4, seed: int = 0
) -> list[Sample]:
    """A TTA sample set like a real search's: the start cell plus `steps` 4-connected moves (no
    immediate reversals, revisits allowed), `positives` of them finding one target each."""
    if steps < 1 or not 0 <= positives <= steps:
        raise ValueError("need steps >= 1 and 0 <= positives <= steps")
    rng = np.random.default_rng(seed)
    cell = (grid // 2, grid // 2)
    cells, last = [cell], None
    for _ in range(steps):
        options = [
            m
            for m in MOVES_4
            if 0 <= cell[0] + m[0] < grid
            and 0 <= cell[1] + m[1] < grid
            and (last is None or m != (-last[0], -last[1]))
        ]
        last = options[rng.integers(len(options))]
        cell = (cell[0] + last[0], cell[1] + last[1])
        cells.append(cell)
    hits = set(rng.choice(np.arange(1, steps + 1), size=positives, replace=False).tolist())
    return [(c, 1 if i in hits else 0) for i, c in enumerate(cells)]


class TorchTrunkEncoder(Encoder):
    """The `Encoder` + TTA interface of `SatelliteEncoder`, with the trunk in torch instead of ONNX
    (architecture-only timing without a bundle: `searchtta profile --arch`)."""

    def __init__(self, model: ClipVisionTransformer, logit_scale: float = LOGIT_SCALE) -> None:
        self.model = model.float().eval()
        self.config = model.config
        self.split_block = model.split_block
        self.grid = model.config.grid
        self.embedding_dim = model.config.projection_dim
        self.logit_scale = logit_scale
        self._head = model.extract_head()
        self._tokens: torch.Tensor | None = None
        self._patches: np.ndarray | None = None

    def encode(self, rgb: np.ndarray) -> None:
        pixels = torch.from_numpy(preprocess_rgb(rgb, self.config.image_size))
        with torch.no_grad():  # not inference_mode: the cached tokens feed autograd in TTA later
            tokens = self.model.forward_trunk(pixels)
            self._patches = self._head(tokens)[0].numpy()
        self._tokens = tokens

    def patch_embeddings(self) -> np.ndarray:
        if self._patches is None:
            raise RuntimeError("no tile encoded yet: call encode(rgb) first")
        return self._patches

    def trunk_tokens(self) -> torch.Tensor:
        if self._tokens is None:
            raise RuntimeError("no tile encoded yet: call encode(rgb) first")
        return self._tokens

    def build_torch_head(self) -> ClipVisionHead:
        return self.model.extract_head()

    @property
    def manifest_extra(self) -> Mapping[str, Any]:
        """No bundle, so no manifest `extra` (TTA adapts at the reference lr scale)."""
        return {}


class ReferenceUpdate:
    """The reference TTA update on the whole encoder (see the module docstring)."""

    def __init__(
        self,
        model: ClipVisionTransformer,
        pixels: np.ndarray,
        query: np.ndarray,
        regions: Regions,
        logit_scale: float = LOGIT_SCALE,
        lr_scale: float = 1.0,
    ) -> None:
        self.model = model.float().train(False)
        self.pixels = torch.from_numpy(np.ascontiguousarray(pixels, dtype=np.float32))
        q = np.asarray(query, dtype=np.float32).reshape(-1)
        self.query = torch.from_numpy(q / np.linalg.norm(q))
        self.regions = regions
        self.logit_scale = float(logit_scale)
        self.lr_scale = lr_scale
        self.params = list(self.model.parameters())
        for p in self.params:
            p.requires_grad_(True)
        self._base = [p.detach().clone() for p in self.params]

    def _scores(self) -> torch.Tensor:
        emb = self.model(self.pixels)[0]  # every token, as the reference does
        return torch.sigmoid(self.logit_scale * (emb @ self.query))

    def update(self, samples: Sequence[Sample], step: int) -> np.ndarray:
        grid = self.model.config.grid
        idx, counts = sample_indices(samples, grid)
        a_neg = negative_weights(idx, self.regions.labels)
        with torch.no_grad():
            for p, base in zip(self.params, self._base, strict=True):
                p.copy_(base)
        optimiser = torch.optim.Adam(self.params, lr=learning_rate(step, self.lr_scale))
        scores = self._scores()[torch.from_numpy(idx)]
        loss = sppp_loss(scores, torch.from_numpy(counts).float(), torch.from_numpy(a_neg).float(), xp=torch)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()  # type: ignore[no-untyped-call]  # torch: Tensor.backward is unannotated
        optimiser.step()
        with torch.no_grad():
            probs = self._scores().double().numpy()
        return ScoreMap.from_probabilities(to_grid(probs, grid)).planner

    def release(self) -> None:
        """Drop the base copy and gradients (the full encoder's are ~1.2 GB each for ViT-L)."""
        self._base = []
        for p in self.params:
            p.grad = None


def cosine_stats(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(min, mean) row-wise cosine between two (N, D) embedding sets."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    cos = (a * b).sum(1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) + 1e-12)
    return float(cos.min()), float(cos.mean())
