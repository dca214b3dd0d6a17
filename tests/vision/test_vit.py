"""vit.py against HF transformers' CLIPVisionModelWithProjection (random tiny configs, offline)."""

from __future__ import annotations

import pytest
import torch

from onboard.errors import UserError
from onboard.vision.checkpoint import load_vit
from onboard.vision.vit import ClipVisionConfig, ClipVisionTransformer, init_weights

from .hf_reference import TINY, hf_model, reference_patches

transformers = pytest.importorskip("transformers")


def test_state_dict_keys_match_hf():
    hf = hf_model()
    ours = ClipVisionTransformer(ClipVisionConfig(**TINY))
    hf_keys = {k for k in hf.state_dict() if not k.endswith("position_ids")}
    assert set(ours.state_dict()) == hf_keys
    for key, value in ours.state_dict().items():
        assert value.shape == hf.state_dict()[key].shape, key


@pytest.mark.parametrize("act", ["quick_gelu", "gelu"])
def test_output_equals_hf(act):
    hf = hf_model(hidden_act=act)
    ours = ClipVisionTransformer(ClipVisionConfig(**TINY, hidden_act=act)).eval()
    ours.load_state_dict({k: v for k, v in hf.state_dict().items() if not k.endswith("position_ids")})
    pixels = torch.randn(2, 3, 56, 56)
    with torch.no_grad():
        got = ours(pixels)
    want = reference_patches(hf, pixels)
    assert got.shape == (2, 16, 16)
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(got.norm(dim=-1), torch.ones(2, 16))


@pytest.mark.parametrize("split", [0, 1, 2])
def test_trunk_head_split_equals_full(split):
    model = init_weights(ClipVisionTransformer(ClipVisionConfig(**TINY)), seed=1).eval()
    pixels = torch.randn(1, 3, 56, 56)
    with torch.no_grad():
        full = model(pixels)
        model.split_block = split
        tokens = model.forward_trunk(pixels)
        assert tokens.shape == (1, 17, 32)
        torch.testing.assert_close(model.forward_head(tokens), full, atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize("split", [0, 2])
def test_head_query_subset_equals_full_rows(split):
    model = init_weights(ClipVisionTransformer(ClipVisionConfig(**TINY), split_block=split), seed=2).eval()
    tokens = model.forward_trunk(torch.randn(1, 3, 56, 56)).detach()
    index = torch.tensor([15, 0, 7, 7])  # unsorted, with a repeat (revisited cell)
    full = model.forward_head(tokens)
    subset = model.forward_head(tokens, query_index=index)
    torch.testing.assert_close(subset, full[:, index], atol=1e-6, rtol=1e-6)
    # 2-D tokens -> 2-D output; gradients flow to head parameters only through the subset
    subset2d = model.forward_head(tokens[0], query_index=index)
    assert subset2d.shape == (4, 16)
    subset2d.sum().backward()
    assert all(p.grad is not None for p in model.head_parameters())
    with pytest.raises(ValueError, match="query_index"):
        model.forward_head(tokens, query_index=torch.tensor([16]))


def test_split_block_and_config_validation():
    cfg = ClipVisionConfig(**TINY)
    with pytest.raises(UserError, match="split_block"):
        ClipVisionTransformer(cfg, split_block=3)
    with pytest.raises(UserError, match="multiple"):
        ClipVisionConfig(**{**TINY, "image_size": 50})
    with pytest.raises(UserError, match="hidden_act"):
        ClipVisionConfig(**{**TINY, "hidden_act": "relu"})
    big = ClipVisionConfig.vit_l14_336()
    assert (big.grid, big.num_tokens, big.hidden_size, big.projection_dim) == (24, 577, 1024, 512)


def test_head_state_dict_and_safetensors_roundtrip(tmp_path):
    model = init_weights(ClipVisionTransformer(ClipVisionConfig(**TINY), split_block=2), seed=3).eval()
    head = model.head_state_dict()
    assert "visual_projection.weight" in head
    assert all(".layers.2." in k or k == "visual_projection.weight" for k in head)
    model.save_safetensors(tmp_path / "vit.safetensors")
    loaded = load_vit(tmp_path / "vit.safetensors")
    assert loaded.split_block == 2 and loaded.config == model.config
    pixels = torch.randn(1, 3, 56, 56)
    with torch.no_grad():
        torch.testing.assert_close(loaded(pixels), model(pixels))


def test_standalone_head_matches_and_has_full_model_keys():
    from onboard.vision.vit import ClipVisionHead

    model = init_weights(ClipVisionTransformer(ClipVisionConfig(**TINY), split_block=1), seed=4).eval()
    head = model.extract_head()
    assert set(head.state_dict()) == set(model.head_state_dict())
    tokens = model.forward_trunk(torch.randn(2, 3, 56, 56)).detach()
    index = torch.tensor([3, 9])
    with torch.no_grad():
        torch.testing.assert_close(head(tokens), model.forward_head(tokens))
        torch.testing.assert_close(
            head(tokens, query_index=index), model.forward_head(tokens, query_index=index)
        )
    with pytest.raises(UserError, match="keys do not match"):
        ClipVisionHead.from_state_dict(model.config, 2, model.head_state_dict())
    # the copy is independent: adapting it leaves the model untouched
    with torch.no_grad():
        head.visual_projection.weight.add_(1.0)
    assert not torch.equal(head.visual_projection.weight, model.visual_projection.weight)
