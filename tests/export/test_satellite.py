"""Export of a HF-format CLIP vision model to a bundle: ONNX trunk+head parity with torch and HF."""

from __future__ import annotations

import json

import numpy as np
import onnxruntime as ort
import pytest
import torch

from export.satellite import export_bundle
from onboard.errors import UserError
from onboard.vision.bundle import HEAD_INPUT, TRUNK_INPUT, load_bundle
from onboard.vision.checkpoint import load_hf_directory
from onboard.vision.preprocess import preprocess_rgb

transformers = pytest.importorskip("transformers")

from tests.vision.hf_reference import TINY  # noqa: E402  (after the importorskip)


@pytest.fixture(scope="module")
def hf_model_dir(tmp_path_factory):
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = transformers.CLIPVisionModelWithProjection(transformers.CLIPVisionConfig(**TINY)).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    path = tmp_path_factory.mktemp("hf")
    model.save_pretrained(path)
    return path, model


@pytest.fixture(scope="module")
def exported(hf_model_dir, tmp_path_factory):
    path, _ = hf_model_dir
    out = tmp_path_factory.mktemp("out") / "bundle"
    result = export_bundle(load_hf_directory(path), out, split_block=2, name="tiny-hf", parity_image_count=2)
    return out, result


def _session(path):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def test_onnx_trunk_and_head_match_hf(exported, hf_model_dir):
    out, _ = exported
    _, hf = hf_model_dir
    bundle = load_bundle(out)
    rgb = np.random.default_rng(5).integers(0, 256, (90, 70, 3), dtype=np.uint8)
    pixels = preprocess_rgb(rgb, 56)
    tokens = _session(bundle.path("trunk")).run(None, {TRUNK_INPUT: pixels})[0]
    assert tokens.shape == (1, 17, 32)
    got = _session(bundle.path("head")).run(None, {HEAD_INPUT: tokens})[0]
    with torch.no_grad():
        hidden = hf.vision_model(pixel_values=torch.from_numpy(pixels)).last_hidden_state
        want = torch.nn.functional.normalize(hf.visual_projection(hidden), dim=-1)[:, 1:].numpy()
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_onnx_batch_axis_is_dynamic(exported):
    out, _ = exported
    bundle = load_bundle(out)
    pixels = np.random.default_rng(1).normal(size=(3, 3, 56, 56)).astype(np.float32)
    tokens = _session(bundle.path("trunk")).run(None, {TRUNK_INPUT: pixels})[0]
    assert _session(bundle.path("head")).run(None, {HEAD_INPUT: tokens})[0].shape == (3, 16, 16)


def test_every_variant_is_listed_verified_and_reported(exported):
    out, result = exported
    bundle = load_bundle(out)
    kept = [p for p in ("int8", "fp16") if p not in result.dropped]
    assert sorted(bundle.precisions("trunk")) == sorted(["fp32", *kept])
    report = json.loads(bundle.path("parity_report").read_text())
    variants = {v["variant"]: v for v in report["variants"]}
    assert set(variants) == {
        f"trunk {p} + head {h}" for p in ("fp32", "int8", "fp16") for h in (f"onnx-{p}", "torch-fp32")
    }
    fp32 = variants["trunk fp32 + head onnx-fp32"]
    assert fp32["max_abs_diff"] < 1e-5 and fp32["min_cosine"] > 0.99999 and fp32["score_map_rmse"] < 1e-4
    for p in kept:  # quantised variants: close, but not bit-identical (so the measurement is real)
        v = variants[f"trunk {p} + head onnx-{p}"]
        assert v["ok"] and 0 < v["max_abs_diff"] < 0.05
    head = bundle.head_state_dict()
    assert sorted({k.split(".")[3] for k in head if ".layers." in k}) == ["2"]


def test_export_refuses_non_empty_dir_and_bad_queries(exported, tmp_path, hf_model_dir):
    out, _ = exported
    model = load_hf_directory(hf_model_dir[0])
    with pytest.raises(UserError, match="not empty"):
        export_bundle(model, out)
    with pytest.raises(UserError, match="query embedding 'q'"):
        export_bundle(model, tmp_path / "x", int8=False, fp16=False, query_embeddings={"q": np.ones(3)})
    with pytest.raises(UserError, match="split_block"):
        export_bundle(model, tmp_path / "y", split_block=3)
