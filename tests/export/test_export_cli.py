"""`searchtta export satellite|verify` end to end on a tiny model file."""

from __future__ import annotations

import json

import pytest
import torch

from onboard.cli import main
from onboard.vision.vit import ClipVisionConfig, ClipVisionTransformer, init_weights


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    torch.set_num_threads(1)
    cfg = ClipVisionConfig(
        image_size=28,
        patch_size=14,
        hidden_size=16,
        intermediate_size=32,
        num_hidden_layers=2,
        num_attention_heads=2,
        projection_dim=8,
    )
    path = tmp_path_factory.mktemp("src") / "vit.safetensors"
    init_weights(ClipVisionTransformer(cfg), seed=0).save_safetensors(path)
    return path


def test_export_then_verify(model_file, tmp_path, capsys):
    out, report = tmp_path / "bundle", tmp_path / "parity.json"
    assert (
        main(
            [
                "export",
                "satellite",
                str(model_file),
                str(out),
                "--no-fp16",
                "--parity-count",
                "1",
                "--json",
                str(report),
            ]
        )
        == 0
    )
    data = json.loads(report.read_text())
    assert data["split_block"] == 1
    assert {v["trunk_precision"] for v in data["variants"]} == {"fp32", "int8"}
    assert main(["export", "verify", str(out), "--json", str(tmp_path / "m.json")]) == 0
    assert json.loads((tmp_path / "m.json").read_text())["model"]["split_block"] == 1
    assert "all sha256 verified" in capsys.readouterr().out
    # exporting over it again without --overwrite is a one-line error, exit 2
    assert main(["export", "satellite", str(model_file), str(out)]) == 2
    assert "not empty" in capsys.readouterr().err


def test_bad_inputs_exit_2(model_file, tmp_path, capsys):
    assert main(["export", "satellite", str(tmp_path / "missing"), str(tmp_path / "o")]) == 2
    assert main(["export", "satellite", str(model_file), str(tmp_path / "o"), "--split-block", "5"]) == 2
    assert main(["export", "verify", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no such file" in err and "split_block 5 out of range" in err and "not a model bundle" in err


def test_help_documents_source_formats(capsys):
    with pytest.raises(SystemExit):
        main(["export", "satellite", "--help"])
    text = capsys.readouterr().out
    assert "HF directory" in text and "pytorch_model.bin" in text and ".safetensors" in text
