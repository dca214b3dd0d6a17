"""Land cover of a SynthAVS tile: a 512x512 class map with plausible spatial structure.

Smooth patches come from argmax over per-class smooth noise fields; water arrives as a
lake/sea shoreline (a thresholded smooth field with a directional gradient) and as rivers
(smooth random polylines); urban areas are a blob cut into rotated blocks by a road grid,
plus a few rural roads crossing the tile. Everything is numpy/OpenCV and driven by one
`numpy.random.Generator`, so a tile is a pure function of its generator state.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

TILE_PX = 512

# Land-cover classes (uint8 codes in the class map).
WATER, FOREST, GRASSLAND, CROPLAND, BARE, URBAN = range(6)
CLASS_NAMES: tuple[str, ...] = ("water", "forest", "grassland", "cropland", "bare", "urban")
N_CLASSES = len(CLASS_NAMES)
# Edge features (distance bands around class boundaries), used by species habitats.
EDGE_NAMES: tuple[str, ...] = ("shore", "forest_edge")
SHORE_PX = 18  # land within ~90 m of water counts as shore
FOREST_EDGE_PX = 10  # both sides of a forest boundary, ~50 m

_LAND_CLASSES = (FOREST, GRASSLAND, CROPLAND, BARE)


def smooth_noise(
    rng: np.random.Generator, scale_px: float, size: int = TILE_PX, octaves: int = 1
) -> np.ndarray:
    """Zero-mean, unit-std smooth random field whose features are ~`scale_px` wide.

    Bicubic upsampling of a coarse Gaussian lattice (value noise); extra octaves add detail
    at half the scale and half the amplitude each. Octaves are summed at a working resolution
    just fine enough for the smallest one, then resized once (speed: a tile needs many fields).
    """
    finest = max(2.0, scale_px / 2 ** (octaves - 1))
    work = int(min(size, max(16, np.ceil(size * 4.0 / finest))))
    field: np.ndarray = np.zeros((work, work), np.float32)
    amp, scale = 1.0, float(scale_px)
    for _ in range(octaves):
        n = max(2, int(round(size / scale)) + 1)
        lattice = rng.standard_normal((n, n)).astype(np.float32)
        field += amp * cv2.resize(lattice, (work, work), interpolation=cv2.INTER_CUBIC)
        amp *= 0.5
        scale = max(2.0, scale * 0.5)
    if work != size:
        field = cv2.resize(field, (size, size), interpolation=cv2.INTER_LINEAR)
    field -= field.mean()
    std = float(field.std())
    return field / std if std > 1e-6 else field


def fine_noise(rng: np.random.Generator, sigma_px: float, size: int = TILE_PX) -> np.ndarray:
    """Unit-std Gaussian-blurred white noise (grain a few pixels wide)."""
    white = rng.standard_normal((size, size), dtype=np.float32)
    field = cv2.GaussianBlur(white, (0, 0), sigma_px, borderType=cv2.BORDER_REFLECT_101)
    std = float(field.std())
    return field / std if std > 1e-6 else field


@dataclass(frozen=True)
class LandcoverPrior:
    """How much of each thing a tile tends to have (episode-level knobs)."""

    land_bias: tuple[float, float, float, float]  # forest, grassland, cropland, bare (logit offsets)
    water_body: bool
    river: bool
    urban: bool
    urban_size: float = 0.25  # fraction of the tile the urban blob aims for


@dataclass(frozen=True)
class Landcover:
    classes: np.ndarray  # (512, 512) uint8 class codes
    urban_grid: tuple[float, float, float, float]  # angle (rad), block px, road px, phase
    water_depth: np.ndarray  # (512, 512) float32: px distance from land inside water, 0 on land
    rural_roads: np.ndarray  # (512, 512) bool: roads outside the urban blob (class URBAN, drawn as road)

    def fractions(self) -> np.ndarray:
        return np.bincount(self.classes.ravel(), minlength=N_CLASSES)[:N_CLASSES] / self.classes.size


@lru_cache(maxsize=2)
def pixel_grid(size: int = TILE_PX) -> tuple[np.ndarray, np.ndarray]:
    """(yy, xx) float32 pixel coordinates, shared read-only."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    yy.flags.writeable = False
    xx.flags.writeable = False
    return yy, xx


def rotated_coords(angle: float, size: int = TILE_PX) -> tuple[np.ndarray, np.ndarray]:
    yy, xx = pixel_grid(size)
    c, s = np.float32(np.cos(angle)), np.float32(np.sin(angle))
    return c * xx + s * yy, -s * xx + c * yy


