"""The reference RL planner's attention policy network, our own torch implementation.

Architecture (reference section 5; issue 12): node features [x/640, y/640, score, visited] for the
576 grid nodes -> Linear(4 -> 128) -> 6 pre-LN encoder layers (8 heads x 16, feed-forward 512)
in which each node attends to its graph neighbours (the 8-neighbourhood, itself excluded, as the
reference's edge mask does) -> one decoder layer in which the current node attends to every node
-> Linear(256 -> 128) over [decoded, current] -> a single-head pointer
10 * tanh(Q K^T / sqrt(128)) over the 8 neighbour slots -> log-softmax.

Parameter names and shapes are the reference's (`encoder.layers.0.multiHeadAttention.w_query`
(8, 128, 16), ..., `pointer.w_key` (128, 128)), so a reference checkpoint - a dict whose
'policy_model' entry is the state dict - loads with strict=True (`load_reference_checkpoint`,
torch.load(weights_only=True): nothing is unpickled beyond tensors and containers).

The neighbour attention is computed by gathering each node's 8 slot keys and values instead of a
dense 576 x 576 masked softmax (the same numbers: masked entries contribute exp(-1e4) = 0). Masks
use a finite -1e4 fill (fp16-safe), never -1e8. The action mask is an input: the planner computes
it outside the graph (onboard.planners.rl).
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import nn

from onboard.core.grid import GRID_N
from onboard.planners.rl import K_SLOTS, SLOT_MOVES, slot_table

INPUT_DIM = 4
EMBED = 128
HEADS = 8
FF = 512
ENCODER_LAYERS = 6
DECODER_LAYERS = 1
TANH_CLIP = 10.0
MASK_FILL = -1e4  # finite and fp16-representable; exp(MASK_FILL - max) is exactly 0 in fp32


def _uniform_init(module: nn.Module) -> None:
    for param in module.parameters():
        bound = 1.0 / math.sqrt(param.size(-1))
        nn.init.uniform_(param, -bound, bound)


class Normalization(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.normalizer = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.normalizer(x)
        return out


class MultiHeadAttention(nn.Module):
    """Reference parameter layout: w_query/w_key/w_value (heads, dim, dim/heads), w_out (heads, dim/heads, dim)."""

    def __init__(self, dim: int = EMBED, heads: int = HEADS) -> None:
        super().__init__()
        self.heads, self.dim, self.head_dim = heads, dim, dim // heads
        self.norm_factor = 1.0 / math.sqrt(self.head_dim)
        self.w_query = nn.Parameter(torch.empty(heads, dim, self.head_dim))
        self.w_key = nn.Parameter(torch.empty(heads, dim, self.head_dim))
        self.w_value = nn.Parameter(torch.empty(heads, dim, self.head_dim))
        self.w_out = nn.Parameter(torch.empty(heads, self.head_dim, dim))
        _uniform_init(self)

    def _proj(self, x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:  # (B, N, e) -> (B, N, H*d)
        return x @ w.permute(1, 0, 2).reshape(self.dim, self.heads * self.head_dim)

    def _out(self, heads: torch.Tensor) -> torch.Tensor:  # (B, Q, H*d) -> (B, Q, e)
        return heads @ self.w_out.reshape(self.heads * self.head_dim, self.dim)

    def dense(self, q: torch.Tensor, kv: torch.Tensor) -> torch.Tensor:
        """Every query attends to every key (the decoder)."""
        b, nq, nk = q.shape[0], q.shape[1], kv.shape[1]
        Q = self._proj(q, self.w_query).reshape(b, nq, self.heads, self.head_dim).transpose(1, 2)
        K = self._proj(kv, self.w_key).reshape(b, nk, self.heads, self.head_dim).transpose(1, 2)
        V = self._proj(kv, self.w_value).reshape(b, nk, self.heads, self.head_dim).transpose(1, 2)
        attn = torch.softmax(self.norm_factor * (Q @ K.transpose(-1, -2)), dim=-1)  # (B, H, Q, K)
        return self._out((attn @ V).transpose(1, 2).reshape(b, nq, self.dim))

    def local(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """Node i attends to its on-grid 8-neighbours (the encoder's edge mask); `valid` (n, n, S)
        flags the on-grid slots of node [col, row]. Nodes are x-major, so x viewed as
        (B, n, n, e) is indexed [b, col, row]: a slot's keys are a shifted slice of the zero-padded
        grid (no gather)."""
        b, n = x.shape[0], valid.shape[0]
        grid = (b, n, n, self.heads, self.head_dim)
        Q = self._proj(x, self.w_query).reshape(grid)
        K = nn.functional.pad(self._proj(x, self.w_key).reshape(b, n, n, self.dim), (0, 0, 1, 1, 1, 1))
        V = nn.functional.pad(self._proj(x, self.w_value).reshape(b, n, n, self.dim), (0, 0, 1, 1, 1, 1))

        def shifted(t: torch.Tensor, dr: int, dc: int) -> torch.Tensor:
            return t[:, 1 + dc : 1 + dc + n, 1 + dr : 1 + dr + n].reshape(grid)

        U = torch.stack(
            [(Q * shifted(K, dr, dc)).sum(-1) for dr, dc in SLOT_MOVES], dim=-1
        )  # (B, n, n, H, S)
        U = torch.where(valid[:, :, None, :], self.norm_factor * U, torch.full_like(U, MASK_FILL))
        attn = torch.softmax(U, dim=-1)
        heads = sum(attn[..., s : s + 1] * shifted(V, dr, dc) for s, (dr, dc) in enumerate(SLOT_MOVES))
        return self._out(torch.as_tensor(heads).reshape(b, n * n, self.dim))


def _feed_forward(dim: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(dim, FF), nn.ReLU(), nn.Linear(FF, dim))


class EncoderLayer(nn.Module):
    def __init__(self, dim: int = EMBED, heads: int = HEADS) -> None:
        super().__init__()
        self.multiHeadAttention = MultiHeadAttention(dim, heads)
        self.normalization1 = Normalization(dim)
        self.feedForward = _feed_forward(dim)
        self.normalization2 = Normalization(dim)

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        h = x + self.multiHeadAttention.local(self.normalization1(x), valid)
        out: torch.Tensor = h + self.feedForward(self.normalization2(h))
        return out


class DecoderLayer(nn.Module):
    def __init__(self, dim: int = EMBED, heads: int = HEADS) -> None:
        super().__init__()
        self.multiHeadAttention = MultiHeadAttention(dim, heads)
        self.normalization1 = Normalization(dim)  # the reference normalises query and memory with it
        self.feedForward = _feed_forward(dim)
        self.normalization2 = Normalization(dim)

    def forward(self, tgt: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        h = tgt + self.multiHeadAttention.dense(self.normalization1(tgt), self.normalization1(memory))
        out: torch.Tensor = h + self.feedForward(self.normalization2(h))
        return out


class Encoder(nn.Module):
    def __init__(self, layers: int = ENCODER_LAYERS) -> None:
        super().__init__()
        self.layers = nn.ModuleList(EncoderLayer() for _ in range(layers))


class Decoder(nn.Module):
    def __init__(self, layers: int = DECODER_LAYERS) -> None:
        super().__init__()
        self.layers = nn.ModuleList(DecoderLayer() for _ in range(layers))


class SingleHeadAttention(nn.Module):
    """The pointer: 10 * tanh(Q K^T / sqrt(dim)) over the slots, masked, log-softmax."""

    def __init__(self, dim: int = EMBED) -> None:
        super().__init__()
        self.norm_factor = 1.0 / math.sqrt(dim)
        self.w_query = nn.Parameter(torch.empty(dim, dim))
        self.w_key = nn.Parameter(torch.empty(dim, dim))
        _uniform_init(self)

    def logits(self, q: torch.Tensor, k: torch.Tensor) -> torch.Tensor:  # (B, 1, e), (B, S, e) -> (B, S)
        U = self.norm_factor * ((q @ self.w_query) @ (k @ self.w_key).transpose(1, 2))
        return TANH_CLIP * torch.tanh(U.squeeze(1))


class PolicyNet(nn.Module):
    """forward(nodes (B, N, 4), current (B,), slot_nodes (B, 8), slot_mask (B, 8) bool) -> logp (B, 8)."""

    def __init__(self, n: int = GRID_N, encoder_layers: int = ENCODER_LAYERS) -> None:
        super().__init__()
        self.initial_embedding = nn.Linear(INPUT_DIM, EMBED)
        self.current_embedding = nn.Linear(2 * EMBED, EMBED)
        self.encoder = Encoder(encoder_layers)
        self.decoder = Decoder()
        self.pointer = SingleHeadAttention()
        _, valid = slot_table(n)
        # a graph constant, not a parameter: a reference state dict has no such key
        self.register_buffer(
            "nbr_valid", torch.from_numpy(valid.reshape(n, n, K_SLOTS).copy()), persistent=False
        )
        self.n = n

    def encode(self, nodes: torch.Tensor) -> torch.Tensor:
        h: torch.Tensor = self.initial_embedding(nodes)
        for layer in self.encoder.layers:
            h = layer(h, self.nbr_valid)
        return h

    def logits(self, nodes: torch.Tensor, current: torch.Tensor, slot_nodes: torch.Tensor) -> torch.Tensor:
        """Unmasked tanh-clipped pointer logits (B, 8)."""
        h = self.encode(nodes)
        batch = torch.arange(h.shape[0], device=h.device)
        cur = h[batch, current].unsqueeze(1)  # (B, 1, e)
        neighbours = h[batch[:, None], slot_nodes]  # (B, 8, e)
        dec = cur
        for layer in self.decoder.layers:
            dec = layer(dec, h)
        query = self.current_embedding(torch.cat((dec, cur), dim=-1))
        return self.pointer.logits(query, neighbours)

    def forward(
        self, nodes: torch.Tensor, current: torch.Tensor, slot_nodes: torch.Tensor, slot_mask: torch.Tensor
    ) -> torch.Tensor:
        u = self.logits(nodes, current, slot_nodes)
        u = torch.where(slot_mask, u, torch.full_like(u, MASK_FILL))
        return torch.log_softmax(u, dim=-1)


def load_reference_checkpoint(path: Path | str, n: int = GRID_N) -> PolicyNet:
    """A PolicyNet from a reference-format checkpoint ({'policy_model': state_dict, ...}), strict."""
    ckpt = torch.load(str(path), map_location="cpu", weights_only=True)
    if not isinstance(ckpt, dict) or "policy_model" not in ckpt:
        raise ValueError(f"{path}: not a reference RL checkpoint (no 'policy_model' entry)")
    net = PolicyNet(n)
    net.load_state_dict(ckpt["policy_model"], strict=True)
    return net.eval()


def save_safetensors(net: PolicyNet, path: Path | str, metadata: dict[str, str] | None = None) -> None:
    from safetensors.torch import save_file

    state = {k: v.detach().contiguous() for k, v in net.state_dict().items()}
    save_file(state, str(path), metadata=metadata or {})


def load_safetensors(path: Path | str, n: int = GRID_N) -> PolicyNet:
    from safetensors.torch import load_file

    net = PolicyNet(n)
    net.load_state_dict(load_file(str(path)), strict=True)
    return net.eval()


__all__ = ["K_SLOTS", "PolicyNet", "load_reference_checkpoint", "load_safetensors", "save_safetensors"]
