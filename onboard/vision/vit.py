"""Pure-torch CLIP vision transformer, state-dict key-compatible with Hugging Face
`CLIPVisionModelWithProjection` (no `transformers` import at run time).

Output semantics (reference section 2): the last hidden state of every token BEFORE the
post-layernorm, through the visual projection (no bias), L2-normalised; CLS dropped, patches
row-major (row = image y). `post_layernorm` is kept only so checkpoints round-trip; it never
touches the patch embeddings.

The model splits at a block index `split_block` (0 <= k < layers) for test-time adaptation:

    tokens = model.forward_trunk(pixels)           # embeddings + pre-LN + blocks [0, k)
    patches = model.forward_head(tokens)           # blocks [k, L) + projection + L2 norm

The trunk runs once per satellite tile (in ONNX); only the head is adapted. `split_block = L`
would leave no trainable block, so it is rejected. `forward_head(tokens, query_index=...)` computes
only the requested patch outputs: every head block but the last needs all tokens (they feed the
keys/values of the next block), but in the last block only the requested queries and their MLP
rows are computed - what the SPPP loss needs (visited patches only). Regenerating the full map
needs `query_index=None`.

Building a bundle from a trained model (see export/satellite.py):

    from export.satellite import export_bundle
    export_bundle(model, "bundles/my_model", split_block=model.config.num_hidden_layers - 1)

Why ~420 lines: the transformer, its Hugging Face key layout and the trunk/head split are one
contract with the checkpoint format (and with the TTA scopes that reuse the block internals).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from onboard.errors import UserError

ACTIVATIONS = ("quick_gelu", "gelu", "gelu_new", "gelu_pytorch_tanh")
CONFIG_METADATA_KEY = "clip_vision_config"  # safetensors metadata key holding the config JSON


@dataclass(frozen=True)
class ClipVisionConfig:
    """Vision tower hyper-parameters, named as in HF `CLIPVisionConfig` so config.json maps 1:1."""

    image_size: int = 336
    patch_size: int = 14
    hidden_size: int = 1024
    num_hidden_layers: int = 24
    num_attention_heads: int = 16
    intermediate_size: int = 4096
    projection_dim: int = 512  # Search-TTA aligns to BioCLIP's 512-d space (OpenAI's L/14 uses 768)
    layer_norm_eps: float = 1e-5
    hidden_act: str = "quick_gelu"
    num_channels: int = 3

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "hidden_act":
                if value not in ACTIVATIONS:
                    raise UserError(
                        f"vision config: hidden_act {value!r} not one of {', '.join(ACTIVATIONS)}"
                    )
            elif f.name == "layer_norm_eps":
                if not (isinstance(value, (int, float)) and 0 < value < 1):
                    raise UserError(f"vision config: layer_norm_eps must be in (0, 1), got {value!r}")
            elif not (isinstance(value, int) and not isinstance(value, bool) and value > 0):
                raise UserError(f"vision config: {f.name} must be a positive integer, got {value!r}")
        if self.image_size % self.patch_size:
            raise UserError(
                f"vision config: image_size {self.image_size} is not a multiple of patch_size {self.patch_size}"
            )
        if self.hidden_size % self.num_attention_heads:
            raise UserError(
                f"vision config: hidden_size {self.hidden_size} not divisible by "
                f"num_attention_heads {self.num_attention_heads}"
            )

    @property
    def grid(self) -> int:
        """Patches per side (24 for 336/14)."""
        return self.image_size // self.patch_size

    @property
    def num_patches(self) -> int:
        return self.grid * self.grid

    @property
    def num_tokens(self) -> int:
        """CLS + patches (577 for ViT-L/14 @ 336)."""
        return 1 + self.num_patches

    @classmethod
    def vit_l14_336(cls) -> ClipVisionConfig:
        """The Search-TTA satellite encoder (CLIP ViT-L/14 @ 336, 512-d projection)."""
        return cls()

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ClipVisionConfig:
        """From an HF config dict: a `clip_vision_model` config, or a full `clip` config whose
        `vision_config` is used (with the top-level `projection_dim`). Unknown keys are ignored."""
        if not isinstance(data, dict):
            raise UserError("vision config: expected a JSON object")
        if isinstance(data.get("vision_config"), dict):
            vision = dict(data["vision_config"])
            if "projection_dim" in data:
                vision["projection_dim"] = data["projection_dim"]
            data = vision
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})

    def to_dict(self) -> dict[str, Any]:
        """HF-compatible dict (loadable by `transformers.CLIPVisionConfig(**d)`)."""
        return {**asdict(self), "model_type": "clip_vision_model"}


def _activation(name: str) -> Callable[[torch.Tensor], torch.Tensor]:
    if name == "quick_gelu":
        return lambda x: x * torch.sigmoid(1.702 * x)
    if name == "gelu":
        return F.gelu
    return lambda x: F.gelu(x, approximate="tanh")  # gelu_new / gelu_pytorch_tanh


class ClipVisionEmbeddings(nn.Module):
    def __init__(self, config: ClipVisionConfig) -> None:
        super().__init__()
        self.class_embedding = nn.Parameter(torch.zeros(config.hidden_size))
        self.patch_embedding = nn.Conv2d(
            config.num_channels,
            config.hidden_size,
            kernel_size=config.patch_size,
            stride=config.patch_size,
            bias=False,
        )
        self.position_embedding = nn.Embedding(config.num_tokens, config.hidden_size)

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        patches = self.patch_embedding(pixels).flatten(2).transpose(1, 2)  # (B, grid*grid, W), row-major
        cls = self.class_embedding.expand(pixels.shape[0], 1, -1)
        return torch.cat([cls, patches], dim=1) + self.position_embedding.weight


class ClipAttention(nn.Module):
    def __init__(self, config: ClipVisionConfig) -> None:
        super().__init__()
        self.heads = config.num_attention_heads
        self.head_dim = config.hidden_size // config.num_attention_heads
        width = config.hidden_size
        self.q_proj = nn.Linear(width, width)
        self.k_proj = nn.Linear(width, width)
        self.v_proj = nn.Linear(width, width)
        self.out_proj = nn.Linear(width, width)

    def _split_heads(self, x: torch.Tensor) -> torch.Tensor:
        batch, tokens, _ = x.shape
        return x.view(batch, tokens, self.heads, self.head_dim).transpose(1, 2)

    def forward(self, x: torch.Tensor, queries: torch.Tensor | None = None) -> torch.Tensor:
        """Self-attention of `queries` (default: all tokens of x) over all tokens of x."""
        q_in = x if queries is None else queries
        q = self._split_heads(self.q_proj(q_in))
        k = self._split_heads(self.k_proj(x))
        v = self._split_heads(self.v_proj(x))
        out = F.scaled_dot_product_attention(q, k, v)  # scale head_dim**-0.5, as HF CLIP
        batch, _, tokens, _ = out.shape
        y: torch.Tensor = self.out_proj(
            out.transpose(1, 2).reshape(batch, tokens, self.heads * self.head_dim)
        )
        return y


class ClipMLP(nn.Module):
    def __init__(self, config: ClipVisionConfig) -> None:
        super().__init__()
        self.act = _activation(config.hidden_act)
        self.fc1 = nn.Linear(config.hidden_size, config.intermediate_size)
        self.fc2 = nn.Linear(config.intermediate_size, config.hidden_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y: torch.Tensor = self.fc2(self.act(self.fc1(x)))
        return y


class ClipEncoderLayer(nn.Module):
    def __init__(self, config: ClipVisionConfig) -> None:
        super().__init__()
        self.self_attn = ClipAttention(config)
        self.layer_norm1 = nn.LayerNorm(config.hidden_size, eps=config.layer_norm_eps)
        self.mlp = ClipMLP(config)
        self.layer_norm2 = nn.LayerNorm(config.hidden_size, eps=config.layer_norm_eps)

    def forward(self, x: torch.Tensor, query_index: torch.Tensor | None = None) -> torch.Tensor:
        """Pre-LN block. With `query_index` (token indices), only those rows are computed and returned."""
        normed = self.layer_norm1(x)
        h: torch.Tensor
        if query_index is None:
            h = x + self.self_attn(normed)
        else:
            h = x[:, query_index] + self.self_attn(normed, queries=normed[:, query_index])
        y: torch.Tensor = h + self.mlp(self.layer_norm2(h))
        return y


class ClipEncoder(nn.Module):
    def __init__(self, config: ClipVisionConfig) -> None:
        super().__init__()
        self.layers = nn.ModuleList(ClipEncoderLayer(config) for _ in range(config.num_hidden_layers))


class ClipVisionTower(nn.Module):
    """The `vision_model` sub-module of HF's CLIPVisionModelWithProjection (same attribute names)."""

    def __init__(self, config: ClipVisionConfig) -> None:
        super().__init__()
        self.embeddings = ClipVisionEmbeddings(config)
        self.pre_layrnorm = nn.LayerNorm(config.hidden_size, eps=config.layer_norm_eps)  # sic: HF's spelling
        self.encoder = ClipEncoder(config)
        self.post_layernorm = nn.LayerNorm(config.hidden_size, eps=config.layer_norm_eps)  # unused by patches


