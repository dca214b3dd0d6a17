"""Reference-mode test-time adaptation: one SPPP-loss Adam step from the base weights, then a new map.

    engine = TTAEngine(encoder, query, scope="head")       # regions fitted once, here
    planner_map = engine.update(samples, step)             # samples: [((row, col), c_i), ...]

The published procedure, exactly: one Adam step on the SPPP loss from the base weights, lr
1e-6 -> 1e-5 over 576 steps (times the bundle's per-scope scale). The robust onboard mode and
make_engine, which builds either, are in onboard/vision/tta_onboard.py.

Scopes (what is adapted; everything else is frozen and its activations cached once per tile):
- `head`   the bundle's head: transformer blocks [split, L) + projection, on the cached trunk
           tokens (the trunk never re-runs).
- `last-k` only the last k blocks of the head + projection; the earlier head blocks run once.
- `mlp`    the fast scope: in the last block only LayerNorm 2 + MLP, and the projection. The last
           block's attention is frozen, so its output (the pre-MLP residual stream of all 577
           tokens) is computed once per tile and cached; the loss pass runs LN2 + MLP + projection
           on the visited patches only and the new map on the 576 cached rows (no attention, no
           earlier block ever re-runs). Its gradient and step for those parameters equal the
           `head` scope's exactly; `head` also moves the attention weights.
- `full`   the whole encoder in torch (the reference procedure, for comparison): needs the full
           weights and the preprocessed tile.
Each update resets to the base weights with a fresh Adam optimiser (reference section 4). The
loss needs only the visited patches, so the last block computes only those query tokens; the
map regeneration afterwards runs every token without gradients.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import cast

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from onboard.core.regions import Regions, select_regions
from onboard.core.scoremap import ScoreMap, to_grid
from onboard.core.sppp import (
    Sample,
    learning_rate,
    negative_weights,
    sample_indices,
    sppp_loss,
)
from onboard.errors import UserError
from onboard.vision.encoder_protocol import TorchHeadEncoder
from onboard.vision.vit import ClipEncoderLayer, ClipVisionHead, ClipVisionTransformer, _run_head

SCOPES = ("head", "last-k", "mlp", "full")
# Multipliers of the reference schedule (1e-6 -> 1e-5) belong to the model: the reference value
# (1.0) was tuned for ViT-L/14 full fine-tuning and is the default for any bundle that does not
# say otherwise. A bundle states its own per scope in manifest `extra.tta_lr_scale`; the compact
# SynthAVS model ships COMPACT_LR_SCALE, chosen by `searchtta bench --suite synth` sweeps
# (docs/tta.md): one Adam step moves every weight by about lr, so a small model adapted in one
# block needs a larger step to change its map measurably.
REFERENCE_LR_SCALE = 1.0
# mlp: 1000, chosen on tuning world seed 100 (200 episodes; 350 / 700 / 1000 / 1500 tried: the largest
# found-% gain whose last map is not farther from the ground truth than the first; docs/tta.md).
COMPACT_LR_SCALE = {"head": 700.0, "last-k": 700.0, "mlp": 1000.0, "full": 100.0}
LR_SCALE_KEY = "tta_lr_scale"
# Precision of the mlp scope's map regeneration (the loss pass, gradients and step are always fp32;
# other scopes always fp32). bf16: only the adapted weights' change is multiplied in bf16, around
# fp32 activations cached at the base weights (TTAEngine._map_bf16); on a CPU with AMX-BF16 those
# matmuls run ~7x faster than fp32. `searchtta profile` reports the map difference to fp32.
PRECISIONS = ("fp32", "bf16")
# The mlp scope's step direction: "sign" is Adam's first step (the reference: every weight moves by
# lr); "gradient" the gradient's own direction, tensor by tensor, at the sign step's L2 length
# (`gradient_step`; the onboard mode's, for the perfect sensor: issue 13 rounds 5-6).
DIRECTIONS = ("sign", "gradient")


def bundle_lr_scale(encoder: object, scope: str) -> float:
    """The lr scale the encoder's bundle states for `scope` (manifest extra), else the reference.

    Any object: read through `encoder.bundle.manifest.extra` where it has them (a bundle-less
    encoder, or any other object, adapts at the reference scale)."""
    manifest = getattr(getattr(encoder, "bundle", None), "manifest", None)
    table = (getattr(manifest, "extra", None) or {}).get(LR_SCALE_KEY) or {}
    if not isinstance(table, dict):
        raise UserError(f"bundle manifest extra.{LR_SCALE_KEY} must map scope -> scale, got {table!r}")
    value = table.get(scope, REFERENCE_LR_SCALE)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise UserError(f"bundle manifest extra.{LR_SCALE_KEY}.{scope} must be a number, got {value!r}")
    return float(value)


class TTAEngine:
    def __init__(
        self,
        encoder: TorchHeadEncoder,
        query: np.ndarray,
        scope: str = "head",
        lr_scale: float | None = None,
        last_k: int = 1,
        full_model: ClipVisionTransformer | None = None,
        pixels: np.ndarray | None = None,
        regions: Regions | None = None,
        seed: int = 0,
        precision: str = "fp32",
        direction: str = "sign",
    ) -> None:
        if scope not in SCOPES:
            raise UserError(f"unknown TTA scope {scope!r}; choose one of {', '.join(SCOPES)}")
        check_direction(direction, scope)
        self.direction = direction
        if precision not in PRECISIONS:
            raise UserError(f"unknown TTA precision {precision!r}; choose one of {', '.join(PRECISIONS)}")
        self.scope = scope
        self.precision = precision if scope == "mlp" else "fp32"  # bf16: the mlp scope's new map only
        self.grid = int(encoder.grid)
        self.logit_scale = float(encoder.logit_scale)
        self.lr_scale = bundle_lr_scale(encoder, scope) if lr_scale is None else float(lr_scale)
        if not self.lr_scale > 0:
            raise UserError(f"TTA lr scale must be > 0, got {self.lr_scale}")
        q = np.asarray(query, dtype=np.float32).reshape(-1)
        if not np.all(np.isfinite(q)) or np.linalg.norm(q) == 0:
            raise UserError("TTA query embedding must be finite and non-zero")
        self.query = torch.from_numpy(q / np.linalg.norm(q))
        self.regions = regions if regions is not None else select_regions(encoder.patch_embeddings(), seed)
        self.last_loss: float | None = None
        self._deltas: tuple[torch.Tensor, ...] | None = None  # scope mlp, bf16: the big weights' step
        self.last_scores: ScoreMap | None = None
        self._build(encoder, scope, last_k, full_model, pixels)
        self._base = [p.detach().clone() for p in self.params]

    # -------------------------------------------------------------------------------------------
    def _build(
        self,
        encoder: TorchHeadEncoder,
        scope: str,
        last_k: int,
        full_model: ClipVisionTransformer | None,
        pixels: np.ndarray | None,
    ) -> None:
        if scope == "full":
            if full_model is None or pixels is None:
                raise UserError("TTA scope 'full' needs the full torch weights and the tile (bench only)")
            model = full_model.float().train(False)
            self.model: ClipVisionTransformer | ClipVisionHead = model  # never reassigned after _build
            px = torch.from_numpy(np.ascontiguousarray(pixels, dtype=np.float32))
            self.params: list[nn.Parameter] = [p for p in self.model.parameters()]
            self._forward: Callable[[torch.Tensor | None], torch.Tensor] = lambda idx: model.forward_head(
                model.forward_trunk(px), idx
            )[0]
            return
        head = encoder.build_torch_head().train(False)
        tokens = encoder.trunk_tokens()
        # ModuleDict.values() is typed as plain Modules: the head's blocks are ClipEncoderLayers
        layers = cast("list[ClipEncoderLayer]", list(head.vision_model.encoder.layers.values()))
        if scope == "mlp":
            self._build_mlp(head, tokens, layers)
            return
        if scope == "last-k":
            if not 0 <= last_k <= len(layers):
                raise UserError(
                    f"last_k must be in 0..{len(layers)} (head blocks; 0 = projection only), got {last_k}"
                )
            frozen = len(layers) if last_k == 0 else len(layers) - last_k
            with torch.no_grad():
                for layer in layers[:frozen]:
                    tokens = layer(tokens)
            layers = layers[frozen:]
        for p in head.parameters():
            p.requires_grad_(False)
        self.params = [p for layer in layers for p in layer.parameters()] + list(
            head.visual_projection.parameters()
        )
        for p in self.params:
            p.requires_grad_(True)
        cached, config, proj = tokens.detach(), head.config, head.visual_projection
        if not layers:  # projection only: every block ran once above; keep the patch tokens
            hidden = cached[0, 1:]
            self._forward = lambda idx: F.normalize(proj(hidden if idx is None else hidden[idx]), dim=-1)
        else:
            self._forward = lambda idx: _run_head(config, layers, proj, cached, idx)[0]
        self.model = head

    def _build_mlp(self, head: ClipVisionHead, tokens: torch.Tensor, layers: list[ClipEncoderLayer]) -> None:
        """Scope `mlp`: cache the last block's pre-MLP residual stream, adapt LN2 + MLP + projection.

        Also cached, at the base weights: LN2's normalised rows and the MLP's activations, so a
        bf16 map regeneration computes only the adapted weights' change in bf16 (`_map_bf16`)."""
        for p in head.parameters():
            p.requires_grad_(False)
        last = layers[-1]
        ln2, mlp, proj = last.layer_norm2, last.mlp, head.visual_projection
        with torch.inference_mode():
            x = tokens
            for layer in layers[:-1]:
                x = layer(x)
            h = x + last.self_attn(last.layer_norm1(x))  # frozen attention, every token as keys/values
            rows = h[0, 1:]  # (576, hidden) patches, CLS dropped
            normed = F.layer_norm(rows, ln2.normalized_shape, None, None, ln2.eps)
            a0 = ln2(rows)
            z0 = mlp.fc1(a0)
            u0 = mlp.act(z0)
            y0 = mlp.fc2(u0)
        # clone() outside inference mode: normal tensors, usable by autograd in the loss pass
        pre_mlp = rows.clone()
        self._cache = {
            "normed": normed.clone(),
            "a0": a0.clone(),
            "z0": z0.clone(),
            "u0": u0.clone(),
            "y0": y0.clone(),
        }
        if self.precision == "bf16":  # the base weights of the two big matmuls, for _map_bf16
            self._cache.update(
                w1_bf16=mlp.fc1.weight.detach().to(torch.bfloat16),
                w2_bf16=mlp.fc2.weight.detach().to(torch.bfloat16),
            )
        self._mlp_modules = (ln2, mlp, proj)
        self.params = [*ln2.parameters(), *mlp.parameters(), *proj.parameters()]
        for p in self.params:
            p.requires_grad_(True)

        def forward(idx: torch.Tensor | None) -> torch.Tensor:
            rows = pre_mlp if idx is None else pre_mlp[idx]
            return F.normalize(proj(rows + mlp(ln2(rows))), dim=-1)

        self.pre_mlp = pre_mlp
        self._forward = forward
        self.model = head

    def _map_bf16(self) -> torch.Tensor:
        """New-map embeddings of every patch, scope mlp, with bf16 matmuls on small terms only.

        With base weights W0 and activations a0 = LN2_0(r), z0 = a0 W1_0^T + b1_0 (cached in fp32),
        the adapted pre-activation is exactly z = z0 + (a - a0) W1_0^T + a dW1^T + (b1 - b1_0),
        dW1 = W1 - W1_0 (the Adam step), and fc2 likewise around u0 = act(z0). Only the two
        products - small beside z0 - are rounded to bf16 (W1_0 in bf16 is cached once, dW1 kept
        from the step), so the adaptation (weights moved by ~lr) survives, which a bf16 copy of
        the adapted weights (8 significant bits, ~4e-3 relative) would round away. Projection fp32."""
        ln2, mlp, proj = self._mlp_modules
        c = self._cache
        if self._deltas is None:  # no step kept (e.g. the base map): the change from the base weights
            pairs = zip(self.params[2:5:2], self._base[2:5:2], strict=True)  # fc1.weight, fc2.weight
            self._deltas = tuple((p - b).to(torch.bfloat16) for p, b in pairs)
        d1, d2 = self._deltas
        bf16 = torch.bfloat16

        def small(act: torch.Tensor, act0: torch.Tensor, w0: torch.Tensor, dw: torch.Tensor) -> torch.Tensor:
            return ((act - act0).to(bf16) @ w0.T + act.to(bf16) @ dw.T).float()

        a = c["normed"] * ln2.weight + ln2.bias
        z = c["z0"] + small(a, c["a0"], c["w1_bf16"], d1) + (mlp.fc1.bias - self._base[3])
        u = mlp.act(z)
        y = c["y0"] + small(u, c["u0"], c["w2_bf16"], d2) + (mlp.fc2.bias - self._base[5])
        return F.normalize(proj(self.pre_mlp + y), dim=-1)

    def map_scores(self) -> torch.Tensor:
        """Scores of every patch for the new map, at the engine's precision (no autograd)."""
        with torch.inference_mode():
            if self.precision == "bf16":
                return torch.sigmoid(self.logit_scale * (self._map_bf16() @ self.query))
            return self.scores()

    def warm_up(self, cell: tuple[int, int]) -> None:
        """One real update on a single detection at `cell`, then back to the base weights, before
        the first update: the first one imports (torch._dynamo, sympy: 800+ modules on the first
        backward) and starts allocators and thread pools, holding the GIL, and its new objects make
        the next full garbage collections long. Run before take-off, none of that lands in flight."""
        if self.last_scores is not None:
            raise RuntimeError("TTAEngine.warm_up runs before the first update")
        try:
            self.update([(cell, 1)], 0)
        finally:
            self.restore_base()

    def last_step(self) -> list[torch.Tensor]:
        """The last update's change of the adapted weights (weights - base), detached."""
        return [p.detach() - b for p, b in zip(self.params, self._base, strict=True)]

    def scaled_map(self, steps: Sequence[torch.Tensor], scale: float) -> ScoreMap:
        """The map with the weights at base + scale * steps (`last_step()`: the same direction, only
        its length changes; the onboard mode's line search): one map regeneration. The weights stay
        there until the next update, which restarts from the base."""
        with torch.no_grad():
            for p, b, d in zip(self.params, self._base, steps, strict=True):
                p.copy_(b + scale * d)
        self._deltas = None  # the bf16 map is recomputed from the weights' change
        probs = self.map_scores().double().numpy()
        return ScoreMap.from_probabilities(to_grid(probs, self.grid))

    def restore_base(self) -> None:
        """Back to the state before any update: base weights, no last map or loss."""
        self._reset()
        self.last_scores, self.last_loss = None, None

    def _reset(self) -> None:
        self._deltas = None
        with torch.no_grad():
            for p, base in zip(self.params, self._base, strict=True):
                p.copy_(base)

    def scores(self, query_index: torch.Tensor | None = None) -> torch.Tensor:
        emb = self._forward(query_index)
        return torch.sigmoid(self.logit_scale * (emb @ self.query))

    # -------------------------------------------------------------------------------------------
    def update(self, samples: Sequence[Sample], step: int) -> np.ndarray:
        """One reset + Adam step on the SPPP loss over `samples`; returns the new planner map."""
        idx, counts = sample_indices(samples, self.grid)
        if idx.size == 0:
            raise ValueError("TTA update needs at least one sample")
        a_neg = negative_weights(idx, self.regions.labels)
        self._reset()
        lr = learning_rate(step, self.lr_scale)
        unique, inverse = np.unique(idx, return_inverse=True)
        p = self.scores(torch.from_numpy(unique))[torch.from_numpy(inverse)]
        loss = sppp_loss(p, torch.from_numpy(counts).float(), torch.from_numpy(a_neg).float(), xp=torch)
        if self.scope == "mlp":
            for param in self.params:
                param.grad = None
            loss.backward()  # type: ignore[no-untyped-call]  # torch: Tensor.backward is unannotated
            steps = (gradient_step if self.direction == "gradient" else first_adam_step)(self.params, lr)
            if self.precision == "bf16":  # the two big weights' change, for the bf16 map
                self._deltas = tuple(st.to(torch.bfloat16) for st in steps[2:5:2] if st is not None)
                if len(self._deltas) != 2:
                    self._deltas = None
        else:
            # fused=True: the same Adam maths in one kernel per tensor (~4x faster step on CPU, ViT-L head).
            optimiser = torch.optim.Adam(self.params, lr=lr, fused=True)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()  # type: ignore[no-untyped-call]  # torch: Tensor.backward is unannotated
            optimiser.step()
        probs = self.map_scores().double().numpy()  # regeneration: inference mode, no autograd
        self.last_loss = float(loss.detach())
        self.last_scores = ScoreMap.from_probabilities(to_grid(probs, self.grid))
        return self.last_scores.planner


