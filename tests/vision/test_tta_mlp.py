"""The fast TTA scope `mlp`: last block's attention frozen and cached, LN2 + MLP + projection adapted."""

import numpy as np
import pytest
import torch

from onboard.core.regions import Regions
from onboard.device_profile import TTA_PRECISIONS, TTA_SCOPES
from onboard.vision.bundle import load_bundle
from onboard.vision.encoder import SatelliteEncoder
from onboard.vision.tta import PRECISIONS, SCOPES, TTAEngine

QUERY = np.random.default_rng(5).normal(size=16)
SAMPLES = [((0, 0), 0), ((0, 1), 0), ((1, 1), 2), ((0, 1), 0), ((2, 3), 0)]
REGIONS = Regions(np.array([0] * 8 + [1] * 8), 2)


@pytest.fixture()
def encoder(tiny_bundle_dir):
    enc = SatelliteEncoder(load_bundle(tiny_bundle_dir), intra_op_threads=1)
    enc.encode(np.random.default_rng(3).integers(0, 255, size=(56, 56, 3), dtype=np.uint8))
    return enc


def _named(engine: TTAEngine) -> dict[str, torch.Tensor]:
    ids = {id(p) for p in engine.params}
    return {k: p.detach().clone() for k, p in engine.model.named_parameters() if id(p) in ids}


def test_profile_scopes_are_the_engine_scopes():
    assert TTA_SCOPES == SCOPES and "mlp" in SCOPES and TTA_PRECISIONS == PRECISIONS


def test_adapts_only_ln2_mlp_and_projection(encoder):
    eng = TTAEngine(encoder, QUERY, scope="mlp", lr_scale=3000, regions=REGIONS)
    names = set(_named(eng))
    last = "vision_model.encoder.layers.1."
    assert names == {
        f"{last}layer_norm2.weight",
        f"{last}layer_norm2.bias",
        f"{last}mlp.fc1.weight",
        f"{last}mlp.fc1.bias",
        f"{last}mlp.fc2.weight",
        f"{last}mlp.fc2.bias",
        "visual_projection.weight",
    }


def test_base_map_is_the_encoders(encoder):
    eng = TTAEngine(encoder, QUERY, scope="mlp", regions=REGIONS)
    with torch.no_grad():
        emb = eng._forward(None).numpy()
    assert np.allclose(emb, encoder.patch_embeddings(), atol=1e-5)


def test_step_equals_the_head_scopes_step_on_the_same_parameters(encoder):
    """Attention does not depend on LN2/MLP/projection, so the gradient and the one Adam step of
    those parameters are the head scope's; the head scope also moves the attention."""
    mlp = TTAEngine(encoder, QUERY, scope="mlp", lr_scale=3000, regions=REGIONS)
    head = TTAEngine(encoder, QUERY, scope="head", lr_scale=3000, regions=REGIONS)
    mlp.update(SAMPLES, 100)
    head.update(SAMPLES, 100)
    assert mlp.last_loss == pytest.approx(head.last_loss, rel=1e-6)
    moved_mlp, moved_head = _named(mlp), _named(head)
    for key, value in moved_mlp.items():
        assert torch.allclose(value, moved_head[key], atol=1e-6), key
    assert len(moved_head) > len(moved_mlp)


def test_new_map_is_the_adapted_model_with_base_attention(encoder):
    eng = TTAEngine(encoder, QUERY, scope="mlp", lr_scale=3000, regions=REGIONS)
    base = eng.scores().detach().numpy()
    eng.update(SAMPLES, 100)
    with torch.no_grad():  # full recomputation: every token through the (adapted) head
        emb = eng.model(encoder.trunk_tokens())[0]
        probs = torch.sigmoid(eng.logit_scale * (emb @ eng.query)).numpy()
    assert np.allclose(eng.scores().detach().numpy(), probs, atol=1e-6)
    assert not np.allclose(probs, base, atol=1e-4)


def test_resets_between_updates_and_positive_raises_its_cell(encoder):
    eng = TTAEngine(encoder, QUERY, scope="mlp", lr_scale=3000, regions=REGIONS)
    before = eng.scores().detach().numpy().reshape(4, 4)
    m1 = eng.update(SAMPLES, 100)
    eng.update([((2, 2), 3)], 300)
    assert eng.scores().detach().numpy().reshape(4, 4)[2, 2] > before[2, 2]
    assert np.allclose(eng.update(SAMPLES, 100), m1)


