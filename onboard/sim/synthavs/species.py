"""SynthAVS species: habitat preferences, ground-truth suitability and query embeddings.

A species likes a weighted set of land-cover classes, optionally restricted to an edge band
(shore = land near water, forest edge). Its intensity is `sum_k w_k [class == k]`, multiplied
by `(1 - e) + e * edge_mask` when it has an edge affinity `e` - so an edge species lives in
the *intersection* of its classes and the band.

Query embeddings model "ground observations": a species prototype is the normalised sum of
fixed per-feature directions (one per class and per edge, weighted like `query_habitat`) plus a
species-specific random direction; each observation adds isotropic noise. The in-domain
family covers single classes, some class pairs and some class x edge intersections, and its
observations show the whole habitat. The out-domain family lives in class combinations never
seen in training, and its observations show its primary (first) class only - the other classes
enter the query at QUERY_SECONDARY of their weight - so the map from tile + query misses part
of the habitat, which is what test-time adaptation corrects from detections.

The species bank and the feature directions come from `WORLD_SEED`, fixed for this version
of the world (the shipped compact model is trained against it); episode seeds never change it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from onboard.sim.synthavs.landcover import CLASS_NAMES, EDGE_NAMES, N_CLASSES

WORLD_SEED = 20250917
EMBED_DIM = 512
SPECIES_SPREAD = 0.35  # norm of the species-specific direction added to the habitat direction
OBSERVATION_NOISE = 0.35  # expected norm of the per-observation noise vector
FAMILIES = ("in", "out")


@dataclass(frozen=True, eq=False)
class Species:
    id: int
    name: str
    family: str  # "in" (seen in training) or "out" (habitat combination never seen in training)
    habitat: dict[str, float]  # class name -> weight in (0, 1]
    edge: str | None = None  # edge feature the species is restricted to
    edge_weight: float = 0.0  # 0: ignores the edge, 1: lives only in the edge band
    density: float = 8.0  # expected targets on a tile with typical habitat cover
    prototype: np.ndarray = field(default_factory=lambda: np.zeros(EMBED_DIM, np.float32), repr=False)
    query_habitat: dict[str, float] | None = None  # what ground observations show (None: habitat)

    @property
    def combination(self) -> tuple[frozenset[str], str | None]:
        """The habitat combination: which classes, and which edge band (None: no edge)."""
        return frozenset(self.habitat), self.edge

    @property
    def taxonomy(self) -> str:
        """AVS-Bench style 7-rank name (synthetic)."""
        genus, epithet = self.name.split(" ", 1)
        return f"Synthia Synthozoa {self.family.capitalize()}domia Habitatales Synthidae {genus} {epithet}"

    def class_weights(self) -> np.ndarray:
        w = np.zeros(N_CLASSES, np.float32)
        for name, weight in self.habitat.items():
            w[CLASS_NAMES.index(name)] = weight
        return w

    def suitability(self, classes: np.ndarray, edges: dict[str, np.ndarray]) -> np.ndarray:
        """(H, W) float32 habitat suitability in [0, 1] from a class map and edge masks."""
        suit: np.ndarray = self.class_weights()[classes]
        if self.edge is not None:
            suit = suit * ((1.0 - self.edge_weight) + self.edge_weight * edges[self.edge])
        return suit.astype(np.float32)

    def observe(self, rng: np.random.Generator) -> np.ndarray:
        """One noisy ground-observation embedding (512-d, L2-normalised)."""
        noise = rng.standard_normal(EMBED_DIM).astype(np.float32) * (OBSERVATION_NOISE / np.sqrt(EMBED_DIM))
        q = self.prototype + noise
        unit: np.ndarray = (q / np.linalg.norm(q)).astype(np.float32)
        return unit


# (name, habitat, edge, edge_weight) per family. Out-domain combinations must not appear in-domain.
_IN_DOMAIN = [
    ("Anas aperta", {"water": 1.0}, None, 0.0),
    ("Strix silvestris", {"forest": 1.0}, None, 0.0),
    ("Alauda pratensis", {"grassland": 1.0}, None, 0.0),
    ("Microtus arvalis", {"cropland": 1.0}, None, 0.0),
    ("Pimelia deserta", {"bare": 1.0}, None, 0.0),
    ("Columba urbana", {"urban": 1.0}, None, 0.0),
    ("Cervus nemoralis", {"forest": 1.0, "grassland": 0.6}, None, 0.0),
    ("Lepus agrestis", {"cropland": 1.0, "grassland": 0.7}, None, 0.0),
    ("Sciurus hortensis", {"urban": 1.0, "grassland": 0.5}, None, 0.0),
    ("Lacerta steppica", {"bare": 1.0, "grassland": 0.5}, None, 0.0),
    ("Ardea ripicola", {"grassland": 1.0}, "shore", 0.9),
    ("Sylvia marginalis", {"grassland": 1.0, "cropland": 0.6}, "forest_edge", 0.9),
    ("Charadrius campestris", {"bare": 1.0, "cropland": 0.5}, None, 0.0),
    ("Larus portuensis", {"water": 1.0, "urban": 0.5}, None, 0.0),
    ("Apis pomaria", {"cropland": 1.0, "forest": 0.5}, None, 0.0),
    ("Hirundo lapidaria", {"bare": 1.0, "urban": 0.6}, None, 0.0),
]
_OUT_DOMAIN = [
    ("Alcedo riparia", {"forest": 1.0, "water": 0.8}, None, 0.0),
    ("Calidris arenaria", {"bare": 1.0, "water": 0.8}, None, 0.0),
    ("Rattus litoralis", {"urban": 1.0, "forest": 0.9}, None, 0.0),
    ("Passer hortulanus", {"urban": 1.0, "cropland": 1.0}, None, 0.0),
    ("Oedipoda fruticeti", {"bare": 1.0, "forest": 0.9}, None, 0.0),
    ("Circus palustris", {"grassland": 1.0, "water": 0.8}, None, 0.0),
    ("Pararge lucorum", {"grassland": 1.0, "forest": 0.9, "urban": 0.6}, None, 0.0),
    ("Rana oryzae", {"cropland": 1.0, "water": 0.9}, None, 0.0),
]
# Ground observations of an out-domain species come from its first (primary) habitat: the
# query carries the other classes at this fraction of their weight.
QUERY_SECONDARY = 0.2


@lru_cache(maxsize=1)
def feature_directions() -> np.ndarray:
    """(N_CLASSES + len(EDGE_NAMES), 512) orthonormal directions, one per habitat feature."""
    rng = np.random.default_rng(np.random.SeedSequence([WORLD_SEED, 1]))
    q, _ = np.linalg.qr(rng.standard_normal((EMBED_DIM, N_CLASSES + len(EDGE_NAMES))))
    directions: np.ndarray = q.T.astype(np.float32)
    return directions


def _prototype(
    habitat: dict[str, float], edge: str | None, edge_weight: float, rng: np.random.Generator
) -> np.ndarray:
    dirs = feature_directions()
    v = np.zeros(EMBED_DIM, np.float32)
    for name, weight in habitat.items():
        v += weight * dirs[CLASS_NAMES.index(name)]
    if edge is not None:
        v += edge_weight * dirs[N_CLASSES + EDGE_NAMES.index(edge)]
    v /= np.linalg.norm(v)
    own = rng.standard_normal(EMBED_DIM).astype(np.float32)
    v += SPECIES_SPREAD * own / np.linalg.norm(own)
    unit: np.ndarray = (v / np.linalg.norm(v)).astype(np.float32)
    return unit


@lru_cache(maxsize=1)
def species_bank() -> tuple[Species, ...]:
    """All species, in-domain first; `id` is the index in this tuple."""
    rng = np.random.default_rng(np.random.SeedSequence([WORLD_SEED, 2]))
    bank: list[Species] = []
    for family, table in (("in", _IN_DOMAIN), ("out", _OUT_DOMAIN)):
        for name, habitat, edge, edge_weight in table:
            density = float(rng.uniform(6.0, 12.0))
            shown = dict(habitat)
            if family == "out":
                primary = next(iter(habitat))
                shown = {k: (w if k == primary else QUERY_SECONDARY * w) for k, w in habitat.items()}
            proto = _prototype(shown, edge, edge_weight, rng)
            bank.append(
                Species(len(bank), name, family, dict(habitat), edge, edge_weight, density, proto, shown)
            )
    return tuple(bank)


def family_species(family: str) -> tuple[Species, ...]:
    if family not in FAMILIES:
        raise ValueError(f"unknown species family {family!r}, expected one of {FAMILIES}")
    return tuple(s for s in species_bank() if s.family == family)
