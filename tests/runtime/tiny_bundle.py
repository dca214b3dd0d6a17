"""A tiny randomly initialised bundle with the real architecture and a 24x24 grid, 512-d output."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def make_tiny_bundle(out: Path) -> Path:
    import torch

    from export.satellite import export_bundle
    from onboard.vision.vit import ClipVisionConfig, ClipVisionTransformer, init_weights

    torch.manual_seed(0)
    cfg = ClipVisionConfig(
        image_size=96,
        patch_size=4,
        hidden_size=32,
        intermediate_size=64,
        num_hidden_layers=2,
        num_attention_heads=4,
        projection_dim=512,
    )
    model = init_weights(ClipVisionTransformer(cfg, split_block=1), seed=3).eval()
    rng = np.random.default_rng(0)
    export_bundle(
        model,
        out,
        int8=False,
        fp16=False,
        query_embeddings={"target": rng.normal(size=512)},
        parity_image_count=1,
    )
    return out
