"""Test-time adaptation engines: samples -> a new planner map, or None (keep the current map).

    engine = make_engine(encoder, query, mode="onboard")   # or mode="reference"
    planner_map = engine.update(samples, step)             # samples: [((row, col), c_i), ...]

Two modes (docs/tta.md), used alike by the bench (onboard/bench/synth_suite.py) and the flight
(onboard/runtime/assemble.py build_tta):
- `reference` (TTAEngine): the published procedure, exactly - one Adam step on the SPPP loss
  from the base weights, lr 1e-6 -> 1e-5 over 576 steps; the bench adapts the whole encoder
  (scope `full`), the flight the profile's scope.
- `onboard` (OnboardTTA, the default): the scale-free SPPP likelihood fitted by damped Newton in
  a low-rank correction of the encoder's read-out, a Gaussian trust region around the query,
  the detector's false-positive floor, and acceptance only when the fit explains held-out
  visited samples better than the current map; else None and the current map stays.

Reference-mode details:

Scopes (what is adapted; everything else is frozen and its activations cached once per tile):
- `head`   the bundle's head: transformer blocks [split, L) + projection, on the cached trunk
           tokens (the trunk never re-runs).
- `last-k` only the last k blocks of the head + projection; the earlier head blocks run once.
- `full`   the whole encoder in torch (the reference procedure, for comparison): needs the full
           weights and the preprocessed tile.
Each update resets to the base weights with a fresh Adam optimiser (reference section 4). The
loss needs only the visited patches, so the last block computes only those query tokens; the
map regeneration afterwards runs every token without gradients.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from onboard.core.regions import Regions, select_regions
from onboard.core.scoremap import ScoreMap, to_grid
from onboard.core.sppp import (
    DEFAULT_TTA_MODE,
    LOG_EPS,
    TTA_MODES,
    fit_readout,
    heldout_mask,
    learning_rate,
    negative_weights,
    principal_basis,
    profile_log_likelihood,
    sample_indices,
    sppp_loss,
    visit_table,
)
from onboard.errors import UserError
from onboard.vision.vit import ClipVisionTransformer, _run_head

SCOPES = ("head", "last-k", "full")
# Multipliers of the reference schedule (1e-6 -> 1e-5) belong to the model: the reference value
# (1.0) was tuned for ViT-L/14 full fine-tuning and is the default for any bundle that does not
# say otherwise. A bundle states its own per scope in manifest `extra.tta_lr_scale`; the compact
# SynthAVS model ships COMPACT_LR_SCALE, chosen by `searchtta bench --suite synth` sweeps
# (docs/tta.md): one Adam step moves every weight by about lr, so a small model adapted in one
# block needs a larger step to change its map measurably.
REFERENCE_LR_SCALE = 1.0
COMPACT_LR_SCALE = {"head": 700.0, "last-k": 700.0, "full": 100.0}
LR_SCALE_KEY = "tta_lr_scale"


def bundle_lr_scale(encoder, scope: str) -> float:
    """The lr scale the encoder's bundle states for `scope` (manifest extra), else the reference."""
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
        encoder,
        query: np.ndarray,
        scope: str = "head",
        lr_scale: float | None = None,
        last_k: int = 1,
        full_model: ClipVisionTransformer | None = None,
        pixels: np.ndarray | None = None,
        regions: Regions | None = None,
        seed: int = 0,
    ) -> None:
        if scope not in SCOPES:
            raise UserError(f"unknown TTA scope {scope!r}; choose one of {', '.join(SCOPES)}")
        self.scope = scope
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
        self.last_scores: ScoreMap | None = None
        self._build(encoder, scope, last_k, full_model, pixels)
        self._base = [p.detach().clone() for p in self.params]

    # -------------------------------------------------------------------------------------------
    def _build(self, encoder, scope, last_k, full_model, pixels) -> None:
        if scope == "full":
            if full_model is None or pixels is None:
                raise UserError("TTA scope 'full' needs the full torch weights and the tile (bench only)")
            self.model = full_model.float().train(False)
            px = torch.from_numpy(np.ascontiguousarray(pixels, dtype=np.float32))
            self.params = [p for p in self.model.parameters()]
            self._forward = lambda idx: self.model.forward_head(self.model.forward_trunk(px), idx)[0]
            return
        head = encoder.build_torch_head().train(False)
        tokens = encoder.trunk_tokens()
        layers = list(head.vision_model.encoder.layers.values())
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

    def _reset(self) -> None:
        with torch.no_grad():
            for p, base in zip(self.params, self._base, strict=True):
                p.copy_(base)

    def scores(self, query_index: torch.Tensor | None = None) -> torch.Tensor:
        emb = self._forward(query_index)
        return torch.sigmoid(self.logit_scale * (emb @ self.query))

    # -------------------------------------------------------------------------------------------
    def update(self, samples: Sequence, step: int) -> np.ndarray:
        """One reset + Adam step on the SPPP loss over `samples`; returns the new planner map."""
        idx, counts = sample_indices(samples, self.grid)
        if idx.size == 0:
            raise ValueError("TTA update needs at least one sample")
        a_neg = negative_weights(idx, self.regions.labels)
        self._reset()
        # fused=True: the same Adam maths in one kernel per tensor (~4x faster step on CPU, ViT-L head).
        optimiser = torch.optim.Adam(self.params, lr=learning_rate(step, self.lr_scale), fused=True)
        unique, inverse = np.unique(idx, return_inverse=True)
        p = self.scores(torch.from_numpy(unique))[torch.from_numpy(inverse)]
        loss = sppp_loss(p, torch.from_numpy(counts).float(), torch.from_numpy(a_neg).float(), xp=torch)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        with torch.inference_mode():  # regeneration: no autograd bookkeeping at all
            probs = self.scores().double().numpy()
        self.last_loss = float(loss.detach())
        self.last_scores = ScoreMap.from_probabilities(to_grid(probs, self.grid))
        return self.last_scores.planner


