"""Parity of exported variants against the torch fp32 model.

For each variant (trunk precision + head implementation) and each test image:
- max |a - b| and cosine (mean, min) of the L2-normalised patch embeddings,
- RMSE of the planner map (blurred, min-max normalised 24x24) for each test query.
A variant passes when its minimum cosine reaches the threshold for its precision.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from onboard.core.scoremap import ScoreMap
from onboard.vision.bundle import HEAD_INPUT, TRUNK_INPUT
from onboard.vision.preprocess import preprocess_rgb
from onboard.vision.vit import ClipVisionTransformer

if TYPE_CHECKING:
    from rich.table import Table

# Minimum per-patch cosine vs torch fp32 for a variant to be kept in the bundle.
MIN_COSINE = {"fp32": 0.99999, "fp16": 0.999, "int8": 0.99}


@dataclass(frozen=True)
class VariantParity:
    variant: str  # e.g. "trunk int8 + head onnx int8"
    trunk_precision: str
    head: str  # "onnx-fp32", "onnx-int8", "onnx-fp16", "torch-fp32"
    max_abs_diff: float
    mean_cosine: float
    min_cosine: float
    score_map_rmse: float  # mean over images x queries of planner-map RMSE
    score_map_rmse_max: float
    threshold_min_cosine: float
    ok: bool

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def synthetic_images(count: int, size: int, seed: int = 0) -> list[np.ndarray]:
    """Smooth random RGB images (upsampled low-resolution noise): more image-like than white noise."""
    import cv2

    rng = np.random.default_rng(seed)
    images = []
    for _ in range(count):
        low = rng.integers(0, 256, (8, 8, 3)).astype(np.uint8)
        img = cv2.resize(low, (size, size), interpolation=cv2.INTER_CUBIC)
        noise = rng.integers(-20, 21, img.shape)
        images.append(np.clip(img.astype(np.int64) + noise, 0, 255).astype(np.uint8))
    return images


def random_queries(count: int, dim: int, seed: int = 0) -> np.ndarray:
    q = np.random.default_rng(seed + 1).normal(size=(count, dim))
    return np.asarray(q / np.linalg.norm(q, axis=1, keepdims=True), dtype=np.float64)


def _session(path: str | Path, threads: int) -> Any:  # an onnxruntime InferenceSession (untyped package)
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def measure_parity(
    model: ClipVisionTransformer,
    trunk_paths: Mapping[str, str | Path],
    head_paths: Mapping[str, str | Path],
    images: Sequence[np.ndarray],
    queries: np.ndarray,
    threads: int = 1,
) -> list[VariantParity]:
    """Compare every trunk variant with its same-precision ONNX head, and with the torch head."""
    cfg = model.config
    model = model.eval()
    pixels = [preprocess_rgb(img, cfg.image_size) for img in images]
    with torch.no_grad():
        reference = [model(torch.from_numpy(p))[0].numpy().astype(np.float64) for p in pixels]
    ref_maps = [[ScoreMap.from_embeddings(r, q, cfg.grid).planner for q in queries] for r in reference]

    results = []
    for precision, trunk_path in trunk_paths.items():
        trunk = _session(trunk_path, threads)
        tokens = [trunk.run(None, {TRUNK_INPUT: p})[0] for p in pixels]
        heads: list[tuple[str, Any]] = []
        if precision in head_paths:
            heads.append((f"onnx-{precision}", _session(head_paths[precision], threads)))
        heads.append(("torch-fp32", None))  # the TTA path: ONNX trunk + torch head
        for head_name, head in heads:
            outs = []
            for tok in tokens:
                if head is None:
                    with torch.no_grad():
                        outs.append(model.forward_head(torch.from_numpy(tok))[0].numpy())
                else:
                    outs.append(head.run(None, {HEAD_INPUT: tok})[0][0])
            results.append(_compare(precision, head_name, outs, reference, ref_maps, queries, cfg.grid))
    return results


def _compare(
    precision: str,
    head_name: str,
    outs: Sequence[np.ndarray],
    reference: Sequence[np.ndarray],
    ref_maps: Sequence[Sequence[np.ndarray]],
    queries: np.ndarray,
    grid: int,
) -> VariantParity:
    max_abs = 0.0
    cosines: list[np.ndarray] = []
    rmses: list[float] = []
    for out, ref, maps in zip(outs, reference, ref_maps, strict=True):
        out = out.astype(np.float64)
        max_abs = max(max_abs, float(np.abs(out - ref).max()))
        cosines.append((out * ref).sum(-1) / (np.linalg.norm(out, axis=-1) * np.linalg.norm(ref, axis=-1)))
        for q, ref_map in zip(queries, maps, strict=True):
            got = ScoreMap.from_embeddings(out, q, grid).planner
            rmses.append(float(np.sqrt(np.mean((got - ref_map) ** 2))))
    cos = np.concatenate(cosines)
    # A variant is judged by its weakest part: an int8 trunk with a torch head is an int8 variant.
    judged = "fp32" if precision == "fp32" and head_name.endswith("fp32") else precision
    threshold = MIN_COSINE[judged]
    min_cos = float(cos.min())
    return VariantParity(
        variant=f"trunk {precision} + head {head_name}",
        trunk_precision=precision,
        head=head_name,
        max_abs_diff=max_abs,
        mean_cosine=float(cos.mean()),
        min_cosine=min_cos,
        score_map_rmse=float(np.mean(rmses)),
        score_map_rmse_max=float(np.max(rmses)),
        threshold_min_cosine=threshold,
        ok=bool(np.isfinite(min_cos) and min_cos >= threshold),
    )


def parity_table(results: Sequence[VariantParity], title: str = "Parity vs torch fp32") -> Table:
    from rich.table import Table

    table = Table(title=title)
    # 1 - cosine, since cosines of good variants all print as 1.000000
    for col in ("variant", "max |diff|", "1 - mean cos", "1 - min cos", "map RMSE", "map RMSE max", "ok"):
        table.add_column(col, justify="left" if col == "variant" else "right")
    for r in results:
        table.add_row(
            r.variant,
            f"{r.max_abs_diff:.2e}",
            f"{1 - r.mean_cosine:.1e}",
            f"{1 - r.min_cosine:.1e}",
            f"{r.score_map_rmse:.2e}",
            f"{r.score_map_rmse_max:.2e}",
            "yes" if r.ok else f"NO (< {r.threshold_min_cosine})",
        )
    return table
