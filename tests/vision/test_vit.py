"""vit.py against HF transformers' CLIPVisionModelWithProjection (random tiny configs, offline)."""

from __future__ import annotations

import pytest
import torch

from onboard.errors import UserError
from onboard.vision.checkpoint import load_hf_directory, load_vit
from onboard.vision.vit import ClipVisionConfig, ClipVisionTransformer, init_weights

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


def _hf_model(seed: int = 0, **overrides):
    torch.manual_seed(seed)
    cfg = transformers.CLIPVisionConfig(**{**TINY, **overrides})
    model = transformers.CLIPVisionModelWithProjection(cfg).eval()
    with torch.no_grad():  # HF inits LayerNorms to 1/0 and biases to 0: perturb so every weight matters
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    return model


def _reference_patches(hf_model, pixels: torch.Tensor) -> torch.Tensor:
    """The reference recipe spelled with HF: last hidden state (pre post-LN) -> projection -> L2, no CLS."""
    with torch.no_grad():
        hidden = hf_model.vision_model(pixel_values=pixels).last_hidden_state
        return torch.nn.functional.normalize(hf_model.visual_projection(hidden), dim=-1)[:, 1:]


@pytest.fixture(scope="module")
def hf_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("hf_clip")
    model = _hf_model()
    model.save_pretrained(path)
    return path, model


def test_state_dict_keys_match_hf():
    hf = _hf_model()
    ours = ClipVisionTransformer(ClipVisionConfig(**TINY))
    hf_keys = {k for k in hf.state_dict() if not k.endswith("position_ids")}
    assert set(ours.state_dict()) == hf_keys
    for key, value in ours.state_dict().items():
        assert value.shape == hf.state_dict()[key].shape, key


@pytest.mark.parametrize("act", ["quick_gelu", "gelu"])
def test_output_equals_hf(act):
    hf = _hf_model(hidden_act=act)
    ours = ClipVisionTransformer(ClipVisionConfig(**TINY, hidden_act=act)).eval()
    ours.load_state_dict({k: v for k, v in hf.state_dict().items() if not k.endswith("position_ids")})
    pixels = torch.randn(2, 3, 56, 56)
    with torch.no_grad():
        got = ours(pixels)
    want = _reference_patches(hf, pixels)
    assert got.shape == (2, 16, 16)
    torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(got.norm(dim=-1), torch.ones(2, 16))


def test_load_hf_directory_safetensors(hf_dir):
    path, hf = hf_dir
    model = load_hf_directory(path)
    pixels = torch.randn(1, 3, 56, 56)
    with torch.no_grad():
        torch.testing.assert_close(model(pixels), _reference_patches(hf, pixels), atol=1e-5, rtol=1e-5)


def test_load_hf_directory_pytorch_bin(tmp_path, hf_dir):
    path, hf = hf_dir
    (tmp_path / "config.json").write_text((path / "config.json").read_text())
    torch.save(hf.state_dict(), tmp_path / "pytorch_model.bin")
    model = load_hf_directory(tmp_path)
    pixels = torch.randn(1, 3, 56, 56)
    with torch.no_grad():
        torch.testing.assert_close(model(pixels), _reference_patches(hf, pixels), atol=1e-5, rtol=1e-5)


def test_load_hf_rejects_wrong_config(tmp_path, hf_dir):
    path, _ = hf_dir
    (tmp_path / "config.json").write_text(
        (path / "config.json").read_text().replace('"hidden_size": 32', '"hidden_size": 64')
    )
    (tmp_path / "model.safetensors").write_bytes((path / "model.safetensors").read_bytes())
    with pytest.raises(UserError, match="shape"):
        load_hf_directory(tmp_path)


def test_load_hf_rejects_missing_weights_and_corrupt_file(tmp_path, hf_dir):
    path, _ = hf_dir
    (tmp_path / "config.json").write_text((path / "config.json").read_text())
    with pytest.raises(UserError, match="no model.safetensors"):
        load_hf_directory(tmp_path)
    (tmp_path / "model.safetensors").write_bytes(b"garbage" * 10)
    with pytest.raises(UserError, match="not a valid safetensors"):
        load_hf_directory(tmp_path)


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
