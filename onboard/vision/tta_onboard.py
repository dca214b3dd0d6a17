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
    profile_log_likelihood,
    sample_indices,
    visit_table,
)
from onboard.errors import UserError
from onboard.vision.encoder_protocol import PatchEncoder, TorchHeadEncoder
from onboard.vision.tta import TTAEngine

# Constants chosen on the tuning seeds 101-102 (docs/tta.md "Protocol"); never on the test seeds.
HABITAT_REGIONS = 8  # k-means clusters of the tile's patch embeddings, each with its own logit offset
PRIOR_PRECISION = 0.3  # Gaussian prior on the offsets: sd 1.8 logits (the trust region around the query)
MIN_GAIN_NATS = 1.0  # accept an update only if it explains the samples this much better than the query
NEWTON_ITERATIONS = 20


def false_positive_floor(
    p0: np.ndarray, idx: np.ndarray, counts: np.ndarray, fp_per_step: float, floor: float = LOG_EPS
) -> float:
    """The detector's false-positive rate in score units: fp_per_step / kappa, kappa = C / sum p0
    over the samples (detections per unit prior score); `floor` (the reference's 1e-6) for a
    perfect sensor. A report where the map says nothing lives is then explained as a likely
    false positive instead of a new habitat."""
    if fp_per_step <= 0:
        return floor
    kappa = float(counts.sum()) / max(float(p0[idx].sum()), LOG_EPS)
    return max(floor, fp_per_step / kappa)


def likelihood_gain(p: np.ndarray, p0: np.ndarray, idx: np.ndarray, counts: np.ndarray, phi: float) -> float:
    """Scale-free SPPP log-likelihood of the samples under patch scores p minus under p0 (nats)."""
    patches, visits, summed = visit_table(idx, counts)
    return profile_log_likelihood(p[patches], visits, summed, phi) - profile_log_likelihood(
        p0[patches], visits, summed, phi
    )


@dataclass
class UpdateRecord:
    step: int
    accepted: bool
    reason: str  # accepted | no_detections | not_better
    gain: float | None = None  # penalised log-likelihood gain of the fit over the query (nats)


