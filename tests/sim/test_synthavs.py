"""SynthAVS generator: determinism, splits, targets, classes, species families."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.core.grid import BORDER_PX, GeoGrid
from onboard.sim.synthavs import (
    CLASS_NAMES,
    EMBED_DIM,
    MAX_TARGETS,
    MIN_TARGETS,
    SPLIT_SIZES,
    SynthAVS,
    cell_map,
    family_species,
    generate_episode,
    species_bank,
)

ARRAYS = ("tile", "landcover", "intensity", "gt_map", "targets", "query")


@pytest.fixture(scope="module")
def sample():
    return [generate_episode(split, i) for split in ("in", "out") for i in range(8)]


def test_same_seed_and_index_give_identical_episodes():
    a, b = generate_episode("out", 5, seed=3), generate_episode("out", 5, seed=3)
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.start == b.start and a.bounds == b.bounds and a.species is b.species


def test_episode_does_not_depend_on_generation_order():
    later_first = generate_episode("in", 40)
    for i in range(3):
        generate_episode("in", i)
    np.testing.assert_array_equal(later_first.tile, generate_episode("in", 40).tile)


def test_different_index_seed_or_split_gives_different_episodes():
    base = generate_episode("in", 1, seed=0)
    for other in (
        generate_episode("in", 2, seed=0),
        generate_episode("in", 1, seed=1),
        generate_episode("train", 1),
    ):
        assert not np.array_equal(base.tile, other.tile)
        assert not np.array_equal(base.query, other.query)


def test_episode_shapes_types_and_ranges(sample):
    for ep in sample:
        assert ep.tile.shape == (512, 512, 3) and ep.tile.dtype == np.uint8
        assert ep.landcover.shape == (512, 512) and ep.landcover.dtype == np.uint8
        assert ep.intensity.shape == (512, 512) and np.all(ep.intensity >= 0)
        assert ep.gt_map.shape == (24, 24)
        assert ep.gt_map.min() == pytest.approx(0.0) and ep.gt_map.max() == pytest.approx(1.0)
        assert ep.query.shape == (EMBED_DIM,) and np.linalg.norm(ep.query) == pytest.approx(1.0, abs=1e-5)
        assert all(BORDER_PX <= v < 512 - BORDER_PX for v in ep.start)
        assert ep.family == ep.species.family == ("in" if ep.split == "in" else "out")
        w, h = GeoGrid(ep.bounds).size_m()
        assert w == pytest.approx(2560, rel=0.02) and h == pytest.approx(2560, rel=0.02)


def test_targets_count_range_and_position(sample):
    counts = []
    for ep in sample:
        n = len(ep.targets)
        counts.append(n)
        assert MIN_TARGETS <= n <= MAX_TARGETS
        assert ep.targets.dtype == np.int64 and ep.targets.shape == (n, 2)
        assert np.all(ep.targets >= BORDER_PX) and np.all(ep.targets < 512 - BORDER_PX)
    assert len(set(counts)) > 3  # a count distribution, not a constant


def test_targets_follow_the_intensity(sample):
    # A Poisson process from the intensity puts targets where it is high, not uniformly.
    ratios = [ep.intensity[ep.targets[:, 0], ep.targets[:, 1]].mean() / ep.intensity.mean() for ep in sample]
    assert np.median(ratios) > 2.0


def test_split_sizes_and_dataset_indexing():
    assert SPLIT_SIZES["in"] >= 500 and SPLIT_SIZES["out"] >= 500
    ds = SynthAVS("out", seed=0)
    assert len(ds) == SPLIT_SIZES["out"]
    np.testing.assert_array_equal(ds[len(ds) - 1].tile, generate_episode("out", len(ds) - 1).tile)
    with pytest.raises(IndexError):
        ds[len(ds)]
    with pytest.raises(IndexError):
        generate_episode("in", SPLIT_SIZES["in"])
    with pytest.raises(ValueError):
        generate_episode("val", 0)
    assert len(SynthAVS("in", size=5)) == 5


def test_land_cover_classes_are_all_used(sample):
    assert {"water", "forest", "grassland", "bare", "urban"} <= set(CLASS_NAMES)
    seen = np.zeros(len(CLASS_NAMES), bool)
    for ep in sample:
        seen |= np.bincount(ep.landcover.ravel(), minlength=len(CLASS_NAMES))[: len(CLASS_NAMES)] > 0
        assert ep.landcover.max() < len(CLASS_NAMES)
    assert seen.all()


def test_classes_look_different_in_the_tile(sample):
    # The encoder must be able to tell classes apart from pixels: class mean colours differ.
    means = {}
    for ep in sample:
        for k in range(len(CLASS_NAMES)):
            mask = ep.landcover == k
            if mask.sum() > 2000:
                means.setdefault(k, []).append(ep.tile[mask].mean(axis=0))
    centres = {k: np.mean(v, axis=0) for k, v in means.items()}
    keys = sorted(centres)
    gaps = [np.linalg.norm(centres[a] - centres[b]) for i, a in enumerate(keys) for b in keys[i + 1 :]]
    assert min(gaps) > 10.0


def test_species_families_are_disjoint_in_habitat_combination():
    ins, outs = family_species("in"), family_species("out")
    assert len(ins) >= 12 and len(outs) >= 6
    in_combos = {s.combination for s in ins}
    assert not in_combos & {s.combination for s in outs}
    assert len({s.name for s in species_bank()}) == len(species_bank())
    for s in species_bank():
        assert np.linalg.norm(s.prototype) == pytest.approx(1.0, abs=1e-5)


def test_out_domain_queries_show_the_primary_habitat_only():
    from onboard.sim.synthavs.species import QUERY_SECONDARY, feature_directions

    dirs = feature_directions()
    for s in species_bank():
        shown = s.query_habitat
        if s.family == "in":
            assert shown == s.habitat  # in-domain observations show the whole habitat
            continue
        primary, *others = list(s.habitat)
        assert others, "out-domain species live in two classes"
        assert shown[primary] == s.habitat[primary]
        for name in others:
            assert shown[name] == pytest.approx(QUERY_SECONDARY * s.habitat[name])
            k_p, k_o = CLASS_NAMES.index(primary), CLASS_NAMES.index(name)
            assert s.prototype @ dirs[k_p] > 2.5 * (s.prototype @ dirs[k_o]) > 0  # mostly primary


def test_observations_scatter_around_the_prototype():
    sp = family_species("out")[0]
    rng = np.random.default_rng(0)
    obs = np.stack([sp.observe(rng) for _ in range(20)])
    cos_to_proto = obs @ sp.prototype
    assert np.all(cos_to_proto > 0.8) and np.all(cos_to_proto < 0.999)
    others = np.array([obs[0] @ s.prototype for s in species_bank() if s is not sp])
    assert cos_to_proto[0] > others.max()


def test_gt_map_is_the_min_max_cell_average():
    ep = generate_episode("in", 3)
    np.testing.assert_allclose(cell_map(ep.intensity), ep.gt_map)
    assert np.all(cell_map(np.ones((512, 512))) == 0)  # a flat map carries no information
