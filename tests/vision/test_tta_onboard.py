"""The onboard and habitat TTA modes (onboard/vision/tta_onboard.py) and make_engine."""

import numpy as np
import pytest

from onboard.bench.synth_suite import default_model_dir
from onboard.core.metrics import rmse
from onboard.core.regions import Regions
from onboard.core.scoremap import ScoreMap, to_grid
from onboard.core.sppp import sample_indices
from onboard.errors import UserError
from onboard.vision import tta_onboard
from onboard.vision.bundle import load_bundle
from onboard.vision.encoder import SatelliteEncoder
from onboard.vision.tta import TTAEngine
from onboard.vision.tta_onboard import (
    HABITAT_FALLBACK,
    HABITAT_REVERT,
    NOISY_MIN_GAIN,
    ONBOARD_DIRECTION,
    ONBOARD_MIN_GAIN,
    ONBOARD_SCALES,
    HabitatTTA,
    OnboardTTA,
    make_engine,
    new_map_of,
    report_weight,
    rescaled_scores,
)

QUERY = np.random.default_rng(5).normal(size=16)
REGIONS = Regions(np.array([0] * 8 + [1] * 8), 2)


@pytest.fixture()
def encoder(tiny_bundle_dir):
    enc = SatelliteEncoder(load_bundle(tiny_bundle_dir), intra_op_threads=1)
    enc.encode(np.random.default_rng(3).integers(0, 255, size=(56, 56, 3), dtype=np.uint8))
    return enc


def test_make_engine_builds_each_mode(encoder):
    onboard = make_engine(encoder, QUERY, mode="onboard", regions=REGIONS)
    assert isinstance(onboard, OnboardTTA) and onboard.engine.scope == "mlp"
    assert isinstance(make_engine(encoder, QUERY, mode="habitat"), HabitatTTA)
    ref = make_engine(encoder, QUERY, mode="reference", regions=REGIONS)
    assert isinstance(ref, TTAEngine) and ref.scope == "head" and ref.lr_scale == 1.0
    with pytest.raises(UserError, match="unknown TTA mode"):
        make_engine(encoder, QUERY, mode="fancy")


def test_without_detections_the_map_stays(encoder):
    eng = HabitatTTA(encoder, QUERY, regions=3)
    assert eng.update([((0, 0), 0), ((0, 1), 0), ((1, 1), 0)], 3) is None
    assert eng.history[-1].reason == "no_detections" and not eng.history[-1].accepted
    with pytest.raises(ValueError):
        eng.update([], 3)
    with pytest.raises(ValueError, match="finite"):
        eng.update([((0, 0), float("nan"))], 3)


def test_bad_construction_is_one_clear_error(encoder):
    with pytest.raises(UserError, match="finite and non-zero"):
        HabitatTTA(encoder, np.zeros(16))
    with pytest.raises(UserError, match="width 8"):
        HabitatTTA(encoder, np.ones(8))
    with pytest.raises(UserError, match="regions >= 1"):
        HabitatTTA(encoder, QUERY, regions=0)


def _shipped(split="out", index=3):
    from onboard.sim.synthavs import generate_episode

    ep = generate_episode(split, index)
    enc = SatelliteEncoder(load_bundle(default_model_dir()), intra_op_threads=1)
    enc.encode(ep.tile)
    return ep, enc


def _cells(ep):
    import cv2

    from onboard.core.grid import nearest_cell
    from onboard.sim.synthavs import CLASS_NAMES

    cells = cv2.resize(ep.landcover, (24, 24), interpolation=cv2.INTER_NEAREST)
    hits = {tuple(nearest_cell(*t)) for t in ep.targets}
    return cells, hits, CLASS_NAMES


def test_learns_the_habitat_the_query_missed():
    """Passer hortulanus (urban + cropland; the query shows the town): detections in fields and
    empty forest visits raise cropland, keep forest below it and bring the map nearer the truth."""
    ep, enc = _shipped()
    prior = enc.score_map(ep.query).planner
    cells, hits, names = _cells(ep)
    crop, forest = cells == names.index("cropland"), cells == names.index("forest")
    found = [c for c in hits if crop[c]][:6]
    empty = [tuple(c) for c in np.argwhere(forest | crop) if tuple(c) not in hits][:60]
    eng = HabitatTTA(enc, ep.query)
    adapted = eng.update([(c, 0) for c in empty] + [(c, 1) for c in found], 120)
    assert adapted is not None and eng.history[-1].accepted and eng.history[-1].gain >= 1.0
    assert adapted[crop].mean() > prior[crop].mean() + 0.05
    assert adapted[forest].mean() < adapted[crop].mean()
    assert rmse(adapted, ep.gt_map) < rmse(prior, ep.gt_map) - 0.02


