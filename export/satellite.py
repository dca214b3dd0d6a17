"""Satellite encoder -> model bundle (trunk/head ONNX, head safetensors, variants, parity, manifest).

From a trained `onboard.vision.vit.ClipVisionTransformer`:

    from export.satellite import export_bundle
    result = export_bundle(
        model,                          # ClipVisionTransformer (eval mode is set here)
        "bundles/synthavs-compact",     # created; must be empty unless overwrite=True
        split_block=model.config.num_hidden_layers - 1,   # head = last block + projection
        name="synthavs-compact",
        query_embeddings={"class_a": vec_a, ...},         # optional, each (projection_dim,)
        extra_manifest={"training": {...}},               # optional provenance
    )
    print(result.bundle_dir, [p.variant for p in result.parity])

From a checkpoint: `export_bundle(load_vit(path), ...)` (`onboard.vision.checkpoint.load_vit`
reads a HF directory or a `save_safetensors` file), or `searchtta export satellite SOURCE OUT`.

Bundle contents: trunk.onnx + head.onnx (fp32), head.safetensors, trunk_int8.onnx +
head_int8.onnx (CPU), trunk_fp16.onnx + head_fp16.onnx (GPU), queries.safetensors (if given),
parity.json, manifest.yaml. A variant failing its parity threshold is left out of the bundle
(and reported); fp32 failing parity means a broken export and raises.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from export.onnx_tools import DEFAULT_OPSET, convert_fp16, export_trunk_and_head, quantize_int8
from export.parity import VariantParity, measure_parity, random_queries, synthetic_images
from onboard.core.scoremap import LOGIT_SCALE
from onboard.errors import UserError
from onboard.vision.bundle import (
    BundleManifest,
    Preprocessing,
    TokenLayout,
    file_entry,
    load_bundle,
    write_manifest,
)
from onboard.vision.preprocess import IMAGENET_MEAN, IMAGENET_STD
from onboard.vision.vit import ClipVisionTransformer, check_split_block


@dataclass(frozen=True)
class ExportResult:
    bundle_dir: Path
    manifest: BundleManifest
    parity: list[VariantParity]
    dropped: list[str]  # variant files left out because they failed parity


def _prepare_dir(out_dir: Path, overwrite: bool) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"{out_dir}: exists and is not a directory")
    if out_dir.exists() and any(out_dir.iterdir()):
        if not overwrite:
            raise UserError(f"{out_dir}: not empty (use --overwrite to replace its contents)")
        shutil.rmtree(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)


def _save_queries(path: Path, queries: dict[str, np.ndarray], dim: int) -> None:
    from safetensors.numpy import save_file

    tensors = {}
    for name, vec in queries.items():
        vec = np.asarray(vec, dtype=np.float32).reshape(-1)
        if vec.shape != (dim,) or not np.all(np.isfinite(vec)) or not np.linalg.norm(vec) > 0:
            raise UserError(f"query embedding {name!r}: need a finite non-zero ({dim},) vector")
        tensors[name] = vec / np.linalg.norm(vec)
    save_file(tensors, str(path))


def _plain(extra: dict[str, Any]) -> dict[str, Any]:
    """extra_manifest as plain JSON types (it goes into YAML through safe_dump)."""
    try:
        plain: dict[str, Any] = json.loads(json.dumps(extra))
        return plain
    except (TypeError, ValueError) as exc:
        raise UserError(f"extra_manifest must hold plain JSON values ({exc})") from exc


def export_bundle(
    model: ClipVisionTransformer,
    out_dir: str | Path,
    split_block: int | None = None,
    *,
    name: str | None = None,
    description: str = "",
    int8: bool = True,
    fp16: bool = True,
    query_embeddings: dict[str, np.ndarray] | None = None,
    extra_manifest: dict[str, Any] | None = None,
    parity_images: Sequence[np.ndarray] | None = None,
    parity_image_count: int = 4,
    opset: int = DEFAULT_OPSET,
    logit_scale: float = LOGIT_SCALE,
    overwrite: bool = False,
    progress: Callable[[str], None] | None = None,
) -> ExportResult:
    """Write a verified bundle for `model` split at `split_block` (default: the model's own).

    Parity uses `parity_images` (RGB uint8, any size; real tiles give meaningful figures) or
    seeded synthetic images, and the given query embeddings (else seeded random unit vectors).
    """
    say = progress or (lambda _msg: None)
    out_dir = Path(out_dir)
    model = model.float().eval()
    cfg = model.config
    if split_block is not None:
        model.split_block = check_split_block(cfg, split_block)
    _prepare_dir(out_dir, overwrite)

    say("exporting fp32 trunk and head to ONNX")
    export_trunk_and_head(model, out_dir / "trunk.onnx", out_dir / "head.onnx", opset)
    from safetensors.torch import save_file

    save_file(
        {k: v.contiguous() for k, v in model.head_state_dict().items()}, str(out_dir / "head.safetensors")
    )
    trunks = {"fp32": out_dir / "trunk.onnx"}
    heads = {"fp32": out_dir / "head.onnx"}
    if int8:
        say("quantising to int8 (dynamic, per-channel)")
        for part, table in (("trunk", trunks), ("head", heads)):
            quantize_int8(out_dir / f"{part}.onnx", out_dir / f"{part}_int8.onnx")
            table["int8"] = out_dir / f"{part}_int8.onnx"
    if fp16:
        say("converting to fp16")
        for part, table in (("trunk", trunks), ("head", heads)):
            convert_fp16(out_dir / f"{part}.onnx", out_dir / f"{part}_fp16.onnx")
            table["fp16"] = out_dir / f"{part}_fp16.onnx"
    if query_embeddings:
        _save_queries(out_dir / "queries.safetensors", query_embeddings, cfg.projection_dim)

    say("measuring parity against torch fp32")
    images = list(parity_images) if parity_images else synthetic_images(parity_image_count, cfg.image_size)
    queries = (
        np.stack([np.asarray(v, np.float64).reshape(-1) for v in query_embeddings.values()])
        if query_embeddings
        else random_queries(4, cfg.projection_dim)
    )
    threads = max(1, min(4, torch.get_num_threads()))
    parity = measure_parity(model, trunks, heads, images, queries, threads=threads)
    by_key = {(p.trunk_precision, p.head): p for p in parity}
    fp32 = by_key[("fp32", "onnx-fp32")]
    if not fp32.ok:
        raise UserError(
            f"fp32 ONNX export does not match torch (min cosine {fp32.min_cosine:.6f}): export is broken"
        )

    dropped: list[str] = []
    for precision in ("int8", "fp16"):
        if precision in trunks and not (by_key[(precision, f"onnx-{precision}")].ok):
            for table in (trunks, heads):
                table.pop(precision).unlink()
            dropped.append(precision)

    report = {
        "images": len(images),
        "queries": int(len(queries)),
        "image_source": "given" if parity_images else "synthetic (seeded)",
        "variants": [p.to_dict() for p in parity],
        "dropped_precisions": dropped,
    }
    (out_dir / "parity.json").write_text(json.dumps(report, indent=2))

    files = [file_entry(out_dir, "head.safetensors", "head_weights")]
    for precision, path in trunks.items():
        files.append(file_entry(out_dir, path.name, "trunk", precision))
    for precision, path in heads.items():
        files.append(file_entry(out_dir, path.name, "head", precision))
    if query_embeddings:
        files.append(file_entry(out_dir, "queries.safetensors", "query_embeddings"))
    files.append(file_entry(out_dir, "parity.json", "parity_report"))

    summary = {
        p.variant: {
            "min_cosine": round(p.min_cosine, 6),
            "score_map_rmse": float(f"{p.score_map_rmse:.3g}"),
            "ok": p.ok,
        }
        for p in parity
    }
    manifest = BundleManifest(
        name=name or out_dir.name,
        description=description,
        vision_config=cfg,
        split_block=model.split_block,
        embedding_dim=cfg.projection_dim,
        logit_scale=float(logit_scale),
        preprocessing=Preprocessing(image_size=cfg.image_size, mean=IMAGENET_MEAN, std=IMAGENET_STD),
        grid=cfg.grid,
        token_layout=TokenLayout(cls_tokens=1, patch_tokens=cfg.num_patches),
        files=tuple(files),
        parity=summary,
        extra=_plain(extra_manifest or {}),
    )
    write_manifest(out_dir, manifest)
    load_bundle(out_dir)  # re-read: the bundle we hand out must pass the same checks the runtime does
    say(f"bundle written to {out_dir}")
    return ExportResult(bundle_dir=out_dir, manifest=manifest, parity=parity, dropped=dropped)
