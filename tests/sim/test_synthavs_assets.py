"""The shipped compact bundle and demo scenario: present, verified, consistent with SynthAVS."""

from __future__ import annotations

import json
import shutil
from importlib import resources
from pathlib import Path

import cv2
import numpy as np
import pytest

from export.synth_demo import DEMO_EXTENT_M
from onboard.config import load_mission
from onboard.core.grid import GeoBounds, GeoGrid
from onboard.errors import UserError
from onboard.runtime.preflight import estimate_flight, max_budget, usable_flight_s
from onboard.sim.synthavs import generate_episode, species_bank
from onboard.vision.bundle import load_bundle, sha256_of

ASSETS = Path(str(resources.files("onboard.assets")))
COMPACT = ASSETS / "compact"
DEMO = ASSETS / "demo"


def test_compact_bundle_verifies_and_keeps_the_contract():
    bundle = load_bundle(COMPACT)  # checks every listed file's size and sha256
    m = bundle.manifest
    assert (m.grid, m.embedding_dim, m.vision_config.image_size, m.vision_config.patch_size) == (
        24,
        512,
        336,
        14,
    )
    assert m.logit_scale == pytest.approx(1 / 0.07)
    roles = {(f.role, f.precision) for f in m.files}
    assert {("trunk", "fp32"), ("trunk", "int8"), ("head", "fp32"), ("head_weights", "fp32")} <= roles


def test_compact_bundle_is_a_few_megabytes():
    manifest = load_bundle(COMPACT).manifest
    runtime = sum((COMPACT / f.path).stat().st_size for f in manifest.files)  # what a vehicle loads
    full = (COMPACT / manifest.extra["full_weights"]["path"]).stat().st_size  # bench --tta-scope full only
    assert runtime < 12 * 2**20 and full < 8 * 2**20


def test_full_weights_match_their_recorded_hash_and_the_head():
    from safetensors.numpy import load_file

    extra = load_bundle(COMPACT).manifest.extra
    full = COMPACT / extra["full_weights"]["path"]
    assert sha256_of(full) == extra["full_weights"]["sha256"]
    head, weights = load_file(str(COMPACT / "head.safetensors")), load_file(str(full))
    for key, value in head.items():
        np.testing.assert_array_equal(weights[key], value, err_msg=key)


def test_shipped_queries_are_the_species_prototypes():
    named = load_bundle(COMPACT).query_embeddings()
    for sp in species_bank():
        np.testing.assert_allclose(named[sp.name], sp.prototype, atol=1e-6)


def test_corrupted_bundle_is_refused(tmp_path):
    copy = tmp_path / "compact"
    shutil.copytree(COMPACT, copy)
    with (copy / "head.onnx").open("r+b") as f:
        f.seek(100)
        byte = f.read(1)
        f.seek(100)
        f.write(bytes([byte[0] ^ 0xFF]))
    with pytest.raises(UserError, match="sha256"):
        load_bundle(copy)


def test_demo_scenario_matches_its_synthavs_episode():
    sc = json.loads((DEMO / "scenario.json").read_text())
    src = sc["source"]
    ep = generate_episode(src["split"], src["index"], src["seed"])
    tile = cv2.cvtColor(cv2.imread(str(DEMO / "tile.png")), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(tile, ep.tile)
    np.testing.assert_array_equal(np.array(sc["targets"]), ep.targets)
    np.testing.assert_array_equal(np.load(DEMO / "query.npy"), ep.query)
    np.testing.assert_array_equal(np.load(DEMO / "gt_map.npy"), ep.gt_map)
    assert sc["species"]["family"] == "out"
    # the demo places the tile on a 1 km square about the episode's centre (one battery's flight)
    b, demo = ep.bounds, GeoBounds(**sc["bounds"])
    assert demo.centre == pytest.approx(b.centre, abs=1e-9)
    assert GeoGrid(demo).size_m() == pytest.approx((DEMO_EXTENT_M, DEMO_EXTENT_M), rel=1e-3)
    cfg = load_mission(DEMO / "mission.yaml")
    assert cfg.area.bounds == pytest.approx(sc["bounds"])


def test_demo_budget_fits_one_battery():
    """The demo's budget is the largest the pre-flight energy check lets fly from a full battery."""
    cfg = load_mission(DEMO / "mission.yaml")
    grid = GeoGrid(GeoBounds(**cfg.area.bounds))
    home = grid.cell_to_latlon(cfg.start_cell)
    assert cfg.budget == max_budget(cfg, grid, cfg.start_cell, 4, home, home, 100.0) > 100
    est = estimate_flight(cfg, grid, cfg.start_cell, 4, home, home, cfg.budget)
    assert est.total_s <= usable_flight_s(cfg, 100.0) <= 25 * 60


def test_demo_mission_file_loads():
    cfg = load_mission(DEMO / "mission.yaml")
    assert cfg.area.image == DEMO / "tile.png" and cfg.query.kind == "embedding"
    assert len(cfg.sim.targets) == len(json.loads((DEMO / "scenario.json").read_text())["targets"])
