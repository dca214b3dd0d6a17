"""Map quality of a satellite encoder on SynthAVS: RMSE of its planner map to the GT map.

The planner map is the reference post-processing (`onboard.core.scoremap`: sigmoid(cos/0.07),
5x5 Gaussian blur, min-max); the GT map is the episode's cell-averaged intensity, min-max
normalised the same way (`Episode.gt_map`). Both are 24x24 in [0, 1].
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import cv2
import numpy as np
import torch

from onboard.core.scoremap import ScoreMap
from onboard.sim.synthavs import Episode, cell_map, generate_episode
from onboard.sim.synthavs.episode import INTENSITY_BLUR_PX
from onboard.sim.synthavs.landcover import edge_masks
from onboard.vision.preprocess import preprocess_rgb

PatchEncoder = Callable[[np.ndarray], np.ndarray]  # uint8 (512, 512, 3) tile -> (576, 512) embeddings


def torch_patch_encoder(model: torch.nn.Module, image_size: int = 336) -> PatchEncoder:
    def encode(tile: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return model(torch.from_numpy(preprocess_rgb(tile, image_size)))[0].numpy()

    return encode


def planner_map_for(encode: PatchEncoder, ep: Episode) -> np.ndarray:
    return ScoreMap.from_embeddings(encode(ep.tile), ep.query).planner


def habitat_oracle_map(ep: Episode) -> np.ndarray:
    suit = ep.species.suitability(ep.landcover, edge_masks(ep.landcover))
    return cell_map(cv2.GaussianBlur(suit, (0, 0), INTENSITY_BLUR_PX))


def map_rmse(pred: np.ndarray, gt: np.ndarray) -> float:
    return float(np.sqrt(np.mean((np.asarray(pred, np.float64) - np.asarray(gt, np.float64)) ** 2)))


def split_rmse(
    encode: PatchEncoder, split: str, indices: Iterable[int], seed: int = 0, progress=None
) -> dict[str, float]:
    """Mean/median RMSE (planner map vs GT map) over episodes `indices` of a split.

    Reference points: a flat 0.5 map (no information), and the habitat oracle - the map made
    from the true land cover and the species' true habitat, without the occupancy field that no
    image shows (about the best an image-only map can do).
    """
    rmses, flat, oracle = [], [], []
    for n, i in enumerate(indices):
        ep = generate_episode(split, i, seed)
        rmses.append(map_rmse(planner_map_for(encode, ep), ep.gt_map))
        flat.append(map_rmse(np.full_like(ep.gt_map, 0.5), ep.gt_map))
        oracle.append(map_rmse(habitat_oracle_map(ep), ep.gt_map))
        if progress:
            progress(n + 1)
    return {
        "episodes": len(rmses),
        "rmse_mean": float(np.mean(rmses)),
        "rmse_median": float(np.median(rmses)),
        "rmse_flat_0.5_mean": float(np.mean(flat)),
        "rmse_habitat_oracle_mean": float(np.mean(oracle)),
    }


def bundle_patch_encoder(model_dir, precision: str = "fp32") -> PatchEncoder:
    """Patch embeddings from a model bundle through the runtime's ONNX encoder."""
    from onboard.vision.bundle import load_bundle
    from onboard.vision.encoder import SatelliteEncoder

    encoder = SatelliteEncoder(load_bundle(model_dir), precision=precision)

    def encode(tile: np.ndarray) -> np.ndarray:
        encoder.encode(tile)
        return encoder.patch_embeddings()

    return encode


def main(argv: list[str] | None = None) -> int:
    import argparse
    import json
    from pathlib import Path

    p = argparse.ArgumentParser(
        prog="python -m export.synth_eval",
        description="RMSE of a bundle's planner map to the SynthAVS ground truth, on the in and out splits.",
    )
    p.add_argument("--model", type=Path, required=True, help="model bundle directory")
    p.add_argument("--episodes", type=int, default=200, help="first N episodes of each split (default 200)")
    p.add_argument("--precision", default="fp32", choices=("fp32", "int8"), help="trunk precision")
    p.add_argument("--json", type=Path, default=None, help="write the results here")
    args = p.parse_args(argv)
    encode = bundle_patch_encoder(args.model, args.precision)
    results = {split: split_rmse(encode, split, range(args.episodes)) for split in ("in", "out")}
    text = json.dumps({"model": str(args.model), "precision": args.precision, **results}, indent=1)
    if args.json:
        args.json.write_text(text)
    print(text)
    return 0 if all(np.isfinite(r["rmse_mean"]) for r in results.values()) else 1


if __name__ == "__main__":
    import sys

    sys.exit(main())
