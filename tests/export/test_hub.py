"""`searchtta models get` / `data get avs-bench` offline, against a hub cache built here in the
layout huggingface_hub keeps (models--org--name/{blobs, snapshots/<commit>, refs/main}), holding
random-weight models of the real architectures and a small AVS-Bench-shaped dataset."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from onboard.cli import main
from onboard.vision.bundle import load_bundle
from onboard.vision.query_bundle import load_query_bundle

transformers = pytest.importorskip("transformers")

COMMIT = "0123456789abcdef0123456789abcdef01234567"
SAT = dict(
    image_size=56,
    patch_size=14,
    hidden_size=32,
    intermediate_size=64,
    num_hidden_layers=2,
    num_attention_heads=4,
    projection_dim=16,
)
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


def put_snapshot(
    cache: Path, repo: str, source: Path, repo_type: str = "model", commit: str = COMMIT
) -> Path:
    """Files of `source` into the cache as huggingface_hub lays it out: content in blobs/ (by hash),
    snapshots/<commit>/<path> symlinks to them, refs/main naming the commit."""
    folder = cache / f"{repo_type}s--{repo.replace('/', '--')}"
    snap = folder / "snapshots" / commit
    for f in sorted(p for p in source.rglob("*") if p.is_file()):
        blob = folder / "blobs" / hashlib.sha256(f.read_bytes()).hexdigest()
        blob.parent.mkdir(parents=True, exist_ok=True)
        blob.write_bytes(f.read_bytes())
        link = snap / f.relative_to(source)
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to(os.path.relpath(blob, link.parent))
    (folder / "refs").mkdir(parents=True, exist_ok=True)
    (folder / "refs" / "main").write_text(commit)  # no newline, as the hub client writes it
    return snap


@pytest.fixture(scope="module")
def hub_cache(tmp_path_factory):
    """The four model repos `models get` reads, with tiny random models of the real classes."""
    from tests.runtime.tiny_query_bundle import make_tiny_bioclip_checkpoint, write_vocab

    root = tmp_path_factory.mktemp("hub")
    cache, src = root / "cache", root / "src"
    torch.manual_seed(0)
    sat = transformers.CLIPVisionModelWithProjection(transformers.CLIPVisionConfig(**SAT)).eval()
    sat.save_pretrained(str(src / "sat"))  # config.json + model.safetensors
    put_snapshot(cache, "derektan95/search-tta-sat", src / "sat")
    # BioCLIP's published layout: open_clip_config.json + open_clip_pytorch_model.bin (tensors only)
    make_tiny_bioclip_checkpoint(src / "bioclip", embed_dim=16, name="open_clip_pytorch_model.bin")
    put_snapshot(cache, "imageomics/bioclip", src / "bioclip")
    # the Search-TTA sound encoder: an audio-only ClapAudioModelWithProjection
    sound = transformers.ClapAudioModelWithProjection(transformers.ClapAudioConfig(**AUDIO)).eval()
    sound.save_pretrained(str(src / "sound"))
    put_snapshot(cache, "derektan95/search-tta-sound", src / "sound")
    base = src / "clap-base"
    base.mkdir()
    (base / "config.json").write_text(json.dumps({"model_type": "clap"}))
    transformers.ClapFeatureExtractor().to_json_file(str(base / "preprocessor_config.json"))
    put_snapshot(cache, "laion/clap-htsat-fused", base)
    return cache, write_vocab(root / "vocab.txt"), sat, sound


@pytest.fixture
def offline(monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


def test_models_get_offline_exports_the_three_bundles(hub_cache, offline, tmp_path, capsys):
    cache, vocab, sat, sound = hub_cache
    out = tmp_path / "bundles"
    argv = [
        "models",
        "get",
        "--cache-dir",
        str(cache),
        "--out",
        str(out),
        "--vocab",
        str(vocab),
        "--no-int8",
        "--no-fp16",
    ]
    assert main(argv) == 0, capsys.readouterr().err
    sat_bundle = load_bundle(out / "sat")  # every sha256 verified
    m = sat_bundle.manifest
    assert m.embedding_dim == 16 and m.split_block == 1 and m.vision_config.hidden_size == 32
    assert m.description == f"from derektan95/search-tta-sat@{COMMIT}"
    bio = load_query_bundle(out / "bioclip")
    assert bio.kind == "image+text" and bio.embedding_dim == 16 and bio.parity["min_cosine"] > 0.9999
    snd = load_query_bundle(out / "sound")
    assert snd.kind == "sound" and snd.embedding_dim == 16 and snd.parity["min_cosine"] > 0.9999
    manifest = (out / "sound" / "manifest.yaml").read_text()
    assert "ClapAudioModelWithProjection" in manifest and "snapshots" in manifest  # built from the cache
    # the satellite bundle computes what the HF model computes (the export's own parity is vs our torch model)
    from onboard.vision.encoder import SatelliteEncoder
    from tests.vision.hf_reference import reference_patches

    rgb = np.random.default_rng(0).integers(0, 256, (56, 56, 3), dtype=np.uint8)
    enc = SatelliteEncoder(sat_bundle)
    enc.encode(rgb)
    pre = m.preprocessing
    from onboard.vision.preprocess import preprocess_rgb

    pixels = torch.from_numpy(preprocess_rgb(rgb, pre.image_size, tuple(pre.mean), tuple(pre.std)))
    ref = reference_patches(sat, pixels)[0].numpy()
    ours = enc.patch_embeddings()
    ours = ours / np.linalg.norm(ours, axis=-1, keepdims=True)
    assert float((ours * ref).sum(-1).min()) > 0.9999
    with pytest.raises(SystemExit):
        main(["models", "get", "--help"])
    assert "derektan95/search-tta-sat" in capsys.readouterr().out


def test_models_get_refuses_to_replace_a_bundle_and_download_only_exports_nothing(
    hub_cache, offline, tmp_path, capsys
):
    cache, *_ = hub_cache
    (tmp_path / "b" / "sat").mkdir(parents=True)
    (tmp_path / "b" / "sat" / "x").write_text("mine")
    argv = ["models", "get", "--cache-dir", str(cache), "--out", str(tmp_path / "b"), "--only", "sat"]
    assert main(argv) == 2
    assert "not empty (use --overwrite" in capsys.readouterr().err
    assert main([*argv, "--download-only"]) == 0
    assert f"snapshots/{COMMIT}" in capsys.readouterr().out
    assert (tmp_path / "b" / "sat" / "x").read_text() == "mine"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["models", "get", "--only", "sat"], "derektan95/search-tta-sat is not in"),
        (["models", "get", "--only", "sound", "--download-only"], "derektan95/search-tta-sound is not in"),
        (["data", "get", "avs-bench"], "dataset derektan95/avs-bench is not in"),
    ],
)
def test_offline_and_not_cached_is_a_one_line_error(tmp_path, offline, capsys, argv, message):
    assert main([*argv, "--cache-dir", str(tmp_path / "empty"), *(["--out", str(tmp_path / "o")])]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "HF_HUB_OFFLINE" in err and "\n" not in err


def test_bad_model_name_and_revision_without_only(tmp_path, capsys):
    assert main(["models", "get", "--only", "sat,vit", "--out", str(tmp_path)]) == 2
    assert "--only: unknown model vit; choose from sat, bioclip, sound" in capsys.readouterr().err
    assert main(["models", "get", "--revision", "v1", "--out", str(tmp_path)]) == 2
    assert "--revision pins one repository" in capsys.readouterr().err


# AVS-Bench ------------------------------------------------------------------------------------
CARD = """---
license: apache-2.0
configs:
- config_name: clip_tri_modal
  data_files:
  - split: train
    path: clip_tri_modal/train.json
