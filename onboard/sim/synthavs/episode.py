"""SynthAVS episodes: one tile, one species, its ground-truth intensity, targets and query.

Every episode is a pure function of (seed, split, index): its generator is seeded by
`SeedSequence([seed, split code, index])`, so any process can build episode i without
building 0..i-1, and the same triple always gives identical arrays.

Splits: `train` (in-domain species, for training the compact encoder; practically
unbounded), `in` (in-domain species, evaluation) and `out` (out-domain species, evaluation).
The three use disjoint generator streams, so evaluation tiles are never training tiles.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np

from onboard.core.grid import BORDER_PX, FRAME_PX, GRID_N, GeoBounds
from onboard.sim.synthavs.landcover import (
    TILE_PX,
    LandcoverPrior,
    edge_masks,
    generate_landcover,
    smooth_noise,
)
from onboard.sim.synthavs.render import render_tile
from onboard.sim.synthavs.species import Species, family_species

SPLIT_CODES = {"train": 0, "in": 1, "out": 2}
SPLIT_SIZES = {"train": 1_000_000, "in": 1000, "out": 1000}
SPLIT_FAMILY = {"train": "in", "in": "in", "out": "out"}
MIN_TARGETS, MAX_TARGETS = 3, 20
INTENSITY_BLUR_PX = 4.0  # targets scatter a little beyond the habitat boundary
OCCUPANCY_RANGE = (0.35, 1.0)  # unseen, smooth occupancy modulation within the habitat
MIN_HABITAT_FRACTION = 0.03
TILE_SPAN_M = 2560.0  # 512 px at 5 m/px
_METRES_PER_DEG_LAT = 111_320.0

assert TILE_PX == FRAME_PX


@dataclass(frozen=True, eq=False)
class Episode:
    split: str
    index: int
    seed: int
    tile: np.ndarray  # (512, 512, 3) uint8 RGB, row 0 = north
    bounds: GeoBounds
    landcover: np.ndarray  # (512, 512) uint8 class codes (see CLASS_NAMES)
    species: Species
    intensity: np.ndarray  # (512, 512) float32 ground-truth intensity (targets per pixel, up to scale)
    gt_map: np.ndarray  # (24, 24) float32 cell-averaged intensity, min-max normalised to [0, 1]
    targets: np.ndarray  # (N, 2) int64 [row, col] in the 512 frame, 3 <= N <= 20
    start: tuple[int, int]  # [row, col] in the 512 frame
    query: np.ndarray  # (512,) float32 L2-normalised ground-observation embedding

    @property
    def family(self) -> str:
        return self.species.family

    @property
    def taxonomy(self) -> str:
        return self.species.taxonomy


def episode_rng(seed: int, split: str, index: int) -> np.random.Generator:
    if split not in SPLIT_CODES:
        raise ValueError(f"unknown SynthAVS split {split!r}, expected one of {tuple(SPLIT_CODES)}")
    if not 0 <= index < SPLIT_SIZES[split]:
        raise IndexError(f"episode index {index} outside split {split!r} (size {SPLIT_SIZES[split]})")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    return np.random.default_rng(np.random.SeedSequence([int(seed), SPLIT_CODES[split], int(index)]))


def species_for(split: str, index: int) -> Species:
    """Species of episode `index`: round robin over the split's family (balanced splits)."""
    family = family_species(SPLIT_FAMILY[split])
    return family[index % len(family)]


def _prior_for(species: Species, rng: np.random.Generator) -> LandcoverPrior:
    """Land-cover knobs biased so the species' habitat is usually present on the tile."""
    bias = rng.normal(0.0, 0.35, size=4)
    for k, name in enumerate(("forest", "grassland", "cropland", "bare")):
        if name in species.habitat:
            bias[k] += 0.5
    needs_water = "water" in species.habitat or species.edge == "shore"
    water_body = rng.random() < (0.85 if needs_water else 0.3)
    river = rng.random() < (0.6 if needs_water else 0.25)
    urban = rng.random() < (0.95 if "urban" in species.habitat else 0.35)
    return LandcoverPrior(
        land_bias=cast("tuple[float, float, float, float]", tuple(float(b) for b in bias)),  # size=4
        water_body=bool(water_body),
        river=bool(river),
        urban=bool(urban),
        urban_size=float(rng.uniform(0.12, 0.35)),
    )


# Land regions (lat range, lon range) that tiles are placed in, so bounds are plausible places.
_LAND_REGIONS = (
    ((45.0, 54.0), (0.0, 20.0)),  # central Europe
    ((33.0, 44.0), (-95.0, -78.0)),  # eastern United States
    ((49.5, 54.0), (-114.0, -98.0)),  # Canadian prairies
    ((-20.0, -8.0), (-52.0, -42.0)),  # central Brazil
    ((-37.0, -31.0), (-64.0, -59.0)),  # Argentine pampas
    ((8.0, 13.0), (-8.0, 8.0)),  # West African savanna
    ((-29.0, -24.0), (24.0, 31.0)),  # South African highveld
    ((19.0, 27.0), (75.0, 84.0)),  # northern India
    ((27.0, 36.0), (106.0, 116.0)),  # eastern China
    ((-37.0, -30.0), (143.0, 150.0)),  # south-eastern Australia
)


