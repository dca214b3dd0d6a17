"""Render a land-cover map as a plausible ~5 m/px RGB "satellite" tile.

Each class has its own colour and texture so an encoder can tell them apart from pixels
alone: water is dark and smooth (darker with depth), forest dark green with a grainy canopy,
grassland a light, softly varying green, cropland rectangular parcels with row stripes,
bare ground tan with speckle, urban a road grid with roofs of mixed colours. A gentle
illumination gradient and a slight blur (sensor PSF) tie the tile together.
"""

from __future__ import annotations

import cv2
import numpy as np

from onboard.sim.synthavs.landcover import (
    BARE,
    CROPLAND,
    FOREST,
    GRASSLAND,
    N_CLASSES,
    TILE_PX,
    URBAN,
    WATER,
    Landcover,
    fine_noise,
    pixel_grid,
    smooth_noise,
)

# Base RGB per class, and texture amplitudes (fine grain, mid mottling, coarse drift).
_BASE_RGB = np.zeros((N_CLASSES, 3), np.float32)
_BASE_RGB[WATER] = (38, 62, 84)
_BASE_RGB[FOREST] = (40, 72, 38)
_BASE_RGB[GRASSLAND] = (118, 146, 78)
_BASE_RGB[CROPLAND] = (150, 150, 90)
_BASE_RGB[BARE] = (176, 156, 124)
_BASE_RGB[URBAN] = (128, 126, 122)
_TEXTURE_AMP = np.zeros((N_CLASSES, 3), np.float32)  # fine, mid, coarse (fraction of base)
_TEXTURE_AMP[WATER] = (0.015, 0.03, 0.05)
_TEXTURE_AMP[FOREST] = (0.10, 0.12, 0.08)
_TEXTURE_AMP[GRASSLAND] = (0.04, 0.08, 0.07)
_TEXTURE_AMP[CROPLAND] = (0.04, 0.03, 0.03)
_TEXTURE_AMP[BARE] = (0.10, 0.07, 0.08)
_TEXTURE_AMP[URBAN] = (0.06, 0.03, 0.03)

_CROWN_AMP = np.zeros(N_CLASSES, np.float32)
_CROWN_AMP[FOREST] = 0.22
_ROAD_RGB = np.array((150, 146, 138), np.float32)
_SHALLOW_RGB = np.array((64, 92, 96), np.float32)
_YARD_RGB = np.array((104, 116, 92), np.float32)

_CROP_PALETTE = np.array(
    [(96, 132, 56), (170, 160, 84), (150, 118, 80), (120, 150, 70), (196, 180, 110), (110, 100, 70)],
    np.float32,
)
_ROOF_PALETTE = np.array(
    [(150, 150, 148), (176, 96, 72), (200, 198, 190), (112, 110, 108), (160, 120, 96), (90, 92, 98)],
    np.float32,
)


def _hash_cells(a: np.ndarray, b: np.ndarray, salt: int, modulo: int) -> np.ndarray:
    h = (a.astype(np.int64) * 73856093) ^ (b.astype(np.int64) * 19349663) ^ np.int64(salt)
    cells: np.ndarray = (np.abs(h) % modulo).astype(np.int64)
    return cells


