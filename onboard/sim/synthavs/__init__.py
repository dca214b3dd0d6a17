"""SynthAVS: a reproducible synthetic analogue of AVS-Bench (tiles, species, GT maps, targets).

    from onboard.sim.synthavs import SynthAVS
    ep = SynthAVS("out", seed=0)[17]   # tile, bounds, landcover, species, gt_map, targets, query

See docs/synthavs.md for the world model.
"""

from onboard.sim.synthavs.episode import (
    MAX_TARGETS,
    MIN_TARGETS,
    SPLIT_FAMILY,
    SPLIT_SIZES,
    Episode,
    SynthAVS,
    cell_map,
    generate_episode,
    species_for,
)
from onboard.sim.synthavs.landcover import CLASS_NAMES, EDGE_NAMES, N_CLASSES, TILE_PX
from onboard.sim.synthavs.species import EMBED_DIM, WORLD_SEED, Species, family_species, species_bank

__all__ = [
    "CLASS_NAMES",
    "EDGE_NAMES",
    "EMBED_DIM",
    "MAX_TARGETS",
    "MIN_TARGETS",
    "N_CLASSES",
    "SPLIT_FAMILY",
    "SPLIT_SIZES",
    "TILE_PX",
    "WORLD_SEED",
    "Episode",
    "Species",
    "SynthAVS",
    "cell_map",
    "family_species",
    "generate_episode",
    "species_bank",
    "species_for",
]