def _bounds(rng: np.random.Generator) -> GeoBounds:
    # Two uniform draws: the first picks the region and the latitude within it, the second the longitude.
    a, b = rng.random(), rng.random()
    region, frac = divmod(a * len(_LAND_REGIONS), 1.0)
    (lat_lo, lat_hi), (lon_lo, lon_hi) = _LAND_REGIONS[int(region)]
    lat = lat_lo + frac * (lat_hi - lat_lo)
    lon = lon_lo + b * (lon_hi - lon_lo)
    half_lat = 0.5 * TILE_SPAN_M / _METRES_PER_DEG_LAT
    half_lon = float(half_lat / np.cos(np.radians(lat)))
    return GeoBounds(lat - half_lat, lat + half_lat, lon - half_lon, lon + half_lon)


def cell_map(intensity: np.ndarray) -> np.ndarray:
    """(24, 24) cell averages of a 512 px intensity, min-max normalised like a planner map."""
    cells = cv2.resize(intensity.astype(np.float32), (GRID_N, GRID_N), interpolation=cv2.INTER_AREA)
    lo, hi = float(cells.min()), float(cells.max())
    return ((cells - lo) / (hi - lo) if hi - lo > 1e-12 else np.zeros_like(cells)).astype(np.float32)


def _sample_targets(rng: np.random.Generator, intensity: np.ndarray, expected: float) -> np.ndarray:
    """Poisson process from the intensity, conditioned on 3..20 points, kept off the obstacle border.

    Given its count, a Poisson process places points i.i.d. with density proportional to the
    intensity; the count is Poisson(expected) clamped to [MIN_TARGETS, MAX_TARGETS].
    """
    n = int(np.clip(rng.poisson(expected), MIN_TARGETS, MAX_TARGETS))
    inner = np.zeros_like(intensity)
    b = BORDER_PX
    inner[b:-b, b:-b] = intensity[b:-b, b:-b]
    p = inner.ravel().astype(np.float64)
    p /= p.sum()
    flat = rng.choice(p.size, size=n, replace=True, p=p)
    return np.stack(np.divmod(flat, intensity.shape[1]), axis=1).astype(np.int64)


def generate_episode(split: str, index: int, seed: int = 0) -> Episode:
    rng = episode_rng(seed, split, index)
    species = species_for(split, index)
    bounds = _bounds(rng)
    # Redraw the land cover (same stream, so still deterministic) until the habitat is there.
    for _attempt in range(8):
        lc = generate_landcover(rng, _prior_for(species, rng))
        edges = edge_masks(lc.classes)
        suit = species.suitability(lc.classes, edges)
        habitat_fraction = float((suit > 0.5).mean())
        if habitat_fraction >= MIN_HABITAT_FRACTION:
            break
    if float(suit.sum()) <= 0.0:
        # No habitat at all after all attempts: the species is then spread thinly everywhere.
        suit = np.full_like(suit, 0.05)
    lo, hi = OCCUPANCY_RANGE
    occupancy = lo + (hi - lo) / (1.0 + np.exp(-1.5 * smooth_noise(rng, rng.uniform(100, 200), octaves=2)))
    intensity = cv2.GaussianBlur(suit * occupancy, (0, 0), INTENSITY_BLUR_PX).astype(np.float32)
    expected = species.density * float(np.clip(np.sqrt(max(habitat_fraction, 1e-4) / 0.15), 0.5, 2.0))
    targets = _sample_targets(rng, intensity, expected)
    tile = render_tile(rng, lc)
    start = cast(
        "tuple[int, int]", tuple(int(v) for v in rng.integers(BORDER_PX, FRAME_PX - BORDER_PX, size=2))
    )
    query = species.observe(rng)
    return Episode(
        split=split,
        index=index,
        seed=seed,
        tile=tile,
        bounds=bounds,
        landcover=lc.classes,
        species=species,
        intensity=intensity,
        gt_map=cell_map(intensity),
        targets=targets,
        start=start,
        query=query,
    )


class SynthAVS:
    """A SynthAVS split as a sequence of episodes, generated on access (nothing is cached)."""

    def __init__(self, split: str, seed: int = 0, size: int | None = None) -> None:
        if split not in SPLIT_CODES:
            raise ValueError(f"unknown SynthAVS split {split!r}, expected one of {tuple(SPLIT_CODES)}")
        full = SPLIT_SIZES[split]
        if size is not None and not 0 < size <= full:
            raise ValueError(f"size must be in 1..{full} for split {split!r}, got {size}")
        self.split, self.seed, self._size = split, int(seed), int(size or full)

    def __len__(self) -> int:
        return self._size

    def __getitem__(self, index: int) -> Episode:
        if not -self._size <= index < self._size:
            raise IndexError(f"episode {index} outside SynthAVS {self.split!r} of {self._size}")
        return generate_episode(self.split, index % self._size, self.seed)

    def __iter__(self) -> Iterator[Episode]:
        return (self[i] for i in range(self._size))