def test_first_adam_step_is_torchs():
    from onboard.vision.tta import first_adam_step

    gen = torch.Generator().manual_seed(0)
    ours = [torch.randn(5, 7, generator=gen), torch.randn(3, generator=gen)]
    ours[1][0] = 0.0  # a zero gradient entry: no move either way
    theirs = [t.clone().requires_grad_(True) for t in ours]
    grads = [torch.randn(t.shape, generator=gen) for t in ours]
    grads[1][0] = 0.0
    for t, g in zip(ours, grads, strict=True):
        t.grad = g.clone()
    for t, g in zip(theirs, grads, strict=True):
        t.grad = g.clone()
    opt = torch.optim.Adam(theirs, lr=3e-3)
    opt.step()
    first_adam_step(ours, 3e-3)
    for a, b in zip(ours, theirs, strict=True):
        assert torch.allclose(a, b.detach(), atol=1e-7, rtol=1e-6)
    assert all(t.grad is None for t in ours)


def test_gradient_step_has_the_sign_steps_length_and_the_gradients_direction():
    from onboard.vision.tta import first_adam_step, gradient_step

    gen = torch.Generator().manual_seed(1)
    grads = [torch.randn(5, 7, generator=gen) * 10, torch.randn(3, generator=gen) * 1e-3]
    grads[0][0, 0] = 50.0  # one weight explains most: it moves most
    signed, steep = ([torch.zeros(g.shape) for g in grads] for _ in range(2))
    for ts in (signed, steep):
        for t, g in zip(ts, grads, strict=True):
            t.grad = g.clone()
    a, b = first_adam_step(signed, 3e-3), gradient_step(steep, 3e-3)
    for s_, g_, g in zip(a, b, grads, strict=True):
        assert s_ is not None and g_ is not None
        assert float(g_.norm()) == pytest.approx(float(s_.norm()), rel=1e-4)  # lr * sqrt(n) per tensor
        cos = float((g_ * -g).sum() / (g_.norm() * g.norm()))
        assert cos == pytest.approx(1.0, abs=1e-6)  # straight down the gradient
    assert float(b[0].abs().max()) > 3 * float(a[0].abs().max())  # not every weight alike
    assert all(t.grad is None for t in steep)


def test_the_step_direction_is_checked(encoder):
    assert TTAEngine(encoder, QUERY, scope="mlp", regions=REGIONS).direction == "sign"  # the reference
    with pytest.raises(Exception, match="direction"):
        TTAEngine(encoder, QUERY, scope="mlp", regions=REGIONS, direction="newton")
    with pytest.raises(Exception, match="only for scope mlp"):
        TTAEngine(encoder, QUERY, scope="head", regions=REGIONS, direction="gradient")
    signed = TTAEngine(encoder, QUERY, scope="mlp", lr_scale=3000, regions=REGIONS)
    steep = TTAEngine(encoder, QUERY, scope="mlp", lr_scale=3000, regions=REGIONS, direction="gradient")
    signed.update(SAMPLES, 100), steep.update(SAMPLES, 100)
    for a, b in zip(signed.last_step(), steep.last_step(), strict=True):
        assert float(a.norm()) == pytest.approx(float(b.norm()), rel=1e-4) and not torch.allclose(a, b)


def test_bf16_map_is_close_to_fp32_and_the_step_is_the_same(encoder):
    f32 = TTAEngine(encoder, QUERY, scope="mlp", lr_scale=3000, regions=REGIONS)
    b16 = TTAEngine(encoder, QUERY, scope="mlp", lr_scale=3000, regions=REGIONS, precision="bf16")
    m32, m16 = f32.update(SAMPLES, 100), b16.update(SAMPLES, 100)
    for a, b in zip(f32.params, b16.params, strict=True):  # the loss pass is fp32 in both
        assert torch.equal(a, b)
    assert np.abs(m32 - m16).max() < 0.05 and not np.array_equal(m32, m16)
    with pytest.raises(Exception, match="precision"):
        TTAEngine(encoder, QUERY, scope="mlp", regions=REGIONS, precision="fp16")
    assert TTAEngine(encoder, QUERY, scope="head", regions=REGIONS, precision="bf16").precision == "fp32"


def test_bf16_map_keeps_a_reference_lr_adaptation(encoder):
    """At the reference lr the weights move by ~1e-5: the bf16 map must still show the fp32 change
    (only the change is rounded), where a bf16 forward of the adapted weights rounds it away."""
    f32 = TTAEngine(encoder, QUERY, scope="mlp", lr_scale=1.0, regions=REGIONS)
    b16 = TTAEngine(encoder, QUERY, scope="mlp", lr_scale=1.0, regions=REGIONS, precision="bf16")
    base = f32.map_scores().clone()
    assert torch.allclose(b16.map_scores(), base, atol=1e-6)  # no change: exactly the cached base
    f32.update(SAMPLES, 500)
    b16.update(SAMPLES, 500)
    d32, d16 = f32.map_scores() - base, b16.map_scores() - base
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        naive = torch.sigmoid(f32.logit_scale * (f32._forward(None).float() @ f32.query)) - base
    err, naive_err = float((d16 - d32).abs().max()), float((naive - d32).abs().max())
    assert float(d32.abs().max()) > 0 and err < 0.05 * float(d32.abs().max()) and err < naive_err / 10
