"""SatelliteEncoder on a tiny exported bundle, against the torch model; and the fake."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from onboard.core.scoremap import ScoreMap, map_is_valid
from onboard.errors import UserError
from onboard.vision.bundle import load_bundle
from onboard.vision.encoder import SatelliteEncoder
from onboard.vision.preprocess import preprocess_rgb
from tests.fakes.encoder import FakeEncoder


@pytest.fixture(scope="module")
def rgb():
    return np.random.default_rng(3).integers(0, 256, (120, 100, 3), dtype=np.uint8)


@pytest.mark.parametrize("head_runtime", ["onnx", "torch"])
def test_encoder_matches_torch_model(tiny_bundle_dir, tiny_vit, rgb, head_runtime):
    enc = SatelliteEncoder(load_bundle(tiny_bundle_dir), intra_op_threads=1, head_runtime=head_runtime)
    enc.encode(rgb)
    with torch.no_grad():
        want = tiny_vit(torch.from_numpy(preprocess_rgb(rgb, 56)))[0].numpy()
    np.testing.assert_allclose(enc.patch_embeddings(), want, atol=1e-5)
    query = np.random.default_rng(4).normal(size=16)
    sm = enc.score_map(query)
    ref = ScoreMap.from_embeddings(want, query, grid=4)
    np.testing.assert_allclose(sm.probabilities, ref.probabilities, atol=1e-5)
    assert sm.planner.shape == (4, 4) and map_is_valid(sm.planner)


def test_torch_head_for_tta_is_a_fresh_copy(tiny_bundle_dir, rgb):
    enc = SatelliteEncoder(load_bundle(tiny_bundle_dir), intra_op_threads=1)
    enc.encode(rgb)
    assert tuple(enc.trunk_tokens().shape) == (1, 17, 32)
    head = enc.build_torch_head()
    np.testing.assert_allclose(enc.patch_embeddings_with(head), enc.patch_embeddings(), atol=1e-5)
    with torch.no_grad():
        head.visual_projection.weight.mul_(-1.0)
    np.testing.assert_allclose(enc.patch_embeddings_with(head), -enc.patch_embeddings(), atol=1e-5)
    fresh = enc.build_torch_head()  # base weights untouched by the adaptation above
    np.testing.assert_allclose(enc.patch_embeddings_with(fresh), enc.patch_embeddings(), atol=1e-5)
    # subset of queries (visited patches) through the torch head
    sub = fresh(enc.trunk_tokens(), query_index=torch.tensor([0, 5]))
    np.testing.assert_allclose(sub[0].detach().numpy(), enc.patch_embeddings()[[0, 5]], atol=1e-5)


def test_encoder_errors(tiny_bundle_dir, rgb):
    bundle = load_bundle(tiny_bundle_dir)
    with pytest.raises(UserError, match="not available"):
        SatelliteEncoder(bundle, providers=("NoSuchExecutionProvider",))
    with pytest.raises(UserError, match="no trunk file in int8"):
        SatelliteEncoder(bundle, precision="int8")
    with pytest.raises(UserError, match="head_runtime"):
        SatelliteEncoder(bundle, head_runtime="tensorrt")
    enc = SatelliteEncoder(bundle, intra_op_threads=1)
    with pytest.raises(RuntimeError, match="encode"):
        enc.patch_embeddings()
    with pytest.raises(UserError, match="uint8"):
        enc.encode(rgb.astype(np.float32))
    enc.encode(rgb)
    with pytest.raises(UserError, match="16 finite values"):
        enc.score_map(np.ones(8))
    with pytest.raises(UserError, match="16 finite values"):
        enc.score_map(np.full(16, np.nan))


def test_fake_encoder_is_deterministic_and_query_peaks_at_its_cell():
    rgb = np.zeros((240, 240, 3), np.uint8)
    rgb[:120] = (200, 30, 30)
    rgb[120:] = (20, 160, 40)
    a, b = FakeEncoder(seed=1), FakeEncoder(seed=1)
    a.encode(rgb)
    b.encode(rgb)
    np.testing.assert_array_equal(a.patch_embeddings(), b.patch_embeddings())
    assert a.patch_embeddings().shape == (576, 16)
    target = 20 * 24 + 5  # a cell in the green half
    sm = a.score_map(a.patch_embeddings()[target])
    assert map_is_valid(sm.planner)
    assert sm.probabilities.reshape(-1)[target] == sm.probabilities.max()
    assert sm.planner[12:].mean() > sm.planner[:12].mean()  # the green half is similar to the query
    with pytest.raises(UserError):
        a.encode(np.zeros((10, 10), np.uint8))
