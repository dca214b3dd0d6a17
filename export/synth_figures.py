"""Figures for docs/synthavs.md: SynthAVS tiles next to their land cover and ground-truth maps.

    python -m export.synth_figures --out docs/img [--model onboard/assets/compact]

Writes synthavs_tiles.png (tile | land cover | GT map with targets, for 3 `in` and 3 `out`
episodes) and, with --model, synthavs_model_maps.png (tile | GT | the model's planner map).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

from onboard.sim.synthavs import CLASS_NAMES, generate_episode

_CLASS_RGB = np.array(
    [(40, 80, 160), (30, 100, 40), (150, 200, 90), (230, 200, 80), (190, 150, 110), (200, 60, 60)], np.uint8
)
EPISODES = (("in", 0), ("in", 6), ("in", 10), ("out", 0), ("out", 1), ("out", 3))
PANEL = 256


def _label(img: np.ndarray, text: str) -> np.ndarray:
    img = img.copy()
    cv2.rectangle(img, (0, 0), (img.shape[1], 20), (0, 0, 0), -1)
    cv2.putText(img, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def _heat(map24: np.ndarray, targets: np.ndarray | None = None) -> np.ndarray:
    m = cv2.resize(
        (np.clip(map24, 0, 1) * 255).astype(np.uint8), (PANEL, PANEL), interpolation=cv2.INTER_NEAREST
    )
    rgb = cv2.applyColorMap(m, cv2.COLORMAP_VIRIDIS)[:, :, ::-1].copy()
    if targets is not None:
        for r, c in targets * PANEL / 512:
            cv2.circle(rgb, (int(c), int(r)), 4, (255, 40, 40), -1)
            cv2.circle(rgb, (int(c), int(r)), 4, (255, 255, 255), 1)
    return rgb


def _small(rgb: np.ndarray) -> np.ndarray:
    return cv2.resize(rgb, (PANEL, PANEL), interpolation=cv2.INTER_AREA)


def tiles_figure() -> np.ndarray:
    rows = []
    for split, index in EPISODES:
        ep = generate_episode(split, index)
        lc = _small(_CLASS_RGB[ep.landcover])
        rows.append(
            np.concatenate(
                [
                    _label(_small(ep.tile), f"{split}-{index}: tile"),
                    _label(lc, "land cover"),
                    _label(_heat(ep.gt_map, ep.targets), f"GT: {ep.species.name} ({len(ep.targets)})"),
                ],
                axis=1,
            )
        )
    legend = np.full((24, rows[0].shape[1], 3), 255, np.uint8)
    x = 6
    for k, name in enumerate(CLASS_NAMES):
        cv2.rectangle(legend, (x, 6), (x + 12, 18), tuple(int(v) for v in _CLASS_RGB[k]), -1)
        cv2.putText(legend, name, (x + 16, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
        x += 20 + 9 * len(name)
    return np.concatenate([*rows, legend], axis=0)


def model_figure(model_dir: Path) -> np.ndarray:
    from onboard.vision.bundle import load_bundle
    from onboard.vision.encoder import SatelliteEncoder

    encoder = SatelliteEncoder(load_bundle(model_dir), precision="fp32")
    rows = []
    for split, index in EPISODES:
        ep = generate_episode(split, index)
        encoder.encode(ep.tile)
        pred = encoder.score_map(ep.query).planner
        rmse = float(np.sqrt(np.mean((pred - ep.gt_map) ** 2)))
        rows.append(
            np.concatenate(
                [
                    _label(_small(ep.tile), f"{split}-{index}: {ep.species.name}"),
                    _label(_heat(ep.gt_map, ep.targets), "GT map"),
                    _label(_heat(pred), f"model map (RMSE {rmse:.2f})"),
                ],
                axis=1,
            )
        )
    return np.concatenate(rows, axis=0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m export.synth_figures", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("docs/img"), help="output folder (default docs/img)")
    p.add_argument("--model", type=Path, default=None, help="model bundle for the model-map figure")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out / "synthavs_tiles.png"), tiles_figure()[:, :, ::-1])
    if args.model is not None:
        cv2.imwrite(str(args.out / "synthavs_model_maps.png"), model_figure(args.model)[:, :, ::-1])
    print(f"figures written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