def first_adam_step(
    params: Sequence[torch.Tensor], lr: float, eps: float = 1e-8
) -> list[torch.Tensor | None]:
    """torch.optim.Adam's first step from a fresh state (default betas), in closed form, in place.

    At step 1, m = (1 - b1) g and v = (1 - b2) g^2, and the bias corrections divide them back out:
    p <- p - lr * g / (|g| + eps). No optimiser state is allocated (for ViT-L's LN2 + MLP +
    projection, 9 M parameters, two zero-filled 36 MB moment buffers per update are saved).
    Equal to torch's step to rounding (tests/vision/test_tta_mlp.py). Clears the gradients and
    returns each parameter's step (None where it had no gradient)."""

    def sign_step(g: torch.Tensor) -> torch.Tensor:
        step = g.abs().add_(eps)
        return torch.div(g, step, out=step).mul_(-lr)

    return _step_each(params, sign_step)


def gradient_step(params: Sequence[torch.Tensor], lr: float, eps: float = 1e-8) -> list[torch.Tensor | None]:
    """The gradient's own direction at the sign step's length, tensor by tensor, in place:
    p <- p - lr * sqrt(n) * g / |g| for a tensor of n weights (first_adam_step moves each weight
    by lr, an L2 length of lr * sqrt(n)). The weights that explain the detections move most,
    instead of every weight alike. Clears the gradients and returns each parameter's step."""
    return _step_each(params, lambda g: g * (-lr * g.numel() ** 0.5 / (float(g.norm()) + eps)))


def _step_each(
    params: Sequence[torch.Tensor], step_of: Callable[[torch.Tensor], torch.Tensor]
) -> list[torch.Tensor | None]:
    """Add step_of(gradient) to each parameter that has a gradient, in place, clear the gradients;
    the steps (None where a parameter had no gradient)."""
    steps: list[torch.Tensor | None] = []
    with torch.no_grad():
        for p in params:
            g = p.grad
            if g is None:
                steps.append(None)
                continue
            step = step_of(g)
            p.add_(step)
            p.grad = None
            steps.append(step)
    return steps


def check_direction(direction: str, scope: str, who: str = "TTA") -> None:
    """One clear error for a step direction that is unknown or needs scope mlp (TTAEngine, OnboardTTA)."""
    if direction not in DIRECTIONS:
        raise UserError(f"unknown {who} step direction {direction!r}; choose one of {', '.join(DIRECTIONS)}")
    if direction != "sign" and scope != "mlp":
        raise UserError(
            f"{who} step direction {direction!r} needs scope mlp, not {scope!r} "
            "(a direction other than sign is only for scope mlp)"
        )
