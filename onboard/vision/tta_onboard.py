"""The robust onboard TTA mode (the default) and make_engine, which builds either mode.

    engine = make_engine(encoder, query, mode="onboard")   # or mode="reference" (onboard/vision/tta.py)
    planner_map = engine.update(samples, step)             # None: rejected, keep the current map
    new = new_map_of(engine, planner_map)                  # .flown (the planner's) and .estimate

`onboard` (OnboardTTA): an SPPP-loss step of scope `mlp` (the gradient's direction for the perfect
sensor, the reference sign step for a noisy detector), kept only when its map explains every
sample so far better than the query's map by a margin under the scale-free SPPP likelihood
(onboard/core/sppp.py; the detector's false-positive floor, gains in report units for
confidence-weighted counts), with its own margin for a noisy detector and a revert to the
query's map when a kept map stops explaining the samples; while the step keeps no map, the
habitat fit below may replace the query's map, and gives it back when a refit no longer passes;
the planner flies max(kept map, query's map) and the kept map is the estimate (FLIGHT_RULE).
`habitat` (HabitatTTA): one logit offset per habitat cluster fitted by damped Newton. The bench
(onboard/bench/synth_suite.py) and the flight (onboard/runtime/assemble.py build_tta) both build
their engines with make_engine.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from onboard.core.regions import kmeans
from onboard.core.scoremap import NewMap, ScoreMap, to_grid
from onboard.core.sppp import (
    DEFAULT_TTA_MODE,
    FLIGHT_RULE,
    FLIGHT_RULES,
    LOG_EPS,
    TTA_MODES,
    Sample,
    fit_readout,
    poisson_log_likelihood,
    profile_log_likelihood,
    sample_indices,
    visit_table,
)
from onboard.errors import UserError
from onboard.vision.encoder_protocol import PatchEncoder, TorchHeadEncoder
from onboard.vision.tta import TTAEngine, check_direction

# Constants chosen on the tuning seeds 101-102 (docs/tta.md "Protocol"); never on the test seeds.
HABITAT_REGIONS = 8  # k-means clusters of the tile's patch embeddings, each with its own logit offset
PRIOR_PRECISION = 0.3  # Gaussian prior on the offsets: sd 1.8 logits (the trust region around the query)
MIN_GAIN_NATS = 1.0  # accept an update only if it explains the samples this much better than the query
# The onboard mode (issue 13 round 2, docs/data/tta/tuning_round2.txt): the perfect sensor's margin,
# a noisy detector's (in report units), and the revert rule: a kept map whose gain on the samples
# so far falls below REVERT_FACTOR x the margin gives way to the query's map.
ONBOARD_MIN_GAIN = 1.5
NOISY_MIN_GAIN = 0.5
REVERT_FACTOR = 2.0
# The line search on the step's length (x the reference lr): the perfect sensor tries three, a noisy
# detector only the reference step (longer steps there mostly fit the false positives).
ONBOARD_SCALES = (0.5, 1.0, 2.0)
# Issue 13 round 6 (docs/data/tta/tuning_round2.txt; tuning seeds 101-104): while the step keeps no map
# of its own, the habitat fit (HabitatTTA) may replace the query's map; the perfect sensor's step
# takes the gradient's direction, a noisy detector's the reference sign step (the gradient's
# direction fits its false positives: round 5).
HABITAT_FALLBACK = True
# Issue 13 round 8 (tuning seeds 101-112): the fallback's kept map gives way to the query's when its
# refit no longer passes its margin (HabitatTTA `revert`), as the step's kept map does.
HABITAT_REVERT = True
ONBOARD_DIRECTION = "gradient"
NOISY_DIRECTION = "sign"
NOISY_SCALES = (1.0,)
NEWTON_ITERATIONS = 20
MAX_CANDIDATES = 4  # onboard: at most this many step scales per update (one map regeneration each)
LIKELIHOODS = ("profile", "poisson")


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
    reason: str  # accepted | no_detections | not_better | reverted (onboard: back to the query's map)
    gain: float | None = None  # penalised log-likelihood gain of the fit over the query (nats)
    scale: float | None = None  # onboard mode: the step scale of the best candidate
    source: str = "step"  # onboard mode: "step" (the encoder step) or "habitat" (its fallback fit)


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
    the query's map, else the update is rejected (None) and the current map stays - unless
    `revert`: then a map kept earlier whose refit no longer passes gives way to the query's map
    ("reverted"), as the onboard step's kept map does. Cost: one k-means per tile
    (construction), then milliseconds per update.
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
        revert: bool = False,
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
        self.revert = bool(revert)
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
            if self.revert and self.last_scores is not None:  # the kept map no longer passes: the query's
                self.beta, self.last_scores = np.zeros_like(self.beta), None
                self.history.append(UpdateRecord(step, True, "reverted", gain, source=self.mode))
                return query_planner_map(self.p0, self.grid)
            self._reject(step, "not_better", gain)
            return None
        self.beta = beta
        self.history.append(UpdateRecord(step, True, "accepted", gain, source=self.mode))
        self.last_scores = ScoreMap.from_probabilities(to_grid(self.scores(beta), self.grid))
        return self.last_scores.planner

    def _reject(self, step: int, reason: str, gain: float | None = None) -> None:
        self.history.append(UpdateRecord(step, False, reason, gain, source=self.mode))

    def warm_up(self, cell: tuple[int, int]) -> None:
        """One real fit on a single detection at `cell`, then back to the query's map (see
        TTAEngine.warm_up)."""
        if self.history:
            raise RuntimeError("HabitatTTA.warm_up runs before the first update")
        try:
            self.update([(cell, 1)], 0)
        finally:
            self.beta = np.zeros_like(self.beta)
            self.history.clear()
            self.last_scores = None


class OnboardTTA:
    """The onboard mode, the default (docs/tta.md "The onboard mode"): the reference procedure's
    step, kept only when it explains the observations.

    Each update runs the reference engine (TTAEngine: one SPPP-loss Adam step from the base
    weights on `scope`, the paper's lr schedule times the bundle's scale). With `scales`, the same
    step direction is also tried at those multiples of its size (a line search on the lr scale:
    one more map regeneration each, no more gradients). Each candidate map is scored by the SPPP
    log-likelihood of every sample so far against the query's own map (`likelihood`: "profile",
    the scale-free likelihood with the detector's false-positive floor in score units; "poisson",
    the known false-positive intensity with the target scale profiled out); confidence-weighted
    counts are brought back to report units (`dispersion`: the gain divided by the mean weight
    of a positive sample, so a margin means the same evidence whatever the detector's
    confidences). The best candidate, less `move_cost` nats per unit of scale, is kept only if
    that reaches the margin: `min_gain` nats for the perfect sensor, `noisy_min_gain` for a
    detector with a stated false-positive rate or confidence-weighted counts (their evidence is
    flattened by the false-positive floor; a margin tuned for exact counts rejected nearly every
    update). Otherwise the update is rejected (None: the scheduler keeps the current map), so an
    update that does not explain the detections better - in domain, where the query is already
    right, or on a lone false positive - never replaces a good map; and where a map kept earlier
    no longer explains the samples so far by `revert_factor` x the margin, the query's own map
    comes back ("reverted"). `keep_better`: a new map must also beat the kept one. The perfect
    sensor searches `scales`, a noisy detector `noisy_scales` (a longer step mostly fits false
    positives there). The perfect sensor's step takes `direction` (default for scope mlp: the
    gradient's own direction, `gradient_step`), a noisy detector's `noisy_direction` (the
    reference sign step). While the step keeps no map of its own, `fallback` (HabitatTTA: one
    logit offset per habitat cluster) fits the same samples and its map, when it passes its own
    margin, replaces the query's; a fallback map that a later refit no longer passes gives way to
    the query's again (HabitatTTA `revert`). `flight`: "union" - a kept map (the step's or the
    fallback's) is the estimate, and the map returned for the planner is max(estimate, query's
    map) in probability space, cell by cell, so TTA raises habitats the query missed but never
    lowers one it saw; "estimate" - the planner flies the estimate. `estimate` is always the
    planner map of the engine's current estimate (the query's until a map is kept). Defaults:
    docs/tta.md "Tuning" (issue 13 rounds 2, 6, 8 and 12; tuning seeds only).
    """

    mode = "onboard"

    def __init__(
        self,
        engine: TTAEngine,
        base_probabilities: np.ndarray,
        min_gain: float = ONBOARD_MIN_GAIN,
        fp_per_step: float = 0.0,
        floor: float = LOG_EPS,
        scales: Sequence[float] = ONBOARD_SCALES,
        move_cost: float = 0.0,
        likelihood: str = "profile",
        dispersion: bool = True,
        revert_factor: float | None = REVERT_FACTOR,
        noisy_min_gain: float | None = NOISY_MIN_GAIN,
        keep_better: bool = False,
        noisy_scales: Sequence[float] = NOISY_SCALES,
        fallback: HabitatTTA | None = None,
        direction: str | None = None,
        noisy_direction: str = NOISY_DIRECTION,
        flight: str = FLIGHT_RULE,
    ) -> None:
        if flight not in FLIGHT_RULES:
            raise UserError(
                f"unknown onboard TTA flight rule {flight!r}; choose one of {', '.join(FLIGHT_RULES)}"
            )
        if min_gain < 0 or fp_per_step < 0 or move_cost < 0:
            raise UserError("onboard TTA needs min_gain >= 0, fp_per_step >= 0 and move_cost >= 0")
        for ts in (scales, noisy_scales):
            if not ts or len(ts) > MAX_CANDIDATES or not all(float(t) > 0 for t in ts):
                raise UserError(f"onboard TTA needs 1..{MAX_CANDIDATES} step scales, each > 0, got {ts!r}")
        if likelihood not in LIKELIHOODS:
            raise UserError(
                f"unknown onboard TTA likelihood {likelihood!r}; choose one of {', '.join(LIKELIHOODS)}"
            )
        if direction is None:  # the gradient's direction is the mlp scope's; other scopes step by Adam
            direction = ONBOARD_DIRECTION if engine.scope == "mlp" else "sign"
        for d in (direction, noisy_direction):
            check_direction(d, engine.scope, "onboard TTA")
        self.direction, self.noisy_direction = direction, noisy_direction
        self.engine, self.grid = engine, int(engine.grid)
        self.p0 = np.asarray(base_probabilities, dtype=np.float64).reshape(-1)
        if self.p0.size != self.grid * self.grid or not np.all(np.isfinite(self.p0)):
            raise UserError(f"onboard TTA needs {self.grid}x{self.grid} finite base probabilities")
        self.min_gain, self.fp_per_step, self.floor = float(min_gain), float(fp_per_step), float(floor)
        self.scales = tuple(float(t) for t in scales)
        self.noisy_scales = tuple(float(t) for t in noisy_scales)
        self.move_cost, self.likelihood, self.dispersion = float(move_cost), likelihood, bool(dispersion)
        self.revert_factor = None if revert_factor is None else float(revert_factor)
        self.noisy_min_gain = None if noisy_min_gain is None else float(noisy_min_gain)
        self.keep_better = bool(keep_better)
        if fallback is not None and fallback.grid != self.grid:
            raise UserError(
                f"onboard TTA's habitat fallback is {fallback.grid}x{fallback.grid}, not {self.grid}"
            )
        self.fallback = fallback
        self.flight = flight
        self.history: list[UpdateRecord] = []
        # the step's map kept now (None: the query's map, or the fallback's)
        self.last_scores: ScoreMap | None = None
        self.query_scores = ScoreMap.from_probabilities(to_grid(self.p0, self.grid))
        self.estimate: np.ndarray = self.query_scores.planner  # the planner map of the current estimate

    def gain(self, p: np.ndarray, idx: np.ndarray, counts: np.ndarray) -> float:
        """Log-likelihood of the samples under patch scores p minus under the query's (nats, in
        report units when `dispersion`)."""
        unit = report_weight(counts) if self.dispersion else 1.0
        if self.likelihood == "poisson":
            patches, visits, summed = visit_table(idx, counts)
            f = self.fp_per_step * unit  # false positives per visit, in the counts' units
            ll = poisson_log_likelihood(p[patches], visits, summed, f) - poisson_log_likelihood(
                self.p0[patches], visits, summed, f
            )
        else:
            phi = false_positive_floor(self.p0, idx, counts, self.fp_per_step, self.floor)
            ll = likelihood_gain(p, self.p0, idx, counts, phi)
        return ll / unit

    def update(self, samples: Sequence[Sample], step: int) -> np.ndarray | None:
        """A new planner map, or None (rejected: the current map stays). The encoder step first;
        while no map of its own is kept, the habitat `fallback` (if any) fits the same samples, and
        its record follows the step's in `history`."""
        new_map = self._step_update(samples, step)
        if new_map is None and self.last_scores is None and self.fallback is not None:
            new_map = self.fallback.update(samples, step)  # the step keeps no map: the fallback's fit
            self.history.append(self.fallback.history[-1])
        if new_map is None:
            return None  # rejected: the current map (and estimate) stays
        self.estimate = new_map
        kept = self._accepted_scores()
        if self.flight == "union" and kept is not None:
            return ScoreMap.from_probabilities(
                np.maximum(kept.probabilities, self.query_scores.probabilities)
            ).planner
        return new_map

    def _accepted_scores(self) -> ScoreMap | None:
        """The map this update kept, the step's or the fallback's (None: it went back to the query's)."""
        record = self.history[-1]
        if record.reason != "accepted":
            return None
        if record.source == "step":
            return self.last_scores
        return self.fallback.last_scores if self.fallback is not None else None

    def _step_update(self, samples: Sequence[Sample], step: int) -> np.ndarray | None:
        idx, counts = sample_indices(samples, self.grid)
        if idx.size == 0:
            raise ValueError("TTA update needs at least one sample")
        if not counts.sum() > 0:  # no detections: nothing to explain, and the step would only lower
            self.history.append(UpdateRecord(step, False, "no_detections"))
            return None
        self.engine.direction = self.noisy_direction if self.noisy(counts) else self.direction
        self.engine.update(samples, step)
        stepped = self.engine.last_scores
        assert stepped is not None  # set by every TTAEngine.update
        steps = self.engine.last_step()
        best: tuple[float, float, float, ScoreMap] | None = None  # (score, gain, scale, map)
        for t in self.noisy_scales if self.noisy(counts) else self.scales:
            scores = stepped if t == 1.0 else rescaled_scores(self.engine, steps, t)
            g = self.gain(scores.probabilities.reshape(-1), idx, counts)
            score = g - self.move_cost * t
            if best is None or score > best[0]:
                best = (score, g, t, scores)
        assert best is not None
        score, g, t, scores = best
        current = self._current_gain(idx, counts)
        margin = self.margin(counts)
        if score >= margin and not (self.keep_better and current is not None and g <= current):
            self.history.append(UpdateRecord(step, True, "accepted", g, t))
            self.last_scores = scores
            return scores.planner
        if current is not None and self.revert_factor is not None and current < self.revert_factor * margin:
            # the map kept earlier no longer explains the samples as well as the query: back to it
            self.history.append(UpdateRecord(step, True, "reverted", current, 0.0))
            self.last_scores = None
            return query_planner_map(self.p0, self.grid)
        self.history.append(UpdateRecord(step, False, "not_better", g, t))
        return None

    def warm_up(self, cell: tuple[int, int]) -> None:
        """One real update on a single detection at `cell` - the step, the line search's maps and
        the likelihoods - then back to the query's map and the base weights (TTAEngine.warm_up:
        the first update's one-off costs, paid before take-off)."""
        if self.history:
            raise RuntimeError("OnboardTTA.warm_up runs before the first update")
        try:
            self._step_update([(cell, 1)], 0)
        finally:
            self.history.clear()
            self.last_scores = None
            self.engine.restore_base()
        if self.fallback is not None:
            self.fallback.warm_up(cell)
        self.estimate = self.query_scores.planner

    def margin(self, counts: np.ndarray) -> float:
        """The acceptance margin (nats): `noisy_min_gain` for a detector that is not the perfect
        sensor (false positives stated, or confidence-weighted counts), else `min_gain`."""
        return (
            self.noisy_min_gain if self.noisy(counts) and self.noisy_min_gain is not None else self.min_gain
        )

    def noisy(self, counts: np.ndarray) -> bool:
        """Not the perfect sensor: a false-positive rate stated, or confidence-weighted counts."""
        return self.fp_per_step > 0 or report_weight(counts) != 1.0

    def _current_gain(self, idx: np.ndarray, counts: np.ndarray) -> float | None:
        """The gain of the map kept now (None: the query's own map) on the samples so far."""
        if self.last_scores is None:
            return None
        return self.gain(self.last_scores.probabilities.reshape(-1), idx, counts)


