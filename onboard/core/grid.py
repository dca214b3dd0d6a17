"""Grid geometry: the 24x24 reference cells over the 512 px satellite frame, and a general
n x n grid over a georeferenced lat/lon box.

Conventions (reference section 1): pixel positions are [row, col]; row 0 is north (max_lat);
cell (r, c) has row index r (image y) and column index c (image x).
Geodesy goes through pyproj (no hand-written formulas).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
from pyproj import Geod, Transformer

FRAME_PX = 512
GRID_N = 24
SENSOR_HALF_PX = 11  # window rows [y-11, y+11) x cols [x-11, x+11): 22x22 px
BORDER_PX = 2  # the outer 2-px frame border is obstacle: never observed


@lru_cache(maxsize=16)
def cell_centres_px(n: int = GRID_N, frame_px: int = FRAME_PX) -> np.ndarray:
    """Cell-centre pixel coordinate on one axis, exactly the reference's values.

    The published centres (11, 32, 53, 75, ..., 479, 500) are linspace(half, (frame_px - 1) - half)
    rounded: the reference spaces them over pixel *indices* 0..511, not over 0..512, so the plain
    linspace(half, frame_px - half) would give 139 instead of 138 at index 6 and 501 at the end.
    """
    half = 0.5 * frame_px / n
    centres = np.round(np.linspace(half, (frame_px - 1) - half, n)).astype(np.int64)
    centres.flags.writeable = False  # cached and shared: read-only
    return centres


CELL_CENTRES = cell_centres_px()


def cell_of_pixel(row: float, col: float, n: int = GRID_N, frame_px: int = FRAME_PX) -> tuple[int, int]:
    """Cell holding a pixel, as the reference metric does: (int(row*n/frame), int(col*n/frame))."""
    r = min(max(int(row * n / frame_px), 0), n - 1)
    c = min(max(int(col * n / frame_px), 0), n - 1)
    return r, c


def nearest_cell(row: float, col: float, n: int = GRID_N, frame_px: int = FRAME_PX) -> tuple[int, int]:
    """Grid node nearest to a pixel (used to snap start positions)."""
    centres = cell_centres_px(n, frame_px)
    return int(np.argmin(np.abs(centres - row))), int(np.argmin(np.abs(centres - col)))


@dataclass(frozen=True)
class GeoBounds:
    min_lat: float
    max_lat: float
    min_lon: float
    max_lon: float

    def __post_init__(self) -> None:
        vals = (self.min_lat, self.max_lat, self.min_lon, self.max_lon)
        if not all(np.isfinite(v) for v in vals):
            raise ValueError(f"geo bounds must be finite, got {vals}")
        if not (-90 <= self.min_lat < self.max_lat <= 90):
            raise ValueError(f"need -90 <= min_lat < max_lat <= 90, got {self.min_lat}, {self.max_lat}")
        if not (-180 <= self.min_lon < self.max_lon <= 180):
            raise ValueError(f"need -180 <= min_lon < max_lon <= 180, got {self.min_lon}, {self.max_lon}")

    @classmethod
    def from_dict(cls, d: Mapping[str, float]) -> GeoBounds:
        return cls(float(d["min_lat"]), float(d["max_lat"]), float(d["min_lon"]), float(d["max_lon"]))

    @property
    def centre(self) -> tuple[float, float]:
        return 0.5 * (self.min_lat + self.max_lat), 0.5 * (self.min_lon + self.max_lon)

    def contains(self, lat: float, lon: float, margin_deg: float = 0.0) -> bool:
        return (
            self.min_lat - margin_deg <= lat <= self.max_lat + margin_deg
            and self.min_lon - margin_deg <= lon <= self.max_lon + margin_deg
        )

    def polygon(self) -> list[tuple[float, float]]:
        """Corners as (lat, lon), clockwise from north-west."""
        return [
            (self.max_lat, self.min_lon),
            (self.max_lat, self.max_lon),
            (self.min_lat, self.max_lon),
            (self.min_lat, self.min_lon),
        ]


class GeoGrid:
    """An n x n grid over a lat/lon box rendered as a `frame_px` square image.

    Pixel <-> lat/lon is linear in lat/lon (the image is a plate-carree tile, as AVS-Bench's
    Sentinel-2 crops are); local metres are an azimuthal-equidistant projection (pyproj) about
    the box centre: x east, y north.
    """

    def __init__(self, bounds: GeoBounds, n: int = GRID_N, frame_px: int = FRAME_PX) -> None:
        if n < 2 or frame_px < n:
            raise ValueError(f"need n >= 2 and frame_px >= n, got n={n}, frame_px={frame_px}")
        self.bounds = bounds
        self.n = n
        self.frame_px = frame_px
        lat0, lon0 = bounds.centre
        aeqd = f"+proj=aeqd +lat_0={lat0} +lon_0={lon0} +datum=WGS84 +units=m +no_defs"
        self._to_local = Transformer.from_crs("EPSG:4326", aeqd, always_xy=True)
        self._to_geo = Transformer.from_crs(aeqd, "EPSG:4326", always_xy=True)
        self._geod = Geod(ellps="WGS84")

    @cached_property
    def centres_px(self) -> np.ndarray:
        return cell_centres_px(self.n, self.frame_px)

    # pixel <-> geo -------------------------------------------------------------------------
    def pixel_to_latlon(self, row: float, col: float) -> tuple[float, float]:
        b = self.bounds
        lat = b.max_lat - (row / self.frame_px) * (b.max_lat - b.min_lat)
        lon = b.min_lon + (col / self.frame_px) * (b.max_lon - b.min_lon)
        return float(lat), float(lon)

    def latlon_to_pixel(self, lat: float, lon: float) -> tuple[float, float]:
        b = self.bounds
        row = (b.max_lat - lat) / (b.max_lat - b.min_lat) * self.frame_px
        col = (lon - b.min_lon) / (b.max_lon - b.min_lon) * self.frame_px
        return float(row), float(col)

    # cell <-> pixel / geo ------------------------------------------------------------------
    def cell_to_pixel(self, cell: tuple[int, int]) -> tuple[int, int]:
        self._check_cell(cell)
        return int(self.centres_px[cell[0]]), int(self.centres_px[cell[1]])

    def pixel_to_cell(self, row: float, col: float) -> tuple[int, int]:
        return cell_of_pixel(row, col, self.n, self.frame_px)

    def cell_to_latlon(self, cell: tuple[int, int]) -> tuple[float, float]:
        return self.pixel_to_latlon(*self.cell_to_pixel(cell))

    def latlon_to_cell(self, lat: float, lon: float) -> tuple[int, int] | None:
        """Cell holding a lat/lon, or None outside the box."""
        if not self.bounds.contains(lat, lon):
            return None
        return self.pixel_to_cell(*self.latlon_to_pixel(lat, lon))

    # geo <-> local metres ------------------------------------------------------------------
    def latlon_to_local(self, lat: float, lon: float) -> tuple[float, float]:
        """(east_m, north_m) from the box centre."""
        x, y = self._to_local.transform(lon, lat)
        return float(x), float(y)

    def local_to_latlon(self, east_m: float, north_m: float) -> tuple[float, float]:
        lon, lat = self._to_geo.transform(east_m, north_m)
        return float(lat), float(lon)

    def distance_m(self, a: tuple[float, float], b: tuple[float, float]) -> float:
        """Geodesic distance between two (lat, lon) points."""
        _, _, d = self._geod.inv(a[1], a[0], b[1], b[0])
        return float(d)

    def size_m(self) -> tuple[float, float]:
        """(width east-west, height north-south) of the box in metres, at its centre lines."""
        b = self.bounds
        lat0, lon0 = b.centre
        return self.distance_m((lat0, b.min_lon), (lat0, b.max_lon)), self.distance_m(
            (b.min_lat, lon0), (b.max_lat, lon0)
        )

    def _check_cell(self, cell: tuple[int, int]) -> None:
        r, c = cell
        if not (0 <= r < self.n and 0 <= c < self.n):
            raise ValueError(f"cell {cell} outside the {self.n}x{self.n} grid")
