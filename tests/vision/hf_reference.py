"""Reference models from HF transformers (random tiny configs) for the vision tests."""

from __future__ import annotations

import pytest
import torch

transformers = pytest.importorskip("transformers")

TINY = dict(
    image_size=56,
    patch_size=14,
    hidden_size=32,
    intermediate_size=64,
    num_hidden_layers=3,
    num_attention_heads=4,
    projection_dim=16,
)


def hf_model(seed: int = 0, **overrides):
    torch.manual_seed(seed)
    cfg = transformers.CLIPVisionConfig(**{**TINY, **overrides})
    model = transformers.CLIPVisionModelWithProjection(cfg).eval()
    with torch.no_grad():  # HF inits LayerNorms to 1/0 and biases to 0: perturb so every weight matters
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    return model


def reference_patches(hf_model, pixels: torch.Tensor) -> torch.Tensor:
    """The reference recipe spelled with HF: last hidden state (pre post-LN) -> projection -> L2, no CLS."""
    with torch.no_grad():
        hidden = hf_model.vision_model(pixel_values=pixels).last_hidden_state
        return torch.nn.functional.normalize(hf_model.visual_projection(hidden), dim=-1)[:, 1:]
