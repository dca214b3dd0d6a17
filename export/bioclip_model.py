"""Pure-torch OpenCLIP ViT (image + text towers), key-compatible with open_clip state dicts.

BioCLIP is open_clip's `ViT-B-16` (image 224/16, width 768, 12 layers; text 77 tokens, width 512,
8 heads, 12 layers; 512-d embeddings). open_clip itself cannot be imported here (its package
imports torchvision, which this project must not install), so this module re-implements the
classic CLIP architecture with open_clip's parameter names:

    visual.conv1 / class_embedding / positional_embedding / ln_pre / transformer.resblocks.N.* /
    ln_post / proj;  token_embedding / positional_embedding / transformer.resblocks.N.* /
    ln_final / text_projection / logit_scale
    resblocks.N: ln_1, attn.in_proj_weight, attn.in_proj_bias, attn.out_proj, ln_2, mlp.c_fc, mlp.c_proj

Image features: CLS token after ln_post, @ proj. Text features: causal transformer, ln_final, the
token at argmax(token ids) (the end-of-text id is the largest), @ text_projection. Activation:
GELU, or QuickGELU when the config says `quick_gelu: true` (what open_clip does with the config).
"""

from __future__ import annotations

import json
from collections import OrderedDict
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from onboard.errors import UserError