def _rotate(angle: float, ys: np.ndarray, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c, s = np.float32(np.cos(angle)), np.float32(np.sin(angle))
    return c * xs + s * ys, -s * xs + c * ys


def _cropland_rgb(rng: np.random.Generator, ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
    """(n, 3) colours of the cropland pixels (ys, xs): parcels with row stripes and dark margins."""
    u, v = _rotate(float(rng.uniform(0, np.pi)), ys, xs)
    fw, fh = rng.uniform(40, 90), rng.uniform(30, 70)
    pu, pv = np.floor(u / fw), np.floor(v / fh)
    salt = int(rng.integers(0, 2**31))
    rgb: np.ndarray = _CROP_PALETTE[_hash_cells(pu, pv, salt, len(_CROP_PALETTE))]
    stripes = np.sin(u * np.float32(2 * np.pi / rng.uniform(3.0, 5.0)))
    margin = np.minimum(u - pu * fw, v - pv * fh) < 1.5  # hedges / tracks
    rgb *= ((1.0 + 0.06 * stripes) * (1.0 - 0.25 * margin))[:, None]
    return rgb


def _urban_rgb(rng: np.random.Generator, lc: Landcover, ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
    """(n, 3) colours of the urban pixels: road grid, roofs of mixed colours, yards."""
    angle, block_px, road_px, phase = lc.urban_grid
    u, v = _rotate(angle, ys, xs)
    u, v = u + phase, v + phase
    bu, bv = np.floor(u / block_px), np.floor(v / block_px)
    road = ((u - bu * block_px) < road_px) | ((v - bv * block_px) < road_px)
    lot = block_px / float(rng.integers(3, 6))
    lu, lv = np.floor(u / lot), np.floor(v / lot)
    salt = int(rng.integers(0, 2**31))
    rgb: np.ndarray = _ROOF_PALETTE[_hash_cells(lu, lv, salt, len(_ROOF_PALETTE))]
    gap = ((u - lu * lot) < 2.0) | ((v - lv * lot) < 2.0)
    yard = _hash_cells(lu, lv, salt + 1, 5) == 0
    rgb[gap | yard] = _YARD_RGB
    rgb[road] = _ROAD_RGB * 0.7
    return rgb


def render_tile(rng: np.random.Generator, lc: Landcover, size: int = TILE_PX) -> np.ndarray:
    """(size, size, 3) uint8 RGB tile for the land cover `lc`."""
    cls = lc.classes
    fine = fine_noise(rng, 1.0, size)
    crowns = fine_noise(rng, 1.6, size)
    mid = smooth_noise(rng, 10.0, size, octaves=2)
    coarse = smooth_noise(rng, 90.0, size, octaves=2)
    # Per-episode colour jitter (season, sensor): a small multiplicative tint per class.
    tint = 1.0 + rng.normal(0.0, 0.05, size=(N_CLASSES, 3)).astype(np.float32)
    base = np.take(_BASE_RGB * tint, cls, axis=0)
    texture = np.take(_TEXTURE_AMP[:, 0], cls) * fine
    texture += np.take(_TEXTURE_AMP[:, 1], cls) * mid
    texture += np.take(_TEXTURE_AMP[:, 2], cls) * coarse
    texture += np.take(_CROWN_AMP, cls) * crowns  # canopy: bright crowns, dark gaps

    ys, xs = np.nonzero(cls == CROPLAND)
    if ys.size:
        base[ys, xs] = _cropland_rgb(rng, ys.astype(np.float32), xs.astype(np.float32)) * tint[CROPLAND]
    ys, xs = np.nonzero(cls == URBAN)
    if ys.size:
        base[ys, xs] = _urban_rgb(rng, lc, ys.astype(np.float32), xs.astype(np.float32)) * tint[URBAN]
    if lc.rural_roads.any():
        np.copyto(base, _ROAD_RGB * tint[URBAN], where=lc.rural_roads[..., None])
    if lc.water_depth.any():
        # Shallow water near the shore is lighter and greener than deep water.
        shallow = (cls == WATER) * (1.0 - np.clip(lc.water_depth * (1.0 / 40.0), 0.0, 1.0))
        base += shallow[..., None] * (_SHALLOW_RGB - base)

    yy, xx = pixel_grid(size)
    gx, gy = rng.uniform(-0.06, 0.06, size=2) / size
    texture += 1.0 + gx * (xx - 0.5 * size) + gy * (yy - 0.5 * size)  # illumination gradient
    base *= texture[..., None]
    rgb = cv2.GaussianBlur(base, (0, 0), 0.6)
    return np.clip(rgb, 0, 255).astype(np.uint8)