def query_planner_map(p0: np.ndarray, grid: int) -> np.ndarray:
    """The planner map of the query's own patch scores: what a revert hands back."""
    return ScoreMap.from_probabilities(to_grid(p0, grid)).planner


def rescaled_scores(engine: TTAEngine, steps: Sequence[torch.Tensor], scale: float) -> ScoreMap:
    """The map of the engine's last step taken `scale` times as far (weights base + scale * step;
    the step direction is the reference one, only its length changes): one map regeneration."""
    return engine.scaled_map(steps, scale)


def report_weight(counts: np.ndarray) -> float:
    """Mean count of a positive sample when the counts are confidence weights (any fractional
    count), else 1 (the perfect sensor's counts are events)."""
    positive = counts[counts > 0]
    if positive.size == 0 or np.all(positive == np.round(positive)):
        return 1.0
    return float(positive.mean())


def rule_constants() -> dict[str, Any]:
    """The onboard and habitat modes' constants, for the bench journal: a journal resumes only the
    episodes flown under the same rule (onboard/bench/cli.py `journal_options`)."""
    return {
        "onboard_min_gain": ONBOARD_MIN_GAIN,
        "noisy_min_gain": NOISY_MIN_GAIN,
        "revert_factor": REVERT_FACTOR,
        "scales": list(ONBOARD_SCALES),
        "noisy_scales": list(NOISY_SCALES),
        "habitat_fallback": HABITAT_FALLBACK,
        "habitat_revert": HABITAT_REVERT,
        "direction": ONBOARD_DIRECTION,
        "noisy_direction": NOISY_DIRECTION,
        "habitat": [HABITAT_REGIONS, PRIOR_PRECISION, MIN_GAIN_NATS],
        "flight": FLIGHT_RULE,
    }