class ClipVisionTransformer(nn.Module):
    """CLIP vision tower + projection with a trunk/head split at `split_block`.

    `forward(pixels)` -> (B, num_patches, projection_dim) L2-normalised patch embeddings, where
    pixels are (B, 3, image_size, image_size) as produced by `onboard.vision.preprocess`.
    """

    def __init__(self, config: ClipVisionConfig, split_block: int | None = None) -> None:
        super().__init__()
        self.config = config
        self.vision_model = ClipVisionTower(config)
        self.visual_projection = nn.Linear(config.hidden_size, config.projection_dim, bias=False)
        self._split_block = config.num_hidden_layers - 1
        if split_block is not None:
            self.split_block = split_block

    @property
    def split_block(self) -> int:
        """Index of the first head block: the trunk is blocks [0, k), the head blocks [k, L)."""
        return self._split_block

    @split_block.setter
    def split_block(self, value: int) -> None:
        self._split_block = check_split_block(self.config, value)

    @property
    def layers(self) -> nn.ModuleList:
        return self.vision_model.encoder.layers

    def forward_trunk(self, pixels: torch.Tensor) -> torch.Tensor:
        """(B, 3, S, S) pixels -> (B, num_tokens, hidden) tokens after block `split_block - 1`."""
        size = self.config.image_size
        if pixels.ndim != 4 or tuple(pixels.shape[1:]) != (self.config.num_channels, size, size):
            raise ValueError(f"pixels must be (B, 3, {size}, {size}), got {tuple(pixels.shape)}")
        x: torch.Tensor = self.vision_model.pre_layrnorm(self.vision_model.embeddings(pixels))
        for layer in self.layers[: self.split_block]:
            x = layer(x)
        return x

    def forward_head(self, tokens: torch.Tensor, query_index: torch.Tensor | None = None) -> torch.Tensor:
        """Trunk tokens -> L2-normalised patch embeddings (B, num_patches or len(query_index), D).

        tokens: (B, num_tokens, hidden), or (num_tokens, hidden) for one image (output then 2-D).
        query_index: optional 1-D patch indices (0-based, row-major, CLS excluded) to compute.
        """
        return _run_head(
            self.config, list(self.layers[self.split_block :]), self.visual_projection, tokens, query_index
        )

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        return self.forward_head(self.forward_trunk(pixels))

    def head_state_dict(self) -> dict[str, torch.Tensor]:
        """Parameters of the head only (blocks [k, L) + projection), under their full-model keys."""
        prefixes = tuple(
            f"vision_model.encoder.layers.{i}." for i in range(self.split_block, len(self.layers))
        )
        return {
            k: v
            for k, v in self.state_dict().items()
            if k.startswith(prefixes) or k == "visual_projection.weight"
        }

    def extract_head(self) -> ClipVisionHead:
        """A standalone copy of the head (independent parameters)."""
        return ClipVisionHead.from_state_dict(
            self.config, self.split_block, {k: v.detach().clone() for k, v in self.head_state_dict().items()}
        )

    def head_parameters(self) -> list[nn.Parameter]:
        """What TTA adapts: the head blocks and the projection."""
        params = [p for layer in self.layers[self.split_block :] for p in layer.parameters()]
        return params + list(self.visual_projection.parameters())

    def save_safetensors(self, path: str | Path) -> None:
        """Full weights (HF keys) with the config JSON in the file's metadata (see `load_vit`)."""
        from safetensors.torch import save_file

        meta = {CONFIG_METADATA_KEY: json.dumps(self.config.to_dict()), "split_block": str(self.split_block)}
        save_file({k: v.contiguous() for k, v in self.state_dict().items()}, str(path), metadata=meta)