# -- onboard mode --------------------------------------------------------------------------------
# Constants chosen on the tuning seeds (docs/tta.md "Protocol"); never on the test seeds.
READOUT_RANK = 8  # principal directions of the tile's patch embeddings the read-out may move in
PRIOR_PRECISION = 10.0  # Gaussian trust region around the query read-out (larger: smaller moves)
HOLDOUT_EVERY = 3  # every 3rd distinct visited cell is held out for the acceptance test
NEWTON_ITERATIONS = 20


@dataclass
class UpdateRecord:
    step: int
    accepted: bool
    reason: str  # accepted | no_detections | heldout_not_better
    gain: float | None = None  # penalised log-likelihood gain of the fit on all samples
    heldout_gain: float | None = None  # held-out log-likelihood of the fit minus the current map's


class OnboardTTA:
    """The robust onboard mode (module docstring; docs/tta.md "The onboard mode").

    The patch embeddings x_j and the query q stay fixed; the read-out becomes
    w = q + U beta with U the tile's top principal directions, so patch scores are
    p_j = sigmoid(s x_j . w). beta is the MAP estimate under the scale-free SPPP likelihood
    of the samples and a Gaussian prior of precision `precision` (the trust region), found by
    damped Newton. Every update restarts from beta = 0 (the query), as the reference restarts
    from the base weights. Acceptance: the same fit on the samples without the held-out cells
    must give the held-out cells a higher scale-free likelihood than the current map does.
    """

    mode = "onboard"

    def __init__(
        self,
        encoder,
        query: np.ndarray,
        rank: int = READOUT_RANK,
        precision: float = PRIOR_PRECISION,
        holdout_every: int = HOLDOUT_EVERY,
        fp_per_step: float = 0.0,
        floor: float = LOG_EPS,
    ) -> None:
        q = np.asarray(query, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(q)) or np.linalg.norm(q) == 0:
            raise UserError("TTA query embedding must be finite and non-zero")
        if rank < 1 or not precision > 0 or holdout_every < 0 or fp_per_step < 0:
            raise UserError(
                "onboard TTA needs rank >= 1, precision > 0, holdout_every >= 0, fp_per_step >= 0"
            )
        x = np.asarray(encoder.patch_embeddings(), dtype=np.float64)
        x = x / np.linalg.norm(x, axis=1, keepdims=True)
        scale = float(encoder.logit_scale)
        self.grid = int(encoder.grid)
        self.z0 = scale * (x @ (q / np.linalg.norm(q)))
        self.basis = scale * (x @ principal_basis(x, rank))
        self.precision, self.holdout_every = float(precision), int(holdout_every)
        self.fp_per_step, self.floor = float(fp_per_step), float(floor)
        self.beta = np.zeros(self.basis.shape[1])  # the current map's correction (0: the prior)
        self.history: list[UpdateRecord] = []
        self.last_scores: ScoreMap | None = None

    def scores(self, beta: np.ndarray) -> np.ndarray:
        return 0.5 * (1.0 + np.tanh(0.5 * (self.z0 + self.basis @ beta)))

    def _phi(self, idx: np.ndarray, counts: np.ndarray) -> float:
        """False-positive floor in score units: fp_per_step / kappa, kappa = C / sum p0 (the
        detections per unit prior score); LOG_EPS (the reference's) for a perfect sensor."""
        if self.fp_per_step <= 0:
            return self.floor
        kappa = float(counts.sum()) / float(self.scores(np.zeros_like(self.beta))[idx].sum())
        return max(self.floor, self.fp_per_step / kappa)

    def _fit(self, idx: np.ndarray, counts: np.ndarray, phi: float) -> tuple[np.ndarray, float]:
        patches, visits, summed = visit_table(idx, counts)
        return fit_readout(self.z0[patches], self.basis[patches], visits, summed, phi, self.precision,
                           NEWTON_ITERATIONS)  # fmt: skip

    def _loglik(self, beta: np.ndarray, idx: np.ndarray, counts: np.ndarray, phi: float) -> float:
        patches, visits, summed = visit_table(idx, counts)
        return profile_log_likelihood(self.scores(beta)[patches], visits, summed, phi)

    def update(self, samples: Sequence, step: int) -> np.ndarray | None:
        """A new planner map if the fit explains the held-out samples better, else None."""
        idx, counts = sample_indices(samples, self.grid)
        if idx.size == 0:
            raise ValueError("TTA update needs at least one sample")
        if not counts.sum() > 0:
            return self._reject(step, "no_detections")
        phi = self._phi(idx, counts)
        held_gain = None
        if self.holdout_every:
            held = heldout_mask(idx, self.holdout_every)
            if not counts[held].sum() > 0 or not counts[~held].sum() > 0:
                return self._reject(step, "no_heldout_detections")
            trial, _ = self._fit(idx[~held], counts[~held], phi)
            held_gain = self._loglik(trial, idx[held], counts[held], phi) - self._loglik(
                self.beta, idx[held], counts[held], phi
            )
            if not held_gain > 0:
                return self._reject(step, "heldout_not_better", held_gain)
        beta, gain = self._fit(idx, counts, phi)
        self.beta = beta
        self.history.append(UpdateRecord(step, True, "accepted", gain, held_gain))
        self.last_scores = ScoreMap.from_probabilities(to_grid(self.scores(beta), self.grid))
        return self.last_scores.planner

    def _reject(self, step: int, reason: str, held_gain: float | None = None) -> None:
        self.history.append(UpdateRecord(step, False, reason, None, held_gain))
        return None


