"""Measurement primitives of `searchtta profile` (no timing assertions: figures are not checked here)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from onboard.core.regions import Regions
from onboard.vision.preprocess import preprocess_rgb
from onboard.vision.profiling import (
    ReferenceUpdate,
    TorchTrunkEncoder,
    cosine_stats,
    peak_rss_mb,
    random_walk_samples,
    time_median,
)
from onboard.vision.tta import TTAEngine
from onboard.vision.vit import ClipVisionTransformer, init_weights

from .conftest import TINY_CONFIG


def test_random_walk_samples_are_a_valid_trajectory_with_the_asked_positives():
    samples = random_walk_samples(grid=24, steps=150, positives=4, seed=3)
    assert len(samples) == 151 and sum(c for _, c in samples) == 4 and samples[0][1] == 0
    cells = [c for c, _ in samples]
    moves = [(b[0] - a[0], b[1] - a[1]) for a, b in zip(cells, cells[1:], strict=False)]
    assert all(abs(dr) + abs(dc) == 1 for dr, dc in moves)
    assert all(m != (-n[0], -n[1]) for m, n in zip(moves[1:], moves, strict=False))  # no immediate reversal
    assert all(0 <= r < 24 and 0 <= c < 24 for r, c in cells)
    assert samples == random_walk_samples(grid=24, steps=150, positives=4, seed=3)
    with pytest.raises(ValueError):
        random_walk_samples(steps=3, positives=4)


def test_time_median_reports_every_run_and_the_median():
    calls = []
    t = time_median(lambda: calls.append(1), repeats=3, warmup=2)
    assert len(calls) == 5 and len(t.runs_s) == 3 and t.median_s == sorted(t.runs_s)[1]
    with pytest.raises(ValueError):
        time_median(lambda: None, repeats=0)
    assert peak_rss_mb() > 10


def test_cosine_stats():
    a = np.eye(3)
    assert cosine_stats(a, a) == pytest.approx((1.0, 1.0))
    lo, mean = cosine_stats(a, np.array([[1, 0, 0], [0, 1, 0], [0, 0, -1.0]]))
    assert lo == pytest.approx(-1.0) and mean == pytest.approx(1 / 3)


@pytest.fixture(scope="module")
def tiny_setup():
    torch.set_num_threads(1)
    model = init_weights(ClipVisionTransformer(TINY_CONFIG, split_block=1), seed=5).eval()
    rgb = np.random.default_rng(1).integers(0, 256, size=(64, 64, 3), dtype=np.uint8)
    query = np.random.default_rng(2).normal(size=TINY_CONFIG.projection_dim)
    labels = np.arange(TINY_CONFIG.num_patches) % 2
    return model, rgb, query, Regions(labels=labels, k=2)


def test_torch_trunk_encoder_matches_the_model(tiny_setup):
    model, rgb, query, _ = tiny_setup
    enc = TorchTrunkEncoder(model)
    enc.encode(rgb)
    with torch.no_grad():
        expected = model(torch.from_numpy(preprocess_rgb(rgb, TINY_CONFIG.image_size)))[0].numpy()
    np.testing.assert_allclose(enc.patch_embeddings(), expected, atol=1e-5)
    assert enc.trunk_tokens().shape == (1, TINY_CONFIG.num_tokens, TINY_CONFIG.hidden_size)
    assert enc.score_map(query).planner.shape == (TINY_CONFIG.grid, TINY_CONFIG.grid)


def test_reference_update_equals_the_full_scope_engine_and_resets_each_time(tiny_setup):
    """The reference procedure (all tokens) and the engine's full scope (visited queries only in the
    last block) are the same maths: same new map. Each update starts from the base weights."""
    model, rgb, query, regions = tiny_setup
    pixels = preprocess_rgb(rgb, TINY_CONFIG.image_size)
    samples = random_walk_samples(grid=TINY_CONFIG.grid, steps=12, positives=2, seed=0)
    engine_model = init_weights(ClipVisionTransformer(TINY_CONFIG, split_block=1), seed=5)
    enc = TorchTrunkEncoder(model)
    enc.encode(rgb)
    engine = TTAEngine(
        enc, query, scope="full", lr_scale=1000.0, full_model=engine_model, pixels=pixels, regions=regions
    )
    ref_model = init_weights(ClipVisionTransformer(TINY_CONFIG, split_block=1), seed=5)
    ref = ReferenceUpdate(ref_model, pixels, query, regions, lr_scale=1000.0)
    base = [p.detach().clone() for p in ref_model.parameters()]
    first = ref.update(samples, 100)
    np.testing.assert_allclose(first, engine.update(samples, 100), atol=1e-4)
    assert any(
        not torch.equal(p, b) for p, b in zip(ref_model.parameters(), base, strict=True)
    )  # it did adapt
    np.testing.assert_allclose(ref.update(samples, 100), first, atol=1e-6)  # reset, not cumulative
    ref.release()
    assert all(p.grad is None for p in ref_model.parameters())