def _run_head(
    config: ClipVisionConfig,
    head_layers: Sequence[nn.Module],  # ClipEncoderLayer blocks (nn.ModuleList is not generic)
    projection: nn.Linear,
    tokens: torch.Tensor,
    query_index: torch.Tensor | None,
) -> torch.Tensor:
    unbatched = tokens.ndim == 2
    x = tokens.unsqueeze(0) if unbatched else tokens
    if x.ndim != 3 or tuple(x.shape[1:]) != (config.num_tokens, config.hidden_size):
        raise ValueError(
            f"tokens must be (B, {config.num_tokens}, {config.hidden_size}), got {tuple(tokens.shape)}"
        )
    for layer in head_layers[:-1]:
        x = layer(x)
    if query_index is None:
        x = head_layers[-1](x)[:, 1:]  # drop CLS
    else:
        query_index = torch.as_tensor(query_index, dtype=torch.long, device=x.device)
        if query_index.ndim != 1 or (
            query_index.numel()
            and not 0 <= int(query_index.min()) <= int(query_index.max()) < config.num_patches
        ):
            raise ValueError(f"query_index must be 1-D patch indices in [0, {config.num_patches})")
        x = head_layers[-1](x, query_index=query_index + 1)  # +1: token 0 is CLS
    out = F.normalize(projection(x), dim=-1)
    return out[0] if unbatched else out