@dataclass(frozen=True)
class OpenClipConfig:
    embed_dim: int = 512
    image_size: int = 224
    patch_size: int = 16
    vision_width: int = 768
    vision_layers: int = 12
    vision_head_width: int = 64
    mlp_ratio: float = 4.0
    context_length: int = 77
    vocab_size: int = 49408
    text_width: int = 512
    text_heads: int = 8
    text_layers: int = 12
    quick_gelu: bool = False

    @classmethod
    def from_open_clip(cls, data: dict[str, Any]) -> OpenClipConfig:
        """From open_clip_config.json ({"model_cfg": {...}}) or a model config (embed_dim, vision_cfg, text_cfg)."""
        cfg = data.get("model_cfg", data) if isinstance(data, dict) else None
        if not isinstance(cfg, dict) or not isinstance(cfg.get("vision_cfg"), dict):
            raise UserError("open_clip config: need embed_dim, vision_cfg and text_cfg")
        v, t = cfg["vision_cfg"], cfg.get("text_cfg") or {}
        unsupported = sorted(
            set(v) - {"image_size", "layers", "width", "patch_size", "head_width", "mlp_ratio"}
        )
        if unsupported:
            raise UserError(
                f"open_clip config: vision_cfg.{unsupported[0]} is not supported (classic ViT only)"
            )
        d = cls()
        return cls(
            embed_dim=int(cfg.get("embed_dim", d.embed_dim)),
            image_size=int(v.get("image_size", d.image_size)),
            patch_size=int(v.get("patch_size", d.patch_size)),
            vision_width=int(v.get("width", d.vision_width)),
            vision_layers=int(v.get("layers", d.vision_layers)),
            vision_head_width=int(v.get("head_width", d.vision_head_width)),
            mlp_ratio=float(v.get("mlp_ratio", d.mlp_ratio)),
            context_length=int(t.get("context_length", d.context_length)),
            vocab_size=int(t.get("vocab_size", d.vocab_size)),
            text_width=int(t.get("width", d.text_width)),
            text_heads=int(t.get("heads", d.text_heads)),
            text_layers=int(t.get("layers", d.text_layers)),
            quick_gelu=bool(cfg.get("quick_gelu", False)),
        )

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class _QuickGELU(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * torch.sigmoid(1.702 * x)


class _Attention(nn.Module):
    def __init__(self, width: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.in_proj_weight = nn.Parameter(torch.empty(3 * width, width))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * width))
        self.out_proj = nn.Linear(width, width)
        nn.init.xavier_uniform_(self.in_proj_weight)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        b, n, w = x.shape
        q, k, v = F.linear(x, self.in_proj_weight, self.in_proj_bias).chunk(3, dim=-1)
        q, k, v = (t.view(b, n, self.heads, w // self.heads).transpose(1, 2) for t in (q, k, v))
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        return self.out_proj(out.transpose(1, 2).reshape(b, n, w))


class _Block(nn.Module):
    def __init__(self, width: int, heads: int, mlp_ratio: float, quick_gelu: bool) -> None:
        super().__init__()
        hidden = int(width * mlp_ratio)
        self.ln_1 = nn.LayerNorm(width)
        self.attn = _Attention(width, heads)
        self.ln_2 = nn.LayerNorm(width)
        act = _QuickGELU() if quick_gelu else nn.GELU()
        self.mlp = nn.Sequential(
            OrderedDict(
                [("c_fc", nn.Linear(width, hidden)), ("gelu", act), ("c_proj", nn.Linear(hidden, width))]
            )
        )

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        x = x + self.attn(self.ln_1(x), mask)
        return x + self.mlp(self.ln_2(x))


class _Transformer(nn.Module):
    def __init__(self, width: int, layers: int, heads: int, mlp_ratio: float, quick_gelu: bool) -> None:
        super().__init__()
        self.resblocks = nn.ModuleList(_Block(width, heads, mlp_ratio, quick_gelu) for _ in range(layers))

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
        for block in self.resblocks:
            x = block(x, mask)
        return x


class _Visual(nn.Module):
    def __init__(self, c: OpenClipConfig) -> None:
        super().__init__()
        w, grid = c.vision_width, c.image_size // c.patch_size
        scale = w**-0.5
        self.conv1 = nn.Conv2d(3, w, kernel_size=c.patch_size, stride=c.patch_size, bias=False)
        self.class_embedding = nn.Parameter(scale * torch.randn(w))
        self.positional_embedding = nn.Parameter(scale * torch.randn(grid * grid + 1, w))
        self.ln_pre = nn.LayerNorm(w)
        self.transformer = _Transformer(
            w, c.vision_layers, w // c.vision_head_width, c.mlp_ratio, c.quick_gelu
        )
        self.ln_post = nn.LayerNorm(w)
        self.proj = nn.Parameter(scale * torch.randn(w, c.embed_dim))

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        x = self.conv1(pixels).flatten(2).transpose(1, 2)
        x = torch.cat([self.class_embedding.expand(x.shape[0], 1, -1), x], dim=1) + self.positional_embedding
        x = self.ln_post(self.transformer(self.ln_pre(x)))
        return x[:, 0] @ self.proj


class OpenClipModel(nn.Module):
    """`encode_image(pixels)` / `encode_text(token_ids)` -> (B, embed_dim), not normalised (as open_clip)."""

    def __init__(self, config: OpenClipConfig) -> None:
        super().__init__()
        c = self.config = config
        self.visual = _Visual(c)
        self.token_embedding = nn.Embedding(c.vocab_size, c.text_width)
        self.positional_embedding = nn.Parameter(0.01 * torch.randn(c.context_length, c.text_width))
        self.transformer = _Transformer(c.text_width, c.text_layers, c.text_heads, c.mlp_ratio, c.quick_gelu)
        self.ln_final = nn.LayerNorm(c.text_width)
        self.text_projection = nn.Parameter(c.text_width**-0.5 * torch.randn(c.text_width, c.embed_dim))
        self.logit_scale = nn.Parameter(torch.tensor(2.6592))
        mask = torch.full((c.context_length, c.context_length), float("-inf")).triu(1)
        self.register_buffer("attn_mask", mask, persistent=False)  # causal, as open_clip

    def encode_image(self, pixels: torch.Tensor) -> torch.Tensor:
        return self.visual(pixels)

    def encode_text(self, tokens: torch.Tensor) -> torch.Tensor:
        n = tokens.shape[1]
        x = self.token_embedding(tokens) + self.positional_embedding[:n]
        x = self.ln_final(self.transformer(x, self.attn_mask[:n, :n]))
        pooled = x[torch.arange(x.shape[0]), tokens.argmax(dim=-1)]
        return pooled @ self.text_projection


def read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    """open_clip weights: .safetensors, or a torch file read with weights_only=True (never unpickled)."""
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(path))
    from onboard.vision.checkpoint import read_torch_tensors

    state = read_torch_tensors(path)  # refuses anything beyond plain tensors / containers in one line
    if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
        state = state["state_dict"]
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise UserError(f"{path}: expected a dict of tensors")
    return {k.removeprefix("module."): v for k, v in state.items()}


WEIGHT_NAMES = ("open_clip_model.safetensors", "open_clip_pytorch_model.bin", "model.safetensors")


def load_open_clip(source: str | Path) -> OpenClipModel:
    """A directory (open_clip_config.json + open_clip_model.safetensors / open_clip_pytorch_model.bin)
    or a weights file (config: open_clip_config.json beside it, else ViT-B-16)."""
    source = Path(source)
    folder = source if source.is_dir() else source.parent
    weights = (
        next((folder / n for n in WEIGHT_NAMES if (folder / n).is_file()), None)
        if source.is_dir()
        else source
    )
    if weights is None or not weights.is_file():
        raise UserError(f"{source}: no open_clip weights ({', '.join(WEIGHT_NAMES)})")
    cfg_path = folder / "open_clip_config.json"
    config = OpenClipConfig()
    if cfg_path.is_file():
        try:
            config = OpenClipConfig.from_open_clip(json.loads(cfg_path.read_text()))
        except ValueError as exc:
            raise UserError(f"{cfg_path}: invalid JSON ({exc})") from None
    model = OpenClipModel(config)
    state = read_state_dict(weights)
    expected = model.state_dict()
    missing, unexpected = sorted(set(expected) - set(state)), sorted(set(state) - set(expected))
    if missing or unexpected:
        what = f"missing {missing[0]}" if missing else f"unexpected {unexpected[0]}"
        raise UserError(f"{weights}: keys do not match the open_clip ViT config ({what})")
    for k, v in state.items():
        if tuple(v.shape) != tuple(expected[k].shape):
            raise UserError(
                f"{weights}: {k} has shape {tuple(v.shape)}, config implies {tuple(expected[k].shape)}"
            )
    model.load_state_dict({k: v.float() for k, v in state.items()})
    return model.eval()


def save_open_clip(
    state: dict[str, Any],
    config: OpenClipConfig,
    folder: str | Path,
    name: str = "open_clip_model.safetensors",
) -> Path:
    """Write `state` and open_clip_config.json in the published layout (tests, hand-made checkpoints).
    `state` may be anything torch.save accepts when `name` is a .bin (tests use that for bad files)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    c = config
    cfg = {
        "model_cfg": {
            "embed_dim": c.embed_dim,
            "quick_gelu": c.quick_gelu,
            "vision_cfg": {
                "image_size": c.image_size,
                "patch_size": c.patch_size,
                "width": c.vision_width,
                "layers": c.vision_layers,
                "head_width": c.vision_head_width,
                "mlp_ratio": c.mlp_ratio,
            },
            "text_cfg": {
                "context_length": c.context_length,
                "vocab_size": c.vocab_size,
                "width": c.text_width,
                "heads": c.text_heads,
                "layers": c.text_layers,
            },
        }
    }
    (folder / "open_clip_config.json").write_text(json.dumps(cfg, indent=2))
    if name.endswith(".safetensors"):
        from safetensors.torch import save_file

        save_file({k: v.contiguous() for k, v in state.items()}, str(folder / name))
    else:
        torch.save(state, folder / name)
    return folder
