"""CLAP export sources: an audio-only ClapAudioModelWithProjection (the Search-TTA sound encoder),
the base model's feature-extractor settings, and pickles that are refused without running."""

from __future__ import annotations

import json

import pytest
import torch

from onboard.errors import UserError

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
    projection_dim=16,
)


@pytest.fixture(scope="module")
def audio_only(tmp_path_factory):
    torch.manual_seed(1)
    model = transformers.ClapAudioModelWithProjection(transformers.ClapAudioConfig(**AUDIO)).eval()
    folder = tmp_path_factory.mktemp("sound")
    model.save_pretrained(str(folder))
    return folder, model


class _Marker:
    path = ""

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_audio_only_model_exports_with_the_base_feature_extractor(audio_only, tmp_path):
    from export.clap import export_clap, load_clap
    from onboard.vision.query_bundle import load_query_bundle

    folder, model = audio_only
    loaded = load_clap(folder)
    assert type(loaded).__name__ == "ClapAudioModelWithProjection"
    for key, value in model.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[key], value)  # every weight from the file, none random
    base = tmp_path / "base"
    base.mkdir()
    transformers.ClapFeatureExtractor().to_json_file(str(base / "preprocessor_config.json"))
    result = export_clap(folder, tmp_path / "bundle", base=base)
    bundle = load_query_bundle(result.bundle_dir)
    assert bundle.kind == "sound" and bundle.embedding_dim == 16 and bundle.parity["min_cosine"] > 0.9999
    cfg = json.loads((base / "preprocessor_config.json").read_text())
    (base / "preprocessor_config.json").write_text(json.dumps({**cfg, "hop_length": 320}))
    with pytest.raises(
        UserError, match=r"preprocessor_config.json: hop_length is 320; the onboard features use 480"
    ):
        export_clap(folder, tmp_path / "bundle2", base=base)


def test_a_pickle_beyond_tensors_is_refused_in_one_line_and_never_runs(audio_only, tmp_path):
    from export.clap import load_clap

    folder, model = audio_only
    evil = tmp_path / "evil"
    evil.mkdir()
    (evil / "config.json").write_text((folder / "config.json").read_text())
    marker = _Marker()
    marker.path = str(tmp_path / "pwned")
    torch.save({**model.state_dict(), "x": marker}, evil / "pytorch_model.bin")
    with pytest.raises(UserError) as info:
        load_clap(evil)
    text = str(info.value)
    assert "refused: this pickle loads more than tensors (io.open)" in text
    assert "\n" not in text and "weights_only" not in text
    assert not (tmp_path / "pwned").exists()
    torch.save(model.state_dict(), evil / "pytorch_model.bin")  # a tensors-only .bin loads
    assert type(load_clap(evil)).__name__ == "ClapAudioModelWithProjection"


def test_missing_audio_weights_and_unknown_model_types_are_named(audio_only, tmp_path):
    from safetensors.torch import load_file, save_file

    from export.clap import load_clap

    folder, _ = audio_only
    part = tmp_path / "part"
    part.mkdir()
    (part / "config.json").write_text((folder / "config.json").read_text())
    state = load_file(str(folder / "model.safetensors"))
    save_file(
        {k: v for k, v in state.items() if not k.startswith("audio_projection.")},
        str(part / "model.safetensors"),
    )
    with pytest.raises(UserError, match=r"audio weights missing, e\.g\. audio_projection\."):
        load_clap(part)
    (part / "config.json").write_text(json.dumps({"model_type": "clip"}))
    with pytest.raises(UserError, match="model_type 'clip', expected 'clap' or 'clap_audio_model'"):
        load_clap(part)