def test_detections_where_the_map_is_already_high_change_nothing():
    """Detections spread over the query's best cells as the query's map predicts: the fit does
    not explain them better by the margin, so the update is rejected and the map kept."""
    ep, enc = _shipped("in", 0)
    eng = HabitatTTA(enc, ep.query)
    p0 = eng.scores(np.zeros_like(eng.beta))
    order = np.argsort(p0)[::-1]
    top = [divmod(int(i), 24) for i in order[:40]]
    samples = [(c, 1 if k % 4 == 0 else 0) for k, c in enumerate(top)]
    assert eng.update(samples, 60) is None
    assert eng.history[-1].reason == "not_better" and eng.history[-1].gain < 1.0


def test_one_false_positive_does_not_wreck_the_map():
    """A single low-confidence detection in the least likely cell: with the detector's
    false-positive rate as a floor the map does not move; the perfect-sensor assumption moves it."""
    ep, enc = _shipped("in", 0)
    prior = enc.score_map(ep.query).planner
    order = np.argsort(prior.reshape(-1))
    path = [divmod(int(i), 24) for i in order[::-1][:80:2]] + [divmod(int(i), 24) for i in order[:40]]
    samples = [(c, 0) for c in path] + [(divmod(int(order[0]), 24), 0.4)]
    assert HabitatTTA(enc, ep.query, fp_per_step=0.02).update(samples, 120) is None  # defaults: rejected
    # Without the acceptance margin, the floor alone keeps the map; the perfect sensor trusts the report
    robust, naive = (
        HabitatTTA(enc, ep.query, fp_per_step=0.02, min_gain=0.0),
        HabitatTTA(enc, ep.query, min_gain=0.0),
    )
    moved_robust = float(np.abs(robust.update(samples, 120) - prior).mean())
    moved_naive = float(np.abs(naive.update(samples, 120) - prior).mean())
    assert np.abs(robust.beta).max() < 0.1 < 1.0 < np.abs(naive.beta).max()
    assert moved_robust < moved_naive / 5


def test_every_update_restarts_from_the_query():
    ep, enc = _shipped()
    eng = HabitatTTA(enc, ep.query, min_gain=0.0)
    cells, hits, names = _cells(ep)
    found = sorted(hits)[:4]
    first = eng.update([(c, 1) for c in found] + [((0, 0), 0)], 10)
    eng.update([((5, 5), 1), ((6, 6), 0)], 20)
    again = eng.update([(c, 1) for c in found] + [((0, 0), 0)], 30)
    np.testing.assert_allclose(first, again)


# -- the onboard mode: the reference step inside an acceptance test --------------------------------
def test_onboard_keeps_the_reference_map_only_when_it_explains_the_detections():
    """The missed-habitat samples: the reference step raises cropland and the likelihood gains by
    more than the margin, so the onboard map is exactly the reference engine's; a margin no step
    can meet rejects the same update and keeps the map."""
    ep, enc, samples = _missed_habitat_samples()
    reference = make_engine(enc, ep.query, mode="reference", scope="mlp").update(samples, 120)
    onboard = make_engine(enc, ep.query, mode="onboard")
    onboard.direction = "sign"  # the reference's step (the perfect sensor's default is the gradient's)
    kept = onboard.update(samples, 120)
    assert kept is not None and onboard.history[-1].accepted and onboard.history[-1].gain >= onboard.min_gain
    np.testing.assert_allclose(kept, reference)
    strict = make_engine(enc, ep.query, mode="onboard", habitat_fallback=False)
    strict.min_gain = onboard.history[-1].gain + 1.0
    assert strict.update(samples, 120) is None and strict.history[-1].reason == "not_better"


def test_onboard_without_detections_does_not_step(encoder):
    eng = make_engine(encoder, QUERY, mode="onboard", regions=REGIONS)
    assert eng.update([((0, 0), 0), ((0, 1), 0)], 5) is None
    assert eng.history[-1].reason == "no_detections" and eng.engine.last_scores is None  # no step taken
    with pytest.raises(ValueError):
        eng.update([], 5)


