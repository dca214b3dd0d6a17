"""Shared fixtures: a tiny random ViT and a tiny exported bundle (fp32 only, for speed)."""

from __future__ import annotations

import pytest
import torch

from onboard.vision.vit import ClipVisionConfig, ClipVisionTransformer, init_weights

TINY_CONFIG = ClipVisionConfig(
    image_size=56,
    patch_size=14,
    hidden_size=32,
    intermediate_size=64,
    num_hidden_layers=2,
    num_attention_heads=4,
    projection_dim=16,
)


@pytest.fixture(scope="session")
def tiny_vit() -> ClipVisionTransformer:
    torch.set_num_threads(1)
    return init_weights(ClipVisionTransformer(TINY_CONFIG, split_block=1), seed=7).eval()


@pytest.fixture(scope="session")
def tiny_bundle_dir(tmp_path_factory, tiny_vit):
    import numpy as np

    from export.satellite import export_bundle

    out = tmp_path_factory.mktemp("bundle") / "tiny"
    rng = np.random.default_rng(0)
    export_bundle(
        tiny_vit,
        out,
        int8=False,
        fp16=False,
        query_embeddings={"red_car": rng.normal(size=16), "tree": rng.normal(size=16)},
        parity_image_count=1,
    )
    return out
