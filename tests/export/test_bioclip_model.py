"""The pure-torch OpenCLIP ViT against transformers' CLIPModel (same architecture, small random config).

open_clip's own classes cannot be imported here (open_clip.transformer imports open_clip.utils, which
imports torchvision), so parity is checked against transformers' independent CLIP implementation,
whose weights are renamed to open_clip's keys (the inverse of transformers' open_clip conversion).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from export.bioclip_model import OpenClipConfig, OpenClipModel, load_open_clip, save_open_clip
from onboard.errors import UserError

transformers = pytest.importorskip("transformers")

SMALL = OpenClipConfig(
    embed_dim=16,
    image_size=32,
    patch_size=8,
    vision_width=32,
    vision_layers=2,
    vision_head_width=16,
    context_length=12,
    vocab_size=50,
    text_width=24,
    text_heads=2,
    text_layers=2,
)


def hf_clip(config: OpenClipConfig) -> transformers.CLIPModel:
    act = "quick_gelu" if config.quick_gelu else "gelu"
    cfg = transformers.CLIPConfig(
        projection_dim=config.embed_dim,
        vision_config=dict(
            image_size=config.image_size,
            patch_size=config.patch_size,
            hidden_size=config.vision_width,
            num_hidden_layers=config.vision_layers,
            intermediate_size=4 * config.vision_width,
            num_attention_heads=config.vision_width // config.vision_head_width,
            hidden_act=act,
        ),
        text_config=dict(
            vocab_size=config.vocab_size,
            hidden_size=config.text_width,
            num_hidden_layers=config.text_layers,
            intermediate_size=4 * config.text_width,
            num_attention_heads=config.text_heads,
            max_position_embeddings=config.context_length,
            hidden_act=act,
            eos_token_id=2,
        ),  # eos 2: transformers' legacy argmax pooling, as CLIP
    )
    torch.manual_seed(0)
    model = transformers.CLIPModel(cfg).eval()
    with torch.no_grad():  # non-trivial layer norms and biases, so a swapped key would show
        for name, p in model.named_parameters():
            if "norm" in name or name.endswith("bias"):
                p.add_(0.1 * torch.randn_like(p))
    return model


def to_open_clip(hf: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    out = {}

    def blocks(src: str, dst: str, layers: int) -> None:
        for i in range(layers):
            s, d = f"{src}.encoder.layers.{i}", f"{dst}.resblocks.{i}"
            out[f"{d}.attn.in_proj_weight"] = torch.cat([hf[f"{s}.self_attn.{n}_proj.weight"] for n in "qkv"])
            out[f"{d}.attn.in_proj_bias"] = torch.cat([hf[f"{s}.self_attn.{n}_proj.bias"] for n in "qkv"])
            for a, b in (
                ("self_attn.out_proj", "attn.out_proj"),
                ("layer_norm1", "ln_1"),
                ("layer_norm2", "ln_2"),
                ("mlp.fc1", "mlp.c_fc"),
                ("mlp.fc2", "mlp.c_proj"),
            ):
                out[f"{d}.{b}.weight"], out[f"{d}.{b}.bias"] = hf[f"{s}.{a}.weight"], hf[f"{s}.{a}.bias"]

    v = "vision_model"
    out["visual.conv1.weight"] = hf[f"{v}.embeddings.patch_embedding.weight"]
    out["visual.class_embedding"] = hf[f"{v}.embeddings.class_embedding"]
    out["visual.positional_embedding"] = hf[f"{v}.embeddings.position_embedding.weight"]
    for a, b in (("pre_layrnorm", "ln_pre"), ("post_layernorm", "ln_post")):
        out[f"visual.{b}.weight"], out[f"visual.{b}.bias"] = hf[f"{v}.{a}.weight"], hf[f"{v}.{a}.bias"]
    out["visual.proj"] = hf["visual_projection.weight"].T
    blocks(v, "visual.transformer", SMALL.vision_layers)
    t = "text_model"
    out["token_embedding.weight"] = hf[f"{t}.embeddings.token_embedding.weight"]
    out["positional_embedding"] = hf[f"{t}.embeddings.position_embedding.weight"]
    out["ln_final.weight"], out["ln_final.bias"] = (
        hf[f"{t}.final_layer_norm.weight"],
        hf[f"{t}.final_layer_norm.bias"],
    )
    out["text_projection"] = hf["text_projection.weight"].T
    out["logit_scale"] = hf["logit_scale"]
    blocks(t, "transformer", SMALL.text_layers)
    return {k: v.contiguous() for k, v in out.items()}


def _tokens(batch: int = 3) -> torch.Tensor:
    rng = np.random.default_rng(0)
    ids = np.zeros((batch, SMALL.context_length), dtype=np.int64)
    for b in range(batch):
        n = 3 + b
        ids[b, 0] = SMALL.vocab_size - 2  # start-of-text
        ids[b, 1 : n + 1] = rng.integers(1, SMALL.vocab_size - 2, size=n)
        ids[b, n + 1] = SMALL.vocab_size - 1  # end-of-text: the largest id, where features are pooled
    return torch.from_numpy(ids)


@pytest.mark.parametrize("quick_gelu", [False, True])
def test_image_and_text_features_match_transformers_clip(quick_gelu):
    config = OpenClipConfig(**{**SMALL.to_dict(), "quick_gelu": quick_gelu})
    hf = hf_clip(config)
    ours = OpenClipModel(config).eval()
    ours.load_state_dict(to_open_clip(hf.state_dict()))
    pixels = torch.randn(2, 3, config.image_size, config.image_size)
    tokens = _tokens()
    with torch.no_grad():
        ref_img = hf.get_image_features(pixel_values=pixels)
        ref_txt = hf.get_text_features(input_ids=tokens)
        ref_img, ref_txt = (getattr(r, "pooler_output", r) for r in (ref_img, ref_txt))
        torch.testing.assert_close(ours.encode_image(pixels), ref_img, atol=1e-5, rtol=1e-4)
        torch.testing.assert_close(ours.encode_text(tokens), ref_txt, atol=1e-5, rtol=1e-4)


def test_state_dict_keys_are_open_clips():
    keys = set(OpenClipModel(SMALL).state_dict())
    assert {
        "visual.conv1.weight",
        "visual.proj",
        "text_projection",
        "token_embedding.weight",
        "logit_scale",
        "visual.transformer.resblocks.1.attn.in_proj_weight",
        "transformer.resblocks.0.mlp.c_proj.bias",
        "visual.ln_post.weight",
        "ln_final.bias",
        "positional_embedding",
    } <= keys
    assert "attn_mask" not in keys  # a non-persistent buffer, as in open_clip


def _write(folder, state, config=SMALL, name="open_clip_pytorch_model.bin"):
    return save_open_clip(state, config, folder, name)


def test_load_open_clip_directory_and_reject_mismatches_and_pickles(tmp_path):
    model = OpenClipModel(SMALL)
    folder = _write(
        tmp_path / "ok", {"state_dict": {f"module.{k}": v for k, v in model.state_dict().items()}}
    )
    loaded = load_open_clip(folder)
    tokens = _tokens(1)
    with torch.no_grad():
        torch.testing.assert_close(loaded.encode_text(tokens), model.eval().encode_text(tokens))
    bad = dict(model.state_dict())
    bad.pop("visual.proj")
    with pytest.raises(UserError, match="missing visual.proj"):
        load_open_clip(_write(tmp_path / "missing", bad))

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    with pytest.raises(
        UserError, match=r"refused: this pickle loads more than tensors \(print\); nothing in it was run"
    ):
        load_open_clip(_write(tmp_path / "evil", {"x": Evil()}))
    with pytest.raises(UserError, match="no open_clip weights"):
        load_open_clip(tmp_path / "nothing")
    st = save_open_clip(model.state_dict(), SMALL, tmp_path / "st")  # the safetensors layout
    torch.testing.assert_close(load_open_clip(st).encode_text(tokens), model.encode_text(tokens))