def make_engine(
    encoder: TorchHeadEncoder,
    query: np.ndarray,
    mode: str = DEFAULT_TTA_MODE,
    fp_per_step: float = 0.0,
    habitat_fallback: bool = HABITAT_FALLBACK,
    flight: str = FLIGHT_RULE,
    **reference: Any,
) -> TTAEngine | OnboardTTA | HabitatTTA:
    """The TTA engine of a mode; the bench and the flight both build theirs here.

    encoder: the reference engine adapts its torch head; habitat reads only its `PatchEncoder` part.

    reference: TTAEngine(encoder, query, **reference) - scope (default `full` when full_model is
    given, else `head`), lr_scale (default: the bundle's stated scale for the scope; 1, the
    paper's schedule exactly, for a bundle that states none, such as an exported Search-TTA
    encoder), last_k, full_model, pixels, regions, seed, precision.
    onboard: the same reference engine inside OnboardTTA's acceptance test (default scope `mlp`),
    with HabitatTTA as its fallback unless `habitat_fallback` is False (its kept map reverts to the
    query's when a refit misses its margin: HABITAT_REVERT), and the flight rule `flight`
    (FLIGHT_RULES; the other modes fly their map).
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
    fallback = (
        HabitatTTA(encoder, query, fp_per_step=fp_per_step, revert=HABITAT_REVERT)
        if habitat_fallback
        else None
    )
    return OnboardTTA(engine, base.probabilities, fp_per_step=fp_per_step, fallback=fallback, flight=flight)


def new_map_of(engine: TTAEngine | OnboardTTA | HabitatTTA, flown: np.ndarray) -> NewMap:
    """The map an engine's update returned for the planner, with the engine's estimate beside it
    (one map but for OnboardTTA flying the union)."""
    return NewMap(flown, engine.estimate if isinstance(engine, OnboardTTA) else flown)
