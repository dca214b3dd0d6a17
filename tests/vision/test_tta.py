import numpy as np
import pytest
import torch

from onboard.bench.synth_suite import _adapter, _tta_engine  # noqa: F401  (import check)
from onboard.core.regions import Regions
from onboard.errors import UserError
from onboard.vision.bundle import load_bundle
from onboard.vision.encoder import SatelliteEncoder
from onboard.vision.preprocess import preprocess_rgb
from onboard.vision.tta import TTAEngine


@pytest.fixture()
def encoder(tiny_bundle_dir):
    enc = SatelliteEncoder(load_bundle(tiny_bundle_dir), intra_op_threads=1)
    rng = np.random.default_rng(3)
    enc.encode(rng.integers(0, 255, size=(56, 56, 3), dtype=np.uint8))
    return enc


QUERY = np.random.default_rng(5).normal(size=16)
SAMPLES = [((0, 0), 0), ((0, 1), 0), ((1, 1), 2), ((0, 1), 0)]
REGIONS = Regions(np.array([0] * 8 + [1] * 8), 2)


def test_update_resets_to_base_between_updates(encoder):
    eng = TTAEngine(encoder, QUERY, lr_scale=3000, regions=REGIONS)
    base = [p.detach().clone() for p in eng.params]
    m1 = eng.update(SAMPLES, 100)
    changed = any(not torch.equal(p, b) for p, b in zip(eng.params, base, strict=True))
    m_other = eng.update([((3, 3), 1)], 100)
    m2 = eng.update(SAMPLES, 100)
    assert changed and np.allclose(m1, m2) and not np.allclose(m1, m_other)
    fresh = TTAEngine(encoder, QUERY, lr_scale=3000, regions=REGIONS).update(SAMPLES, 100)
    assert np.allclose(m1, fresh)


def test_positive_raises_its_cell(encoder):
    eng = TTAEngine(encoder, QUERY, lr_scale=3000, regions=REGIONS)
    before = eng.scores().detach().numpy().reshape(4, 4)
    eng.update([((2, 2), 3)], 300)
    after = eng.last_scores.probabilities
    assert after[2, 2] > before[2, 2]


def test_subset_tokens_give_the_same_gradient_as_all(encoder):
    eng = TTAEngine(encoder, QUERY, regions=REGIONS)
    idx = torch.tensor([1, 5, 6])
    g_sub = torch.autograd.grad(eng.scores(idx).sum(), eng.params)
    g_all = torch.autograd.grad(eng.scores()[idx].sum(), eng.params)
    for a, b in zip(g_sub, g_all, strict=True):
        assert torch.allclose(a, b, atol=1e-6)


def test_scopes_agree_on_a_one_block_head(encoder, tiny_vit):
    head = TTAEngine(encoder, QUERY, scope="head", lr_scale=3000, regions=REGIONS)
    last = TTAEngine(encoder, QUERY, scope="last-k", last_k=1, lr_scale=3000, regions=REGIONS)
    assert np.allclose(head.update(SAMPLES, 50), last.update(SAMPLES, 50), atol=1e-5)
    pixels = preprocess_rgb(np.random.default_rng(3).integers(0, 255, size=(56, 56, 3), dtype=np.uint8), 56)
    import copy

    full = TTAEngine(
        encoder,
        QUERY,
        scope="full",
        full_model=copy.deepcopy(tiny_vit),
        pixels=pixels,
        lr_scale=3000,
        regions=REGIONS,
    )
    full.update(SAMPLES, 50)
    assert full.last_loss == pytest.approx(head.last_loss, rel=1e-4)  # same forward at the base weights
    assert len(full.params) > len(head.params)


def test_bad_inputs(encoder):
    with pytest.raises(UserError):
        TTAEngine(encoder, QUERY, scope="nope")
    with pytest.raises(UserError):
        TTAEngine(encoder, np.zeros(16))
    with pytest.raises(UserError):
        TTAEngine(encoder, QUERY, scope="full")
    eng = TTAEngine(encoder, QUERY, regions=REGIONS)
    with pytest.raises(ValueError):
        eng.update([], 3)


def test_shipped_model_learns_the_habitat_the_query_missed():
    """SynthAVS out-domain: Passer hortulanus lives in urban + cropland, its query shows the town.
    Detections in fields and empty forest visits must raise cropland and bring the map nearer
    the ground truth (the shipped compact model, default head scope and learning rate)."""
    import cv2

    from onboard.bench.synth_suite import default_model_dir
    from onboard.core.grid import nearest_cell
    from onboard.core.metrics import rmse
    from onboard.sim.synthavs import CLASS_NAMES, generate_episode

    ep = generate_episode("out", 3)
    assert ep.species.name == "Passer hortulanus"
    enc = SatelliteEncoder(load_bundle(default_model_dir()), intra_op_threads=1)
    enc.encode(ep.tile)
    prior = enc.score_map(ep.query).planner
    cells = cv2.resize(ep.landcover, (24, 24), interpolation=cv2.INTER_NEAREST)
    crop, forest = cells == CLASS_NAMES.index("cropland"), cells == CLASS_NAMES.index("forest")
    hits = {tuple(nearest_cell(*t)) for t in ep.targets}
    found = [c for c in hits if crop[c]][:3]
    empty = [tuple(c) for c in np.argwhere(forest | crop) if tuple(c) not in hits][:60]
    assert len(found) == 3
    adapted = TTAEngine(enc, ep.query).update([(c, 0) for c in empty] + [(c, 1) for c in found], 120)
    assert adapted[crop].mean() > prior[crop].mean() + 0.05
    assert adapted[forest].mean() < adapted[crop].mean()
    assert rmse(adapted, ep.gt_map) < rmse(prior, ep.gt_map) - 0.02


def test_lr_scale_comes_from_the_bundle_else_the_reference(encoder):
    from types import SimpleNamespace

    from onboard.bench.synth_suite import default_model_dir
    from onboard.vision.tta import COMPACT_LR_SCALE, REFERENCE_LR_SCALE, bundle_lr_scale

    shipped = SatelliteEncoder(load_bundle(default_model_dir()), intra_op_threads=1)
    assert {s: bundle_lr_scale(shipped, s) for s in COMPACT_LR_SCALE} == COMPACT_LR_SCALE
    # A bundle that states nothing (an exported Search-TTA encoder) adapts at the reference lr.
    assert TTAEngine(encoder, QUERY, regions=REGIONS).lr_scale == REFERENCE_LR_SCALE == 1.0
    assert TTAEngine(encoder, QUERY, lr_scale=5.0, regions=REGIONS).lr_scale == 5.0
    bad = SimpleNamespace(
        bundle=SimpleNamespace(manifest=SimpleNamespace(extra={"tta_lr_scale": {"head": "x"}}))
    )
    with pytest.raises(UserError, match="tta_lr_scale.head must be a number"):
        bundle_lr_scale(bad, "head")