class HabitatTTA:
    """The `habitat` mode (docs/tta.md "The habitat mode").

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

    mode = "habitat"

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
        self.basis = np.eye(k)[labels]  # (patches, k) one-hot cluster membership
        self.precision, self.min_gain = float(precision), float(min_gain)
        self.fp_per_step, self.floor = float(fp_per_step), float(floor)
        self.beta = np.zeros(k)  # the current map's offsets (0: the query's map)
        self.p0 = self.scores(self.beta)  # the query's own patch scores
        self.history: list[UpdateRecord] = []
        self.last_scores: ScoreMap | None = None

    def scores(self, beta: np.ndarray) -> np.ndarray:
        return np.asarray(0.5 * (1.0 + np.tanh(0.5 * (self.z0 + self.basis @ beta))), dtype=np.float64)

    def _phi(self, idx: np.ndarray, counts: np.ndarray) -> float:
        return false_positive_floor(self.p0, idx, counts, self.fp_per_step, self.floor)

    def update(self, samples: Sequence[Sample], step: int) -> np.ndarray | None:
        """A new planner map if the fit explains the samples better by min_gain nats, else None."""
        idx, counts = sample_indices(samples, self.grid)
        if idx.size == 0:
            raise ValueError("TTA update needs at least one sample")
        if not counts.sum() > 0:
            self._reject(step, "no_detections")
            return None
        patches, visits, summed = visit_table(idx, counts)
        beta, gain = fit_readout(
            self.z0[patches],
            self.basis[patches],
            visits,
            summed,
            self._phi(idx, counts),
            self.precision,
            NEWTON_ITERATIONS,
        )
        if not gain >= self.min_gain:
            self._reject(step, "not_better", gain)
            return None
        self.beta = beta
        self.history.append(UpdateRecord(step, True, "accepted", gain))
        self.last_scores = ScoreMap.from_probabilities(to_grid(self.scores(beta), self.grid))
        return self.last_scores.planner

    def _reject(self, step: int, reason: str, gain: float | None = None) -> None:
        self.history.append(UpdateRecord(step, False, reason, gain))


class OnboardTTA:
    """The onboard mode, the default (docs/tta.md "The onboard mode"): the reference procedure's
    step, kept only when it explains the observations.

    Each update runs the reference engine (TTAEngine: one SPPP-loss Adam step from the base
    weights on `scope`, the paper's lr schedule times the bundle's scale), then compares the
    scale-free SPPP log-likelihood of every sample so far under the new map's patch scores with
    the query's own map. The new map is kept only if it gains at least `min_gain` nats;
    otherwise the update is rejected (None: the scheduler keeps the current map), so an update
    that does not explain the detections better - in domain, where the query is already right,
    or on a lone false positive below the detector's floor - never replaces a good map.
    """

    mode = "onboard"

    def __init__(
        self,
        engine: TTAEngine,
        base_probabilities: np.ndarray,
        min_gain: float = MIN_GAIN_NATS,
        fp_per_step: float = 0.0,
        floor: float = LOG_EPS,
    ) -> None:
        if min_gain < 0 or fp_per_step < 0:
            raise UserError("onboard TTA needs min_gain >= 0 and fp_per_step >= 0")
        self.engine, self.grid = engine, int(engine.grid)
        self.p0 = np.asarray(base_probabilities, dtype=np.float64).reshape(-1)
        if self.p0.size != self.grid * self.grid or not np.all(np.isfinite(self.p0)):
            raise UserError(f"onboard TTA needs {self.grid}x{self.grid} finite base probabilities")
        self.min_gain, self.fp_per_step, self.floor = float(min_gain), float(fp_per_step), float(floor)
        self.history: list[UpdateRecord] = []
        self.last_scores: ScoreMap | None = None

    def update(self, samples: Sequence[Sample], step: int) -> np.ndarray | None:
        idx, counts = sample_indices(samples, self.grid)
        if idx.size == 0:
            raise ValueError("TTA update needs at least one sample")
        if not counts.sum() > 0:  # no detections: nothing to explain, and the step would only lower
            self.history.append(UpdateRecord(step, False, "no_detections"))
            return None
        new_map = self.engine.update(samples, step)
        scores = self.engine.last_scores
        assert scores is not None  # set by every TTAEngine.update
        phi = false_positive_floor(self.p0, idx, counts, self.fp_per_step, self.floor)
        gain = likelihood_gain(scores.probabilities.reshape(-1), self.p0, idx, counts, phi)
        if not gain >= self.min_gain:
            self.history.append(UpdateRecord(step, False, "not_better", gain))
            return None
        self.history.append(UpdateRecord(step, True, "accepted", gain))
        self.last_scores = scores
        return new_map


def make_engine(
    encoder: TorchHeadEncoder,
    query: np.ndarray,
    mode: str = DEFAULT_TTA_MODE,
    fp_per_step: float = 0.0,
    **reference: Any,
) -> TTAEngine | OnboardTTA | HabitatTTA:
    """The TTA engine of a mode; the bench and the flight both build theirs here.

    encoder: the reference engine adapts its torch head; habitat reads only its `PatchEncoder` part.

    reference: TTAEngine(encoder, query, **reference) - scope (default `full` when full_model is
    given, else `head`), lr_scale (default: the bundle's stated scale for the scope; 1, the
    paper's schedule exactly, for a bundle that states none, such as an exported Search-TTA
    encoder), last_k, full_model, pixels, regions, seed, precision.
    onboard: the same reference engine inside OnboardTTA's acceptance test (default scope `mlp`).
    habitat: HabitatTTA with the detector's false-positive rate (the reference keywords do not
    apply to it and are ignored)."""
    if mode not in TTA_MODES:
        raise UserError(f"unknown TTA mode {mode!r}; choose one of {', '.join(TTA_MODES)}")
    if mode == "habitat":
        return HabitatTTA(encoder, query, fp_per_step=fp_per_step)
    default_scope = "mlp" if mode == "onboard" else "head"
    if reference.get("scope") is None:
        reference["scope"] = "full" if reference.get("full_model") is not None else default_scope
    engine = TTAEngine(encoder, query, **reference)
    if mode == "reference":
        return engine
    base = ScoreMap.from_embeddings(encoder.patch_embeddings(), query, encoder.grid, encoder.logit_scale)
    return OnboardTTA(engine, base.probabilities, fp_per_step=fp_per_step)