def test_onboard_refuses_bad_base_probabilities(encoder):
    ref = make_engine(encoder, QUERY, mode="reference", regions=REGIONS)
    with pytest.raises(UserError, match="finite base probabilities"):
        OnboardTTA(ref, np.zeros(7))
    with pytest.raises(UserError, match="min_gain >= 0"):
        OnboardTTA(ref, np.zeros(16), min_gain=-1)


def test_a_lone_false_positive_is_not_accepted_by_the_onboard_mode():
    """One low-confidence report in the least likely cell with the detector's false-positive rate
    set: the step's map does not explain it by the margin, so the query's map stays."""
    ep, enc = _shipped("in", 0)
    prior = enc.score_map(ep.query).planner
    order = np.argsort(prior.reshape(-1))
    path = [divmod(int(i), 24) for i in order[::-1][:80:2]] + [divmod(int(i), 24) for i in order[:40]]
    samples = [(c, 0) for c in path] + [(divmod(int(order[0]), 24), 0.4)]
    eng = make_engine(enc, ep.query, mode="onboard", fp_per_step=0.02)
    assert eng.update(samples, 120) is None and eng.history[-1].reason == "not_better"


# -- the onboard mode's line search, dispersion and revert (issue 13, round 2) ---------------------
def _missed_habitat_samples():
    ep, enc = _shipped()
    cells, hits, names = _cells(ep)
    crop, forest = cells == names.index("cropland"), cells == names.index("forest")
    found = [c for c in hits if crop[c]][:6]
    empty = [tuple(c) for c in np.argwhere(forest | crop) if tuple(c) not in hits][:90]
    return ep, enc, [(c, 0) for c in empty] + [(c, 1) for c in found]


def test_a_rescaled_step_interpolates_between_the_query_and_the_step():
    """Scale 1 is the reference step's own map, scale 0 the query's: the line search moves only
    the step's length along the reference direction."""
    ep, enc, samples = _missed_habitat_samples()
    eng = make_engine(enc, ep.query, mode="onboard")
    eng.engine.update(samples, 120)
    stepped = eng.engine.last_scores.probabilities
    steps = [p.detach() - b for p, b in zip(eng.engine.params, eng.engine._base, strict=True)]
    np.testing.assert_allclose(rescaled_scores(eng.engine, steps, 1.0).probabilities, stepped, atol=1e-6)
    np.testing.assert_allclose(
        rescaled_scores(eng.engine, steps, 0.0).probabilities.reshape(-1), eng.p0, atol=1e-6
    )
    half = rescaled_scores(eng.engine, steps, 0.5).probabilities.reshape(-1)
    assert 0 < np.abs(half - eng.p0).mean() < np.abs(stepped.reshape(-1) - eng.p0).mean()


def test_the_line_search_keeps_the_scale_that_explains_the_samples_best():
    ep, enc, samples = _missed_habitat_samples()
    eng = make_engine(enc, ep.query, mode="onboard")
    eng.scales = (0.25, 0.5, 1.0, 2.0)
    kept = eng.update(samples, 120)
    assert kept is not None and eng.history[-1].accepted
    idx, counts = sample_indices(samples, 24)
    eng.engine.update(samples, 120)  # the same step again (deterministic), to rescale it here
    steps = [p.detach() - b for p, b in zip(eng.engine.params, eng.engine._base, strict=True)]
    gains = {
        t: eng.gain(rescaled_scores(eng.engine, steps, t).probabilities.reshape(-1), idx, counts)
        for t in eng.scales
    }
    assert eng.history[-1].scale == max(gains, key=gains.get)
    assert eng.history[-1].gain == pytest.approx(max(gains.values()), abs=1e-6)
    np.testing.assert_allclose(
        kept, rescaled_scores(eng.engine, steps, eng.history[-1].scale).planner, atol=1e-6
    )
    # a cost per unit of scale makes a shorter step win when the gains are close
    costly = make_engine(enc, ep.query, mode="onboard", habitat_fallback=False)
    costly.scales, costly.move_cost = eng.scales, 1e3
    costly.min_gain = 0.0
    costly.update(samples, 120)
    assert costly.history[-1].scale == 0.25 and not costly.history[-1].accepted


