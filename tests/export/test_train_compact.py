"""Compact-encoder training: loss behaviour, data labels, augmentation, a tiny smoke train."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from export.synth_data import build_pool, dihedral, species_labels
from export.train_compact import TrainSettings, compact_config, contrastive_loss, main, train
from onboard.errors import UserError
from onboard.sim.synthavs import family_species, generate_episode
from onboard.vision.vit import ClipVisionConfig


def _tiny_config() -> ClipVisionConfig:
    return ClipVisionConfig(
        hidden_size=16, num_hidden_layers=2, num_attention_heads=2, intermediate_size=32, projection_dim=512
    )


@pytest.fixture(scope="module")
def tiny_pool():
    return build_pool(4, seed=0, workers=1)


def test_compact_config_keeps_the_io_contract():
    cfg = compact_config()
    assert (cfg.image_size, cfg.patch_size, cfg.grid, cfg.projection_dim) == (336, 14, 24, 512)


def test_loss_is_lower_when_patches_match_their_species():
    torch.manual_seed(0)
    k, n, d = 4, 576, 512
    queries = torch.nn.functional.normalize(torch.randn(k, d), dim=-1)
    labels = torch.zeros(2, n, k)
    labels[0, :200, 0] = 1.0
    labels[1, 300:, 2] = 1.0
    owner = torch.full((2, n), -1)
    owner[0, :200], owner[1, 300:] = 0, 2
    noise = torch.nn.functional.normalize(torch.randn(2, n, d), dim=-1)
    aligned = noise.clone()
    aligned[owner >= 0] = queries[owner[owner >= 0]]
    aligned[owner < 0] = torch.nn.functional.normalize(noise[owner < 0] - queries.sum(0), dim=-1)
    good, _ = contrastive_loss(aligned, queries, labels)
    bad, _ = contrastive_loss(noise, queries, labels)
    assert float(good) < float(bad) - 1.0


def test_species_labels_match_the_episode_ground_truth():
    ep = generate_episode("train", 7)
    labels = species_labels(ep.landcover)
    own = labels[..., [s.id for s in family_species("in")].index(ep.species.id)]
    assert labels.shape == (24, 24, len(family_species("in")))
    assert np.corrcoef(own.ravel(), ep.gt_map.ravel())[0, 1] > 0.7


def test_dihedral_moves_image_patches_and_label_cells_together():
    images = np.zeros((1, 336, 336, 3), np.uint8)
    labels = np.zeros((1, 24, 24, 1), np.float32)
    images[0, 14 * 2 : 14 * 3, 14 * 5 : 14 * 6] = 255  # patch (2, 5)
    labels[0, 2, 5] = 1.0
    for k in range(8):
        im, lab = dihedral(images, labels, k)
        r, c = np.argwhere(lab[0, :, :, 0] == 1.0)[0]
        assert im[0, 14 * r : 14 * (r + 1), 14 * c : 14 * (c + 1)].min() == 255


def test_pool_is_reproducible(tiny_pool):
    again = build_pool(2, seed=0, workers=1)
    np.testing.assert_array_equal(tiny_pool.images[:2], again.images)
    assert tiny_pool.images.shape == (4, 336, 336, 3) and tiny_pool.labels.shape[1:3] == (24, 24)


def test_smoke_train_runs_a_few_steps(tiny_pool):
    torch.set_num_threads(1)
    settings = TrainSettings(minutes=5, seed=0, batch_size=2, pool_size=4, max_steps=3)
    seen = []
    model, log = train(settings, _tiny_config(), tiny_pool, on_step=lambda s, f, loss: seen.append(loss))
    assert log["steps"] == 3 and len(seen) == 3 and all(np.isfinite(seen))
    with torch.no_grad():
        out = model(torch.zeros(1, 3, 336, 336))
    assert out.shape == (1, 576, 512)
    torch.testing.assert_close(out.norm(dim=-1), torch.ones(1, 576))


def test_settings_and_cli_reject_bad_values(tmp_path, capsys):
    with pytest.raises(UserError):
        TrainSettings(minutes=0)
    with pytest.raises(UserError):
        TrainSettings(seed=-1)
    assert main(["--out", str(tmp_path), "--minutes", "-1"]) == 2
    assert "--minutes" in capsys.readouterr().err


def test_architecture_options_keep_the_contract_and_reject_bad_sizes(tmp_path, capsys):
    cfg = compact_config(512, 8, 8, 2048)
    assert (cfg.hidden_size, cfg.num_hidden_layers, cfg.num_attention_heads, cfg.intermediate_size) == (
        512,
        8,
        8,
        2048,
    )
    assert (cfg.image_size, cfg.patch_size, cfg.projection_dim) == (336, 14, 512)
    assert compact_config(256).intermediate_size == 1024  # MLP defaults to 4 x width
    assert compact_config() == compact_config(128, 8, 4, 512)  # the shipped model's defaults
    for bad in ((100, 8, 3, None), (128, 1, 4, None), (128, 8, 4, 0)):
        with pytest.raises(UserError):
            compact_config(*bad)
    assert main(["--out", str(tmp_path), "--width", "100", "--heads", "3"]) == 2
    assert "divisible by heads" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing written before the error


def test_bundle_description_names_non_default_sizes():
    from export.synth_bundle import BUNDLE_NAME, _identity
    from onboard.vision.vit import ClipVisionTransformer

    with torch.device("meta"):
        default = ClipVisionTransformer(compact_config())
        wide = ClipVisionTransformer(compact_config(256, 4, 4))
    (default_name, default_text), (wide_name, wide_text) = _identity(default), _identity(wide)
    assert "embedded default" in default_text and "not" not in default_text
    assert "width 256, 4 blocks" in wide_text and "not the embedded default" in wide_text
    assert default_name == BUNDLE_NAME and wide_name == "synthavs-w256x4"
