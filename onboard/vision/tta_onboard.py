"""The robust onboard TTA mode (the default) and make_engine, which builds either mode.

    engine = make_engine(encoder, query, mode="onboard")   # or mode="reference" (onboard/vision/tta.py)
    planner_map = engine.update(samples, step)             # None: rejected, keep the current map

`onboard` (OnboardTTA): the scale-free SPPP likelihood (onboard/core/sppp.py) fitted by damped
Newton in a low-rank correction of the encoder's read-out, a Gaussian trust region around the
query, the detector's false-positive floor, and acceptance only when the fit explains held-out
visited samples better than the current map. The bench (onboard/bench/synth_suite.py) and the
flight (onboard/runtime/assemble.py build_tta) both build their engines with make_engine.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from onboard.core.regions import Regions
from onboard.core.scoremap import ScoreMap, to_grid
from onboard.core.sppp import (
    DEFAULT_TTA_MODE,
    LOG_EPS,
    TTA_MODES,
    fit_readout,
    heldout_mask,
    principal_basis,
    profile_log_likelihood,
    sample_indices,
    visit_table,
)
from onboard.errors import UserError
from onboard.vision.tta import TTAEngine
from onboard.vision.vit import ClipVisionTransformer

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
