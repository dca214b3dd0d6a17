"""CLAP audio tower export against a randomly initialised transformers ClapModel (small config)."""

from __future__ import annotations

import wave

import numpy as np
import pytest
import torch

from onboard.cli import main
from onboard.errors import UserError
from onboard.vision.query_bundle import load_query_bundle

transformers = pytest.importorskip("transformers")

AUDIO = dict(
    depths=[1, 1],
    num_attention_heads=[2, 2],
    hidden_size=32,
    patch_embeds_hidden_size=16,
    window_size=8,
    spec_size=256,
    num_mel_bins=64,
    enable_fusion=True,
    fusion_type="aff_2d",
    patch_stride=[4, 4],
    projection_hidden_size=32,
)
TEXT = dict(
    vocab_size=99,
    hidden_size=32,
    num_hidden_layers=1,
    num_attention_heads=2,
    intermediate_size=37,
    max_position_embeddings=64,
    projection_hidden_size=32,
)


def _clap_dir(root, fusion=True):
    torch.manual_seed(0)
    cfg = transformers.ClapConfig(
        text_config=TEXT, audio_config={**AUDIO, "enable_fusion": fusion}, projection_dim=16
    )
    model = transformers.ClapModel(cfg).eval()
    model.save_pretrained(str(root))
    return root, model


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from export.clap import export_clap

    src, model = _clap_dir(tmp_path_factory.mktemp("clap_hf"))
    out = tmp_path_factory.mktemp("q") / "clap"
    result = export_clap(src, out)
    return src, model, result


def test_export_parity_and_manifest(exported):
    src, _, result = exported
    assert len(result.parity) == 3 and min(p["cosine"] for p in result.parity) > 0.9999
    bundle = load_query_bundle(result.bundle_dir)
    assert bundle.kind == "sound" and bundle.embedding_dim == 16
    assert bundle.path("audio_encoder").name == "audio_encoder.onnx"
    assert bundle.preprocessing["sample_rate"] == 48_000 and bundle.parity["min_cosine"] > 0.9999


def test_query_embed_cli_matches_transformers(exported, tmp_path):
    _, model, result = exported
    t = np.arange(48_000 * 2) / 48_000
    x = 0.3 * np.sin(2 * np.pi * 440 * t)
    pcm = (x * 32767).astype("<i2")
    with wave.open(str(tmp_path / "q.wav"), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(48_000)
        w.writeframes(pcm.tobytes())
    assert (
        main(
            [
                "export",
                "query-embed",
                str(result.bundle_dir),
                str(tmp_path / "q.wav"),
                "--out",
                str(tmp_path / "q.npy"),
            ]
        )
        == 0
    )
    ours = np.load(tmp_path / "q.npy")
    feats = transformers.ClapFeatureExtractor()(pcm / 32768.0, sampling_rate=48_000, return_tensors="pt")
    with torch.no_grad():
        ref = model.get_audio_features(**feats)
    ref = getattr(ref, "pooler_output", ref)[0].numpy()
    assert ours.shape == (16,) and ours.dtype == np.float32
    assert float(ours @ (ref / np.linalg.norm(ref))) > 0.9999


def test_query_embed_refuses_other_sample_rates(exported, tmp_path, capsys):
    _, _, result = exported
    with wave.open(str(tmp_path / "q.wav"), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(16_000)
        w.writeframes(np.zeros(1600, "<i2").tobytes())
    assert (
        main(
            [
                "export",
                "query-embed",
                str(result.bundle_dir),
                str(tmp_path / "q.wav"),
                "--out",
                str(tmp_path / "o.npy"),
            ]
        )
        == 2
    )
    assert "sample rate 16000 Hz, CLAP needs 48000 Hz" in capsys.readouterr().err


def test_tampered_bundle_file_fails_with_a_clear_error(exported, tmp_path):
    import shutil

    _, _, result = exported
    copy = tmp_path / "copy"
    shutil.copytree(result.bundle_dir, copy)
    with open(copy / "audio_encoder.onnx", "r+b") as f:  # one flipped byte: same size, other sha256
        f.seek(100)
        byte = f.read(1)
        f.seek(100)
        f.write(bytes([byte[0] ^ 0xFF]))
    with pytest.raises(
        UserError, match=r"sha256 mismatch for audio_encoder\.onnx \(corrupt or modified file\)"
    ):
        load_query_bundle(copy)


def test_export_refuses_unfused_models_and_non_empty_output(tmp_path, exported):
    from export.clap import export_clap

    src, _ = _clap_dir(tmp_path / "unfused", fusion=False)
    with pytest.raises(UserError, match="enable_fusion is false"):
        export_clap(src, tmp_path / "out")
    with pytest.raises(UserError, match="not empty"):
        export_clap(exported[0], exported[2].bundle_dir)
    with pytest.raises(UserError, match="not an HF ClapModel directory"):
        export_clap(tmp_path / "nowhere", tmp_path / "out2")