- config_name: search_tri_modal
  data_files:
  - split: val_in
    path: search_tri_modal/val_in.json
  - split: val_out
    path: search_tri_modal/val_out-*.jsonl
---
# AVS-Bench
"""


def _episode(i: int, rng) -> dict:
    targets = rng.integers(20, 490, size=(int(rng.integers(3, 6)), 2)).tolist()
    return {
        "id": i,
        "sat_key": f"{i}_1.0_2.0",
        "taxonomy": "Animalia Chordata Aves",
        "count": len(targets),
        "target_positions": targets,
    }


@pytest.fixture
def avs_cache(tmp_path):
    rng = np.random.default_rng(1)
    src = tmp_path / "ds"
    (src / "search_tri_modal").mkdir(parents=True)
    (src / "clip_tri_modal").mkdir()
    (src / "README.md").write_text(CARD)
    val_in = [_episode(i, rng) for i in range(5)]
    val_out = [_episode(i, rng) for i in range(7)]
    (src / "search_tri_modal" / "val_in.json").write_text(json.dumps(val_in))
    for k, part in enumerate((val_out[:4], val_out[4:])):  # JSON lines, two shards
        (src / "search_tri_modal" / f"val_out-0000{k}.jsonl").write_text(
            "".join(json.dumps(e) + "\n" for e in part)
        )
    (src / "clip_tri_modal" / "train.json").write_text("[]")
    cache = tmp_path / "cache"
    put_snapshot(cache, "derektan95/avs-bench", src, repo_type="dataset")
    maps = tmp_path / "release" / "maps"  # what the Search-TTA code release ships beside the hub data
    (maps / "gt_masks_val_with_tgts").mkdir(parents=True)
    (maps / "masks_val").mkdir()
    starts = {}
    for k in (1, 2, 3):
        grey = np.full((512, 512), 40, np.uint8)
        grey[100:109, 200:209] = 208  # one target square
        cv2.imwrite(str(maps / "gt_masks_val_with_tgts" / f"MSK_{k:04d}.png"), grey)
        cv2.imwrite(str(maps / "masks_val" / f"MSK_{k:04d}.png"), np.zeros((512, 512), np.uint8))
        starts[f"MSK_{k:04d}.png"] = [100 + 50 * k, 300]
    (maps / "envs_val_starts.json").write_text(json.dumps(starts))
    return cache, val_in, val_out, maps.parent


def test_data_get_avs_bench_writes_what_the_benches_read(avs_cache, offline, tmp_path, capsys):
    cache, val_in, val_out, release = avs_cache
    out = tmp_path / "avs-bench"
    assert (
        main(
            ["data", "get", "avs-bench", "--cache-dir", str(cache), "--out", str(out), "--maps", str(release)]
        )
        == 0
    )
    assert json.loads((out / "search_val_in.json").read_text()) == val_in
    assert json.loads((out / "search_val_out.json").read_text()) == val_out  # both shards, in order
    assert sorted(p.name for p in (out / "gt_maps_with_targets").iterdir()) == [
        f"MSK_000{k}.png" for k in (1, 2, 3)
    ]
    text = capsys.readouterr().out
    assert "val_in: 5 episodes (config search_tri_modal)" in text and "ground-truth maps 3" in text
    from onboard.bench.avs import load_gt_map

    assert load_gt_map(str(out / "gt_maps_with_targets" / "MSK_0001.png"))[1].tolist() == [[104, 204]]
    for argv in (
        ["--suite", "avs-bench", "--split", "val_out", "--planner", "lawnmower"],
        ["--suite", "avs-gt", "--planner", "is"],
    ):
        report = tmp_path / "r.json"
        rc = main(
            [
                "bench",
                *argv,
                "--budget",
                "16",
                "--data",
                str(out),
                "--workers",
                "1",
                "--quiet",
                "--json",
                str(report),
            ]
        )
        assert rc == 0, capsys.readouterr().err
        assert json.loads(report.read_text())["episodes"] == (7 if "avs-bench" in argv else 3)


def test_data_get_without_start_positions_says_what_is_missing(avs_cache, offline, tmp_path, capsys):
    cache, *_ = avs_cache
    out = tmp_path / "avs"
    assert main(["data", "get", "avs-bench", "--cache-dir", str(cache), "--out", str(out)]) == 1
    assert "holds no envs_val_starts.json" in capsys.readouterr().out
    assert (out / "search_val_in.json").is_file()
    assert (
        main(["data", "get", "avs-bench", "--cache-dir", str(cache), "--out", str(out), "--config", "clip"])
        == 2
    )
    assert "no config 'clip' (has: clip_tri_modal, search_tri_modal)" in capsys.readouterr().err
