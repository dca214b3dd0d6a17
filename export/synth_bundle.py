"""Write the compact encoder's model bundle (the embedded default `onboard/assets/compact`).

Uses the project exporter (`export.satellite.export_bundle`: ONNX trunk + head in fp32 and
int8, safetensors head, parity report, manifest with sha256 of every file). fp16 variants are
left out: they only pay off on GPUs and would double the shipped size. Parity is measured on
real SynthAVS tiles with the species prototypes as queries, which are also shipped
(queries.safetensors, one 512-d vector per species name).

The whole encoder's weights are added as `full.safetensors` (for full-scope TTA comparisons in
the bench); its sha256 is recorded in the manifest's `extra.full_weights`.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from onboard.sim.synthavs import WORLD_SEED, generate_episode, species_bank
from onboard.vision.bundle import sha256_of
from onboard.vision.tta import COMPACT_LR_SCALE, LR_SCALE_KEY
from onboard.vision.vit import ClipVisionTransformer

BUNDLE_NAME = "synthavs-compact"
FULL_WEIGHTS = "full.safetensors"  # listed in extra.full_weights with its sha256 (checked on load)


def _identity(model: ClipVisionTransformer) -> tuple[str, str]:
    """(bundle name, description): the shipped default, or a labelled experiment of another size."""
    from export.compact_model import compact_config

    c = model.config
    if c == compact_config():
        return BUNDLE_NAME, "Compact CLIP-style satellite encoder trained on SynthAVS (embedded default)."
    return f"synthavs-w{c.hidden_size}x{c.num_hidden_layers}", (
        f"CLIP-style satellite encoder trained on SynthAVS, width {c.hidden_size}, {c.num_hidden_layers} blocks, "
        f"MLP {c.intermediate_size} (an experiment, not the embedded default; TTA lr scale tuned on the default)."
    )


def write_compact_bundle(
    model: ClipVisionTransformer,
    out_dir: Path,
    training: dict | None = None,
    overwrite: bool = True,
    progress=None,
) -> dict:
    """Export `model` into out_dir/compact; returns a small summary (files, sizes, parity)."""
    from export.satellite import export_bundle

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    full = out_dir / FULL_WEIGHTS
    model.save_safetensors(full)
    bundle_dir = out_dir / "compact"
    tiles = [generate_episode(split, i).tile for split, i in (("in", 0), ("in", 1), ("out", 0), ("out", 1))]
    queries = {sp.name: sp.prototype for sp in species_bank()}
    extra = {
        "trained_on": f"SynthAVS train split, in-domain species only (world seed {WORLD_SEED})",
        "objective": "patch-level multi-positive contrastive (temperature 0.07) + sigmoid calibration",
        "full_weights": {"path": FULL_WEIGHTS, "sha256": sha256_of(full)},
        LR_SCALE_KEY: dict(COMPACT_LR_SCALE),
        "training": {k: v for k, v in (training or {}).items() if k != "history"},
    }
    name, description = _identity(model)
    result = export_bundle(
        model,
        bundle_dir,
        split_block=model.config.num_hidden_layers - 1,
        name=name,
        description=description,
        int8=True,
        fp16=False,
        query_embeddings=queries,
        extra_manifest=extra,
        parity_images=tiles,
        overwrite=overwrite,
        progress=progress,
    )
    shutil.copy2(full, bundle_dir / FULL_WEIGHTS)
    sizes = {p.name: p.stat().st_size for p in sorted(bundle_dir.iterdir()) if p.is_file()}
    return {
        "bundle_dir": str(bundle_dir),
        "bytes_total": sum(sizes.values()),
        "files": sizes,
        "dropped_precisions": result.dropped,
        "parity": {
            p.variant: {"min_cosine": p.min_cosine, "score_map_rmse": p.score_map_rmse} for p in result.parity
        },
    }
