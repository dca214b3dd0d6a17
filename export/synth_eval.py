"""Map quality of a satellite encoder on SynthAVS: RMSE of its planner map to the GT map.

The planner map is the reference post-processing (`onboard.core.scoremap`: sigmoid(cos/0.07),
5x5 Gaussian blur, min-max); the GT map is the episode's cell-averaged intensity, min-max
normalised the same way (`Episode.gt_map`). Both are 24x24 in [0, 1].
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np
import torch

from onboard.bench.synthavs import Episode, generate_episode
from onboard.core.scoremap import ScoreMap
from onboard.vision.preprocess import preprocess_rgb

PatchEncoder = Callable[[np.ndarray], np.ndarray]  # uint8 (512, 512, 3) tile -> (576, 512) embeddings


def torch_patch_encoder(model: torch.nn.Module, image_size: int = 336) -> PatchEncoder:
    def encode(tile: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return model(torch.from_numpy(preprocess_rgb(tile, image_size)))[0].numpy()

    return encode


def planner_map_for(encode: PatchEncoder, ep: Episode) -> np.ndarray:
    return ScoreMap.from_embeddings(encode(ep.tile), ep.query).planner


def map_rmse(pred: np.ndarray, gt: np.ndarray) -> float:
    return float(np.sqrt(np.mean((np.asarray(pred, np.float64) - np.asarray(gt, np.float64)) ** 2)))


def split_rmse(
    encode: PatchEncoder, split: str, indices: Iterable[int], seed: int = 0, progress=None
) -> dict[str, float]:
    """Mean/median RMSE (planner map vs GT map) over episodes `indices` of a split.

    Also reports the RMSE of a flat 0.5 map as a reference point (what "no information" scores).
    """
    rmses, flat = [], []
    for n, i in enumerate(indices):
        ep = generate_episode(split, i, seed)
        rmses.append(map_rmse(planner_map_for(encode, ep), ep.gt_map))
        flat.append(map_rmse(np.full_like(ep.gt_map, 0.5), ep.gt_map))
        if progress:
            progress(n + 1)
    return {
        "episodes": len(rmses),
        "rmse_mean": float(np.mean(rmses)),
        "rmse_median": float(np.median(rmses)),
        "rmse_flat_0.5_mean": float(np.mean(flat)),
    }
