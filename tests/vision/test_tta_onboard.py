"""The onboard and habitat TTA modes (onboard/vision/tta_onboard.py) and make_engine."""

import numpy as np
import pytest

from onboard.bench.synth_suite import default_model_dir
from onboard.core.metrics import rmse
from onboard.core.regions import Regions
from onboard.errors import UserError
from onboard.vision.bundle import load_bundle
from onboard.vision.encoder import SatelliteEncoder
from onboard.vision.tta import TTAEngine
from onboard.vision.tta_onboard import HabitatTTA, OnboardTTA, make_engine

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
    ep, enc = _shipped()
    cells, hits, names = _cells(ep)
    crop, forest = cells == names.index("cropland"), cells == names.index("forest")
    found = [c for c in hits if crop[c]][:6]
    empty = [tuple(c) for c in np.argwhere(forest | crop) if tuple(c) not in hits][:60]
    samples = [(c, 0) for c in empty] + [(c, 1) for c in found]
    reference = make_engine(enc, ep.query, mode="reference", scope="mlp").update(samples, 120)
    onboard = make_engine(enc, ep.query, mode="onboard")
    kept = onboard.update(samples, 120)
    assert kept is not None and onboard.history[-1].accepted and onboard.history[-1].gain >= 1.0
    np.testing.assert_allclose(kept, reference)
    strict = make_engine(enc, ep.query, mode="onboard")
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
