"""Checkpoint loading: HF directories (safetensors / tensors-only torch files) and our safetensors."""

from __future__ import annotations

import pytest
import torch

from onboard.errors import UserError
from onboard.vision.checkpoint import load_hf_directory

from .hf_reference import hf_model, reference_patches


@pytest.fixture(scope="module")
def hf_dir(tmp_path_factory):
    path = tmp_path_factory.mktemp("hf_clip")
    model = hf_model()
    model.save_pretrained(path)
    return path, model


def test_load_hf_directory_safetensors(hf_dir):
    path, hf = hf_dir
    model = load_hf_directory(path)
    pixels = torch.randn(1, 3, 56, 56)
    with torch.no_grad():
        torch.testing.assert_close(model(pixels), reference_patches(hf, pixels), atol=1e-5, rtol=1e-5)


def test_load_hf_directory_pytorch_bin(tmp_path, hf_dir):
    path, hf = hf_dir
    (tmp_path / "config.json").write_text((path / "config.json").read_text())
    torch.save(hf.state_dict(), tmp_path / "pytorch_model.bin")
    model = load_hf_directory(tmp_path)
    pixels = torch.randn(1, 3, 56, 56)
    with torch.no_grad():
        torch.testing.assert_close(model(pixels), reference_patches(hf, pixels), atol=1e-5, rtol=1e-5)


def test_load_hf_rejects_wrong_config(tmp_path, hf_dir):
    path, _ = hf_dir
    (tmp_path / "config.json").write_text(
        (path / "config.json").read_text().replace('"hidden_size": 32', '"hidden_size": 64')
    )
    (tmp_path / "model.safetensors").write_bytes((path / "model.safetensors").read_bytes())
    with pytest.raises(UserError, match="shape"):
        load_hf_directory(tmp_path)


def test_load_hf_rejects_missing_weights_and_corrupt_file(tmp_path, hf_dir):
    path, _ = hf_dir
    (tmp_path / "config.json").write_text((path / "config.json").read_text())
    with pytest.raises(UserError, match="no model.safetensors"):
        load_hf_directory(tmp_path)
    (tmp_path / "model.safetensors").write_bytes(b"garbage" * 10)
    with pytest.raises(UserError, match="not a valid safetensors"):
        load_hf_directory(tmp_path)