class _Namespace(nn.Module):
    """Empty container so head keys read vision_model.encoder.layers.N... like the full model."""

    # The submodules ClipVisionHead registers (vision_model.encoder, encoder.layers), declared for
    # the type checker only: bare annotations create no class attributes.
    encoder: _Namespace
    layers: nn.ModuleDict


class ClipVisionHead(nn.Module):
    """Only the head (blocks [k, L) + projection): what TTA adapts, without holding the trunk.

    State-dict keys equal the full model's (`vision_model.encoder.layers.{k..L-1}.*`,
    `visual_projection.weight`), so head.safetensors loads here and into a full model alike.
    """

    def __init__(self, config: ClipVisionConfig, split_block: int) -> None:
        super().__init__()
        self.config = config
        self.split_block = check_split_block(config, split_block)
        self.vision_model = _Namespace()
        self.vision_model.encoder = _Namespace()
        self.vision_model.encoder.layers = nn.ModuleDict(
            {str(i): ClipEncoderLayer(config) for i in range(split_block, config.num_hidden_layers)}
        )
        self.visual_projection = nn.Linear(config.hidden_size, config.projection_dim, bias=False)

    def forward(self, tokens: torch.Tensor, query_index: torch.Tensor | None = None) -> torch.Tensor:
        """Same contract as `ClipVisionTransformer.forward_head`."""
        layers = list(self.vision_model.encoder.layers.values())
        return _run_head(self.config, layers, self.visual_projection, tokens, query_index)

    @classmethod
    def from_state_dict(
        cls,
        config: ClipVisionConfig,
        split_block: int,
        state: dict[str, torch.Tensor],
        source: str = "head weights",
    ) -> ClipVisionHead:
        head = cls(config, split_block)
        expected = head.state_dict()
        missing = sorted(set(expected) - set(state))
        unexpected = sorted(set(state) - set(expected))
        if missing or unexpected:
            what = f"missing {missing[0]}" if missing else f"unexpected {unexpected[0]}"
            raise UserError(f"{source}: keys do not match split_block {split_block} ({what})")
        for key, value in state.items():
            if tuple(value.shape) != tuple(expected[key].shape):
                raise UserError(
                    f"{source}: {key} has shape {tuple(value.shape)}, expected {tuple(expected[key].shape)}"
                )
        head.load_state_dict({k: v.float() for k, v in state.items()})
        return head.eval()


def check_split_block(config: ClipVisionConfig, split_block: int) -> int:
    if not isinstance(split_block, int) or isinstance(split_block, bool):
        raise UserError(f"split_block must be an integer, got {split_block!r}")
    if not 0 <= split_block < config.num_hidden_layers:
        raise UserError(
            f"split_block {split_block} out of range: need 0 <= k < {config.num_hidden_layers} "
            "(the head must keep at least one block)"
        )
    return split_block


def init_weights(model: ClipVisionTransformer, seed: int = 0, std: float = 0.02) -> ClipVisionTransformer:
    """Deterministic CLIP-like random init (for tests and for training from scratch)."""
    gen = torch.Generator().manual_seed(seed)
    width = model.config.hidden_size
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "layer_norm" in name or "layrnorm" in name:
                p.fill_(1.0 if name.endswith("weight") else 0.0)
            elif name.endswith("bias"):
                p.zero_()
            else:
                scale = std if p.ndim < 2 else min(std, 1 / math.sqrt(width))
                p.copy_(torch.randn(p.shape, generator=gen) * scale)
    return model