def test_the_onboard_mode_refuses_too_many_candidates(encoder):
    ref = make_engine(encoder, QUERY, mode="reference", regions=REGIONS)
    with pytest.raises(UserError, match="step scales"):
        OnboardTTA(ref, np.zeros(16), scales=(0.25, 0.5, 1.0, 2.0, 4.0))
    with pytest.raises(UserError, match="likelihood"):
        OnboardTTA(ref, np.zeros(16), likelihood="fancy")


def test_confidence_weighted_gains_are_counted_in_reports():
    """With `dispersion`, half-confidence reports weigh as much evidence as the perfect sensor's
    events at the same cells (the margin means the same whatever the confidences)."""
    ep, enc, samples = _missed_habitat_samples()
    halves = [(c, 0.5 * k) for c, k in samples]
    assert report_weight(np.array([0.0, 1.0, 2.0])) == 1.0 and report_weight(np.array([0.0, 0.5, 0.7])) == 0.6
    eng = make_engine(enc, ep.query, mode="onboard")
    p = np.random.default_rng(1).random(576)
    idx, counts = sample_indices(samples, 24)
    hidx, hcounts = sample_indices(halves, 24)
    eng.dispersion = False
    plain = eng.gain(p, hidx, hcounts)
    eng.dispersion = True
    assert eng.gain(p, hidx, hcounts) == pytest.approx(2 * plain) == pytest.approx(eng.gain(p, idx, counts))


@pytest.mark.parametrize("likelihood", ["profile", "poisson"])
def test_a_kept_map_that_no_longer_explains_the_samples_reverts_to_the_query(likelihood):
    """After an accepted update, later samples the kept map explains worse than the query's (below
    `revert_factor` times the margin) bring the query's map back; without it the kept map would stay."""
    ep, enc, samples = _missed_habitat_samples()
    prior = enc.score_map(ep.query).planner
    for revert in (None, 1e9):
        eng = make_engine(enc, ep.query, mode="onboard")
        eng.likelihood, eng.revert_factor = likelihood, revert
        assert eng.update(samples, 120) is not None
        eng.min_gain = 1e9  # the next step cannot be accepted
        again = eng.update(samples, 140)
        if revert is None:
            assert again is None and eng.history[-1].reason == "not_better" and eng.last_scores is not None
        else:
            assert eng.history[-1].reason == "reverted" and eng.last_scores is None
            np.testing.assert_allclose(again, prior, atol=1e-6)


def test_keep_better_needs_a_new_map_to_beat_the_kept_one():
    ep, enc, samples = _missed_habitat_samples()
    for keep_better in (False, True):
        eng = make_engine(enc, ep.query, mode="onboard")
        eng.keep_better = keep_better
        assert eng.update(samples, 120) is not None
        again = eng.update(samples, 120)  # the same step again: no better than the kept map
        assert (again is None) == keep_better


def test_a_noisy_detector_has_its_own_margin():
    """Confidence-weighted counts (or a stated false-positive rate) use `noisy_min_gain`; the
    perfect sensor's integer counts keep `min_gain`."""
    ep, enc, samples = _missed_habitat_samples()
    weighted = [(c, 0.7 * k) for c, k in samples]
    for noisy in (None, 0.0):
        eng = make_engine(enc, ep.query, mode="onboard", habitat_fallback=False)
        eng.min_gain, eng.noisy_min_gain, eng.revert_factor = 1e9, noisy, None
        assert eng.margin(np.array([0.0, 1.0])) == 1e9
        assert eng.margin(np.array([0.0, 0.7])) == (1e9 if noisy is None else 0.0)
        assert (eng.update(weighted, 120) is None) == (noisy is None)
        assert eng.update(samples, 120) is None  # the perfect sensor's counts: the strict margin
    stated = make_engine(enc, ep.query, mode="onboard", fp_per_step=0.02)  # a stated FP rate: noisy
    assert stated.margin(np.array([1.0])) == NOISY_MIN_GAIN < ONBOARD_MIN_GAIN
    assert make_engine(enc, ep.query, mode="onboard").margin(np.array([1.0])) == ONBOARD_MIN_GAIN


