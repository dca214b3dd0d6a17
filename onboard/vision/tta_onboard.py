"""The robust onboard TTA mode (the default) and make_engine, which builds either mode.

    engine = make_engine(encoder, query, mode="onboard")   # or mode="reference" (onboard/vision/tta.py)
    planner_map = engine.update(samples, step)             # None: rejected, keep the current map

`onboard` (OnboardTTA): the scale-free SPPP likelihood (onboard/core/sppp.py) fitted by damped
Newton in one logit offset per habitat cluster of the tile (k-means of the patch embeddings), a
Gaussian trust region around the query, the detector's false-positive floor, and acceptance only
when the fit explains the observations better than the query's map by a margin. The bench (onboard/bench/synth_suite.py) and the
flight (onboard/runtime/assemble.py build_tta) both build their engines with make_engine.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from onboard.core.regions import kmeans
from onboard.core.scoremap import ScoreMap, to_grid
from onboard.core.sppp import (
    DEFAULT_TTA_MODE,
    LOG_EPS,
    TTA_MODES,
    Sample,
    fit_readout,
    sample_indices,
    visit_table,
)
from onboard.errors import UserError
from onboard.vision.encoder_protocol import PatchEncoder
from onboard.vision.tta import TTAEngine

# -- onboard mode --------------------------------------------------------------------------------
# Constants chosen on the tuning seeds 101-102 (docs/tta.md "Protocol"); never on the test seeds.
HABITAT_REGIONS = 8  # k-means clusters of the tile's patch embeddings, each with its own logit offset
PRIOR_PRECISION = 0.3  # Gaussian prior on the offsets: sd 1.8 logits (the trust region around the query)
MIN_GAIN_NATS = 1.0  # accept an update only if it explains the samples this much better than the query
NEWTON_ITERATIONS = 20


@dataclass
class UpdateRecord:
    step: int
    accepted: bool
    reason: str  # accepted | no_detections | not_better
    gain: float | None = None  # penalised log-likelihood gain of the fit over the query (nats)


class OnboardTTA:
    """The robust onboard mode (module docstring; docs/tta.md "The onboard mode").

    The tile's patch embeddings are clustered once (k-means, k = `regions`: its land covers as
    the encoder sees them). Patch scores become p_j = sigmoid(z0_j + beta_r(j)): the query's
    logits plus one offset per cluster, so a detection in a habitat the query missed raises that
    habitat everywhere on the tile, and empty visits lower theirs. beta is the MAP estimate under
    the scale-free SPPP likelihood of all samples and a Gaussian prior of precision `precision`,
    found by damped Newton (the step size from the curvature; no learning rate). Every update
    restarts from beta = 0 (the query), as the reference restarts from the base weights.
    Acceptance: the fit must raise the penalised log-likelihood by at least `min_gain` nats over
    the query's map, else the update is rejected (None) and the current map stays. Cost: one
    k-means per tile (construction), then milliseconds per update.
    """

    mode = "onboard"

    def __init__(
        self,
        encoder: PatchEncoder,
        query: np.ndarray,
        regions: int = HABITAT_REGIONS,
        precision: float = PRIOR_PRECISION,
        min_gain: float = MIN_GAIN_NATS,
        fp_per_step: float = 0.0,
        floor: float = LOG_EPS,
        seed: int = 0,
    ) -> None:
        q = np.asarray(query, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(q)) or np.linalg.norm(q) == 0:
            raise UserError("TTA query embedding must be finite and non-zero")
        if regions < 1 or not precision > 0 or min_gain < 0 or fp_per_step < 0:
            raise UserError("onboard TTA needs regions >= 1, precision > 0, min_gain >= 0, fp_per_step >= 0")
        x = np.asarray(encoder.patch_embeddings(), dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != q.size or not np.all(np.isfinite(x)):
            raise UserError(f"TTA needs finite patch embeddings of width {q.size}, got shape {x.shape}")
        x = x / np.linalg.norm(x, axis=1, keepdims=True)
        self.grid = int(encoder.grid)
        self.z0 = float(encoder.logit_scale) * (x @ (q / np.linalg.norm(q)))
        k = min(int(regions), len(x))
        labels, _ = kmeans(x, k, seed=seed)
        self.labels = labels
        self.basis = np.eye(k)[labels]  # (patches, k) one-hot cluster membership
        self.precision, self.min_gain = float(precision), float(min_gain)
        self.fp_per_step, self.floor = float(fp_per_step), float(floor)
        self.beta = np.zeros(k)  # the current map's offsets (0: the query's map)
        self.history: list[UpdateRecord] = []
        self.last_scores: ScoreMap | None = None

    def scores(self, beta: np.ndarray) -> np.ndarray:
        return np.asarray(0.5 * (1.0 + np.tanh(0.5 * (self.z0 + self.basis @ beta))), dtype=np.float64)

    def _phi(self, idx: np.ndarray, counts: np.ndarray) -> float:
        """False-positive floor in score units: fp_per_step / kappa, kappa = C / sum p0 (the
        detections per unit prior score); LOG_EPS (the reference's) for a perfect sensor."""
        if self.fp_per_step <= 0:
            return self.floor
        kappa = float(counts.sum()) / float(self.scores(np.zeros_like(self.beta))[idx].sum())
        return max(self.floor, self.fp_per_step / kappa)

    def update(self, samples: Sequence[Sample], step: int) -> np.ndarray | None:
        """A new planner map if the fit explains the samples better by min_gain nats, else None."""
        idx, counts = sample_indices(samples, self.grid)
        if idx.size == 0:
            raise ValueError("TTA update needs at least one sample")
        if not np.all(np.isfinite(counts)) or np.any(counts < 0):
            raise ValueError("TTA sample counts must be finite and >= 0")
        if not counts.sum() > 0:
            self._reject(step, "no_detections")
            return None
        patches, visits, summed = visit_table(idx, counts)
        beta, gain = fit_readout(self.z0[patches], self.basis[patches], visits, summed, self._phi(idx, counts),
                                 self.precision, NEWTON_ITERATIONS)  # fmt: skip
        if not gain >= self.min_gain:
            self._reject(step, "not_better", gain)
            return None
        self.beta = beta
        self.history.append(UpdateRecord(step, True, "accepted", gain))
        self.last_scores = ScoreMap.from_probabilities(to_grid(self.scores(beta), self.grid))
        return self.last_scores.planner

    def _reject(self, step: int, reason: str, gain: float | None = None) -> None:
        self.history.append(UpdateRecord(step, False, reason, gain))


def make_engine(
    encoder: PatchEncoder,
    query: np.ndarray,
    mode: str = DEFAULT_TTA_MODE,
    fp_per_step: float = 0.0,
    **reference: Any,
) -> TTAEngine | OnboardTTA:
    """The TTA engine of a mode; the bench and the flight both build theirs here.

    onboard: OnboardTTA with the detector's false-positive rate (the `reference` keywords do not
    apply to it and are ignored). reference: TTAEngine(encoder, query,
    **reference) - scope (default `full` when full_model is given, else `head`), lr_scale (default:
    the bundle's stated scale for the scope; 1, the paper's schedule exactly, for a bundle that
    states none, such as an exported Search-TTA encoder), last_k, full_model, pixels, regions,
    seed, precision."""
    if mode not in TTA_MODES:
        raise UserError(f"unknown TTA mode {mode!r}; choose one of {', '.join(TTA_MODES)}")
    if mode == "onboard":
        return OnboardTTA(encoder, query, fp_per_step=fp_per_step)
    reference.setdefault("scope", "full" if reference.get("full_model") is not None else "head")
    return TTAEngine(encoder, query, **reference)