def _smooth_path(rng: np.random.Generator, size: int = TILE_PX) -> np.ndarray:
    """A meandering polyline entering on one side of the tile and leaving on another."""
    side_a, side_b = rng.choice(4, size=2, replace=False)

    def point_on(side: int) -> np.ndarray:
        t = rng.uniform(0.15, 0.85) * size
        return np.array([(t, -20.0), (size + 20.0, t), (t, size + 20.0), (-20.0, t)][side])

    a, b = point_on(side_a), point_on(side_b)
    n = 48
    ts = np.linspace(0.0, 1.0, n)[:, None]
    line = a[None] * (1 - ts) + b[None] * ts
    normal = np.array([-(b - a)[1], (b - a)[0]]) / (np.linalg.norm(b - a) + 1e-9)
    lattice = rng.standard_normal(6) * size * 0.08
    wiggle = np.interp(np.linspace(0, 5, n), np.arange(6), lattice) * np.sin(np.pi * ts[:, 0])
    points: np.ndarray = (line + wiggle[:, None] * normal[None]).astype(np.int32)
    return points


def generate_landcover(rng: np.random.Generator, prior: LandcoverPrior, size: int = TILE_PX) -> Landcover:
    # Land: argmax over smooth per-class fields gives patches with organic boundaries.
    fields = np.stack([smooth_noise(rng, rng.uniform(90, 170), size, octaves=3) for _ in _LAND_CLASSES])
    fields += np.asarray(prior.land_bias, np.float32)[:, None, None]
    classes = np.asarray(_LAND_CLASSES, np.uint8)[np.argmax(fields, axis=0)]

    # Urban blob cut into blocks by a rotated road grid.
    angle = float(rng.uniform(0, np.pi / 2))
    block_px = float(rng.uniform(34, 60))
    road_px = float(rng.uniform(4, 7))
    phase = float(rng.uniform(0, block_px))
    if prior.urban:
        blob = smooth_noise(rng, rng.uniform(120, 220), size, octaves=2)
        cy, cx = rng.uniform(0.2, 0.8, size=2) * size
        yy, xx = pixel_grid(size)
        radial = np.sqrt((yy - cy) ** 2 + (xx - cx) ** 2) / size
        score = blob * 0.35 - radial * 3.0
        thresh = np.quantile(score, 1.0 - prior.urban_size)
        classes[score > thresh] = URBAN
    # Rural roads: one or two straight-ish roads crossing the tile.
    roads = np.zeros((size, size), np.uint8)
    for _ in range(int(rng.integers(0, 3))):
        cv2.polylines(roads, [_smooth_path(rng, size)[:, None, :]], False, 1, int(rng.integers(3, 6)))
    rural_roads = (roads > 0) & (classes != URBAN)
    classes[rural_roads] = URBAN

    # Water: a shoreline (lake / sea edge) and/or a river.
    water = np.zeros((size, size), bool)
    if prior.water_body:
        theta = rng.uniform(0, 2 * np.pi)
        u, _ = rotated_coords(theta, size)
        u = (u - u.min()) / (u.max() - u.min())
        field = smooth_noise(rng, rng.uniform(80, 160), size, octaves=3) * 0.12 + u
        water |= field > np.quantile(field, 1.0 - rng.uniform(0.15, 0.4))
    if prior.river:
        river = np.zeros((size, size), np.uint8)
        cv2.polylines(river, [_smooth_path(rng, size)[:, None, :]], False, 1, int(rng.integers(7, 16)))
        water |= river.astype(bool)
    classes[water] = WATER
    rural_roads &= ~water

    depth = np.zeros((size, size), np.float32)
    if water.any():
        depth = cv2.distanceTransform(water.astype(np.uint8), cv2.DIST_L2, 5).astype(np.float32)
    return Landcover(
        classes=classes,
        urban_grid=(angle, block_px, road_px, phase),
        water_depth=depth,
        rural_roads=rural_roads,
    )


def edge_masks(classes: np.ndarray) -> dict[str, np.ndarray]:
    """Float masks in [0, 1] of the edge features: shore (land near water), forest edge."""
    water = (classes == WATER).astype(np.uint8)
    land = 1 - water
    if water.any():
        dist_to_water = cv2.distanceTransform(land, cv2.DIST_L2, 5)
        shore = (land > 0) & (dist_to_water <= SHORE_PX)
    else:
        shore = np.zeros(classes.shape, bool)
    forest = (classes == FOREST).astype(np.uint8)
    if forest.any() and not forest.all():
        d_out = cv2.distanceTransform(1 - forest, cv2.DIST_L2, 5)
        d_in = cv2.distanceTransform(forest, cv2.DIST_L2, 5)
        forest_edge = np.where(forest > 0, d_in, d_out) <= FOREST_EDGE_PX
        forest_edge &= water == 0
    else:
        forest_edge = np.zeros(classes.shape, bool)
    return {"shore": shore.astype(np.float32), "forest_edge": forest_edge.astype(np.float32)}
