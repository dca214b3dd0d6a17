"""BioCLIP export (ONNX image + text towers, BPE vocab) and the runtime query encoders, on a small
random open_clip-keyed model and a small BPE vocabulary."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest
import torch

from export.bioclip import VOCAB_NAME, export_bioclip
from export.bioclip_model import OpenClipConfig, OpenClipModel, save_open_clip
from onboard.cli import main
from onboard.errors import UserError
from onboard.vision.query_bundle import load_query_bundle
from onboard.vision.query_clip import ImageQueryEncoder, TextQueryEncoder, preprocess_query_image
from onboard.vision.query_tokenizer import ClipTokenizer

MERGES = ["a n", "i m", "an im", "c o", "co r", "v u", "vu s</w>", "cor vus</w>", "a l", "al ia</w>"]
CONFIG = OpenClipConfig(
    embed_dim=16,
    image_size=32,
    patch_size=8,
    vision_width=32,
    vision_layers=1,
    vision_head_width=16,
    context_length=16,
    vocab_size=512 + len(MERGES) + 2,
    text_width=24,
    text_heads=2,
    text_layers=1,
)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("bioclip")
    (root / "vocab.txt").write_text("#version: test\n" + "\n".join(MERGES) + "\n")
    torch.manual_seed(0)
    model = OpenClipModel(CONFIG).eval()
    src = save_open_clip(model.state_dict(), CONFIG, root / "src", name="open_clip_pytorch_model.bin")
    result = export_bioclip(src, root / "bundle", vocab=root / "vocab.txt")
    return model, result, root


def test_export_parity_manifest_and_vocab(exported):
    _, result, root = exported
    assert len(result.parity) == 6 and min(p["cosine"] for p in result.parity) > 0.9999
    bundle = load_query_bundle(result.bundle_dir)
    assert bundle.kind == "image+text" and bundle.embedding_dim == 16
    assert {"image_encoder", "text_encoder", "tokenizer_vocab", "parity_report"} <= set(bundle.files)
    copied = ClipTokenizer.from_vocab(bundle.path("tokenizer_vocab"))
    assert copied.bpe_ranks == ClipTokenizer.from_vocab(root / "vocab.txt").bpe_ranks
    assert bundle.preprocessing["crop"] == 32 and bundle.preprocessing["context_length"] == 16


def test_runtime_encoders_match_the_torch_model(exported, tmp_path):
    model, result, _ = exported
    bundle = load_query_bundle(result.bundle_dir)
    rgb = np.random.default_rng(3).integers(0, 256, size=(50, 70, 3), dtype=np.uint8)
    text = "Animalia Corvus corvus"
    with torch.no_grad():
        ref_img = model.encode_image(torch.from_numpy(preprocess_query_image(rgb, 36, 32)))[0].numpy()
        tokens = ClipTokenizer.from_vocab(bundle.path("tokenizer_vocab"), 16)(text)
        ref_txt = model.encode_text(torch.from_numpy(tokens[None]))[0].numpy()
    img = ImageQueryEncoder(bundle).embed(rgb)
    txt = TextQueryEncoder(bundle).embed(text)
    assert float(img @ ref_img) / np.linalg.norm(ref_img) > 0.9999
    assert float(txt @ ref_txt) / np.linalg.norm(ref_txt) > 0.9999
    cv2.imwrite(str(tmp_path / "q.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert (
        main(
            [
                "export",
                "query-embed",
                str(result.bundle_dir),
                str(tmp_path / "q.png"),
                "--out",
                str(tmp_path / "i.npy"),
            ]
        )
        == 0
    )
    np.testing.assert_allclose(np.load(tmp_path / "i.npy"), img, atol=1e-6)
    assert (
        main(
            [
                "export",
                "query-embed",
                str(result.bundle_dir),
                text,
                "--text",
                "--out",
                str(tmp_path / "t.npy"),
            ]
        )
        == 0
    )
    np.testing.assert_allclose(np.load(tmp_path / "t.npy"), txt, atol=1e-6)


def test_preprocess_resizes_the_shorter_side_and_centre_crops():
    rgb = np.zeros((100, 300, 3), dtype=np.uint8)
    rgb[:, 140:160] = 255  # a bright vertical band in the middle survives the centre crop
    px = preprocess_query_image(rgb)
    assert px.shape == (1, 3, 224, 224) and px.dtype == np.float32
    assert px[0, 0, :, 112].mean() > px[0, 0, :, 0].mean() + 1
    with pytest.raises(UserError, match="RGB uint8"):
        preprocess_query_image(rgb.astype(np.float32))


def test_errors_tampering_wrong_vocab_and_non_empty_output(exported, tmp_path, capsys):
    _, result, root = exported
    copy = tmp_path / "copy"
    shutil.copytree(result.bundle_dir, copy)
    (copy / VOCAB_NAME).write_text((copy / VOCAB_NAME).read_text() + "x y\n")
    with pytest.raises(UserError, match=r"bpe_simple_vocab_16e6\.txt has \d+ bytes, manifest says \d+"):
        load_query_bundle(copy)
    (tmp_path / "short.txt").write_text("#v\na n\n")
    with pytest.raises(UserError, match="the model's vocab_size is 524"):
        export_bioclip(root / "src", tmp_path / "out", vocab=tmp_path / "short.txt")
    with pytest.raises(UserError, match="not empty"):
        export_bioclip(root / "src", result.bundle_dir, vocab=root / "vocab.txt")
    assert (
        main(["export", "query-embed", str(result.bundle_dir), "x.wav", "--out", str(tmp_path / "o.npy")])
        == 2
    )
    assert "x.wav: cannot be decoded as an image" in capsys.readouterr().err