def test_a_noisy_detector_takes_the_reference_step_only():
    """The perfect sensor searches ONBOARD_SCALES; confidence-weighted counts only the 1x step."""
    ep, enc, samples = _missed_habitat_samples()
    eng = make_engine(enc, ep.query, mode="onboard", habitat_fallback=False)
    assert eng.scales == ONBOARD_SCALES and eng.noisy_scales == (1.0,)
    calls = []
    real = tta_onboard.rescaled_scores
    tta_onboard.rescaled_scores = lambda *a: calls.append(a[-1]) or real(*a)
    try:
        eng.update([(c, 0.7 * k) for c, k in samples], 120)
        assert calls == [] and eng.history[-1].scale == 1.0
        eng.update(samples, 120)
        assert sorted(calls) == [t for t in ONBOARD_SCALES if t != 1.0]
    finally:
        tta_onboard.rescaled_scores = real


def test_the_habitat_fallback_maps_only_while_the_step_keeps_no_map():
    """Issue 13 round 6: when the step is rejected and keeps no map of its own, the habitat fit of
    the same samples may replace the query's map (its record follows the step's); once the step
    keeps a map, the fallback is not consulted."""
    ep, enc, samples = _missed_habitat_samples()
    eng = make_engine(enc, ep.query, mode="onboard", habitat_fallback=True)
    assert isinstance(eng.fallback, HabitatTTA)
    eng.min_gain = 1e9  # no step can be accepted
    got = eng.update(samples, 120)
    alone = HabitatTTA(enc, ep.query).update(samples, 120)
    assert got is not None and alone is not None
    np.testing.assert_array_equal(eng.estimate, alone)  # the fallback's map is the estimate
    step, fit = eng.history[-2:]
    assert (step.source, step.reason, step.accepted) == ("step", "not_better", False)
    assert (fit.source, fit.reason, fit.accepted) == ("habitat", "accepted", True) and eng.last_scores is None
    eng.min_gain = ONBOARD_MIN_GAIN  # the step is accepted: its map, the fallback not asked
    fits = len(eng.fallback.history)
    assert eng.update(samples, 140) is not None and eng.history[-1].source == "step"
    assert eng.last_scores is not None and len(eng.fallback.history) == fits
    eng.min_gain, eng.revert_factor = 1e9, None  # rejected, no revert: the step's kept map stays, not asked
    assert eng.update(samples, 160) is None and len(eng.fallback.history) == fits
    off = make_engine(enc, ep.query, mode="onboard", habitat_fallback=False)
    off.min_gain = 1e9
    assert off.fallback is None and off.update(samples, 120) is None


def test_a_kept_habitat_map_that_no_longer_passes_gives_way_to_the_query():
    """Issue 13 round 8: with `revert`, a habitat map kept earlier whose refit on the samples so
    far misses the margin is replaced by the query's map ("reverted"), as the step's kept map is;
    without it the stale map stays (None)."""
    ep, enc, samples = _missed_habitat_samples()
    query_map = ScoreMap.from_probabilities(to_grid(HabitatTTA(enc, ep.query).p0, 24)).planner
    for revert in (True, False):
        eng = HabitatTTA(enc, ep.query, revert=revert)
        assert eng.update(samples, 120) is not None and eng.last_scores is not None
        eng.min_gain = 1e9  # the refit cannot pass now
        got = eng.update(samples, 140)
        last = eng.history[-1]
        if revert:
            assert got is not None and (last.reason, last.accepted, last.source) == (
                "reverted",
                True,
                "habitat",
            )
            np.testing.assert_array_equal(got, query_map)
            assert eng.last_scores is None and not eng.beta.any()
            assert eng.update(samples, 160) is None and eng.history[-1].reason == "not_better"  # once only
        else:
            assert got is None and (last.reason, last.accepted) == ("not_better", False)
            assert eng.last_scores is not None and eng.beta.any()
    onboard = make_engine(enc, ep.query, mode="onboard")  # the default's fallback, through the onboard mode
    onboard.min_gain = 1e9  # the step is never kept, so the fallback is asked every time
    assert onboard.update(samples, 120) is not None and onboard.history[-1].reason == "accepted"
    onboard.fallback.min_gain = 1e9
    back = onboard.update(samples, 140)
    assert [(h.source, h.reason) for h in onboard.history[-2:]] == [
        ("step", "not_better"),
        ("habitat", "reverted"),
    ]
    np.testing.assert_array_equal(back, query_map)