def make_engine(
    encoder,
    query: np.ndarray,
    mode: str = DEFAULT_TTA_MODE,
    scope: str | None = None,
    lr_scale: float | None = None,
    last_k: int = 1,
    full_model: ClipVisionTransformer | None = None,
    pixels: np.ndarray | None = None,
    regions: Regions | None = None,
    seed: int = 0,
    fp_per_step: float = 0.0,
):
    """The TTA engine of a mode; the bench and the flight both build theirs here.

    reference: TTAEngine on `scope` (default `full` when the full weights and tile are given,
    else `head`) at `lr_scale` (default: the bundle's stated scale for the scope, 1 - the paper's
    schedule exactly - for a bundle that states none, such as an exported Search-TTA encoder).
    onboard: OnboardTTA with the detector's false-positive rate (scope / lr do not apply)."""
    if mode not in TTA_MODES:
        raise UserError(f"unknown TTA mode {mode!r}; choose one of {', '.join(TTA_MODES)}")
    if mode == "onboard":
        return OnboardTTA(encoder, query, fp_per_step=fp_per_step)
    scope = scope or ("full" if full_model is not None else "head")
    return TTAEngine(encoder, query, scope=scope, lr_scale=lr_scale, last_k=last_k, full_model=full_model,
                     pixels=pixels, regions=regions, seed=seed)  # fmt: skip