def test_the_perfect_sensor_steps_down_the_gradient_and_a_noisy_detector_by_sign():
    """Issue 13 rounds 5-6: the onboard mode's step takes the gradient's direction for the perfect
    sensor's counts and the reference sign step for confidence-weighted counts; other scopes step by
    Adam, and a bad direction is one clear error."""
    ep, enc, samples = _missed_habitat_samples()
    eng = make_engine(enc, ep.query, mode="onboard")
    assert (eng.direction, eng.noisy_direction) == (ONBOARD_DIRECTION, "sign") == ("gradient", "sign")
    eng.update(samples, 120)
    assert eng.engine.direction == "gradient"
    eng.update([(c, 0.7 * k) for c, k in samples], 120)
    assert eng.engine.direction == "sign"
    ref = make_engine(enc, ep.query, mode="reference", scope="head")
    assert OnboardTTA(ref, np.zeros(576)).direction == "sign"
    with pytest.raises(UserError, match="needs scope mlp"):
        OnboardTTA(ref, np.zeros(576), direction="gradient")
    with pytest.raises(UserError, match="unknown onboard TTA step direction"):
        OnboardTTA(eng.engine, np.zeros(576), noisy_direction="newton")


def test_the_default_onboard_engine_has_the_fallback_as_stated(encoder):
    fallback = make_engine(encoder, QUERY, mode="onboard", regions=REGIONS).fallback
    assert (fallback is not None) == HABITAT_FALLBACK
    assert fallback is None or fallback.revert == HABITAT_REVERT
    assert not make_engine(encoder, QUERY, mode="habitat").revert  # the habitat mode keeps its rule
    ref = make_engine(encoder, QUERY, mode="reference", regions=REGIONS)
    wrong = HabitatTTA(encoder, QUERY, regions=3)
    wrong.grid = 8
    with pytest.raises(UserError, match="habitat fallback is 8x8"):
        OnboardTTA(ref, np.zeros(16), fallback=wrong)


def test_a_rescaled_step_at_bf16_matches_the_engines_own_map(encoder):
    """The bf16 map (only the weights' change in bf16) of a rescaled step: at scale 1 the step's
    own map, at 2x the same as fp32's 2x map to bf16 rounding."""
    samples = [((0, 0), 0), ((0, 1), 0), ((1, 1), 2), ((0, 1), 0), ((2, 3), 0)]
    maps = {}
    for precision in ("fp32", "bf16"):
        eng = TTAEngine(encoder, QUERY, scope="mlp", lr_scale=3000, regions=REGIONS, precision=precision)
        eng.update(samples, 100)
        own = eng.last_scores.probabilities
        steps = [p.detach() - b for p, b in zip(eng.params, eng._base, strict=True)]
        np.testing.assert_allclose(rescaled_scores(eng, steps, 1.0).probabilities, own, atol=1e-6)
        maps[precision] = rescaled_scores(eng, steps, 2.0).probabilities
        maps[precision + "_moved"] = float(np.abs(maps[precision] - own).max())
    rounding = np.abs(maps["fp32"] - maps["bf16"]).max()
    assert rounding < 0.05 and maps["bf16_moved"] > 3 * rounding  # the 2x step is not the 1x map
    assert maps["bf16_moved"] == pytest.approx(maps["fp32_moved"], rel=0.2)


@pytest.mark.parametrize("mode", ["onboard", "reference", "habitat"])
def test_warm_up_takes_a_real_step_and_leaves_the_engine_as_it_was(mode):
    """TTAScheduler.warm_up's call before take-off: it runs the update's whole path (the onboard
    mode's zero-count call used to return before stepping, so the first in-flight update imported
    torch._dynamo and sympy in the worker), and afterwards every update is exactly a fresh
    engine's."""
    ep, enc, samples = _missed_habitat_samples()
    found = [c for c, k in samples if k == 1]
    kw = {"scope": "mlp"} if mode == "reference" else {}
    fresh, warmed = (make_engine(enc, ep.query, mode=mode, **kw) for _ in range(2))
    steps = []
    inner = warmed if isinstance(warmed, TTAEngine) else getattr(warmed, "engine", None)
    if inner is not None:
        real = inner.update
        inner.update = lambda s, t: (steps.append(len(s)), real(s, t))[1]
    warmed.warm_up(found[0])
    if inner is not None:
        assert steps == [1]  # the real step ran, on one detection
        inner.update = real
        assert all(bool((p == b).all()) for p, b in zip(inner.params, inner._base, strict=True))
    assert getattr(warmed, "history", []) == [] and warmed.last_scores is None
    for step in (40, 120):
        a, b = fresh.update(samples, step), warmed.update(samples, step)
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a, b)
    with pytest.raises(RuntimeError, match="before the first update"):
        warmed.warm_up(found[0])


def test_the_union_flight_rule_flies_the_kept_map_raised_to_the_query_and_keeps_the_estimate():
    """Issue 13 round 12 (FLIGHT_RULE "union"): an accepted map is the estimate; the planner gets
    max(estimate, query's map) in probability space, so a habitat the query saw is never lowered.
    Under "estimate" the planner flies the estimate itself (the same update, the same history)."""
    ep, enc, samples = _missed_habitat_samples()
    prior = enc.score_map(ep.query)
    maps = {}
    for flight in ("union", "estimate"):
        eng = make_engine(enc, ep.query, mode="onboard", habitat_fallback=False, flight=flight)
        np.testing.assert_array_equal(eng.estimate, prior.planner)  # the query's until a map is kept
        maps[flight] = (eng.update(samples, 120), eng.estimate, eng.last_scores, eng.history[-1])
    union, union_estimate, kept, record = maps["union"]
    flown, estimate, _, record_e = maps["estimate"]
    assert record.reason == record_e.reason == "accepted" and record.gain == record_e.gain
    np.testing.assert_array_equal(union_estimate, estimate)  # one estimate whatever is flown
    np.testing.assert_array_equal(flown, estimate)  # "estimate": the planner flies it
    np.testing.assert_array_equal(estimate, kept.planner)
    want = ScoreMap.from_probabilities(np.maximum(kept.probabilities, prior.probabilities)).planner
    np.testing.assert_allclose(union, want, atol=1e-12)


def test_a_revert_flies_and_estimates_the_query_under_the_union_rule():
    ep, enc, samples = _missed_habitat_samples()
    prior = enc.score_map(ep.query).planner
    eng = make_engine(enc, ep.query, mode="onboard", habitat_fallback=False)
    assert eng.flight == "union" and eng.update(samples, 120) is not None
    eng.min_gain, eng.revert_factor = 1e9, 1e9  # the next step fails and its kept map gives way
    again = eng.update(samples, 140)
    assert eng.history[-1].reason == "reverted"
    np.testing.assert_allclose(again, prior, atol=1e-6)
    np.testing.assert_array_equal(eng.estimate, again)
    assert eng.update([(c, 0) for c, _ in samples], 160) is None  # no detections: nothing changes
    np.testing.assert_array_equal(eng.estimate, again)


def test_the_fallbacks_kept_map_is_flown_as_a_union_too():
    ep, enc, samples = _missed_habitat_samples()
    prior = enc.score_map(ep.query)
    eng = make_engine(enc, ep.query, mode="onboard", habitat_fallback=True)
    eng.min_gain = 1e9  # the step keeps nothing: the habitat fit's map is the estimate
    got = eng.update(samples, 120)
    assert eng.history[-1].source == "habitat" and eng.fallback.last_scores is not None
    np.testing.assert_array_equal(eng.estimate, eng.fallback.last_scores.planner)
    want = np.maximum(eng.fallback.last_scores.probabilities, prior.probabilities)
    np.testing.assert_allclose(got, ScoreMap.from_probabilities(want).planner, atol=1e-12)
    # the habitat fit lowers the empty forest the query saw: the union keeps it, so it flies another map
    assert np.any(eng.fallback.last_scores.probabilities < prior.probabilities - 0.2)
    assert np.abs(got - eng.estimate).max() > 0.1


def test_new_map_of_pairs_the_flown_map_with_the_estimate(encoder):
    ref = make_engine(encoder, QUERY, mode="reference")
    m = np.eye(4)
    pair = new_map_of(ref, m)
    assert pair.flown is m and pair.estimate is m  # only the onboard mode flies another map
    eng = make_engine(encoder, QUERY, mode="onboard", habitat_fallback=False)
    assert new_map_of(eng, m).estimate is eng.estimate


def test_an_unknown_flight_rule_is_one_clear_error(encoder):
    with pytest.raises(UserError, match="flight rule 'greedy'.*union, estimate"):
        make_engine(encoder, QUERY, mode="onboard", flight="greedy")
