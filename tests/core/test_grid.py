import numpy as np
import pytest

from onboard.core.grid import CELL_CENTRES, GeoBounds, GeoGrid, cell_of_pixel, nearest_cell

REFERENCE_CENTRES = [
    11,
    32,
    53,
    75,
    96,
    117,
    138,
    160,
    181,
    202,
    224,
    245,
    266,
    287,
    309,
    330,
    351,
    373,
    394,
    415,
    436,
    458,
    479,
    500,
]
BOUNDS = GeoBounds(-36.82852419947088, -36.80545577810389, 174.71865417208696, 174.74734582791302)


def test_cell_centres_match_reference():
    assert CELL_CENTRES.tolist() == REFERENCE_CENTRES


def test_cell_of_pixel_and_nearest():
    assert cell_of_pixel(0, 0) == (0, 0)
    assert cell_of_pixel(511, 511) == (23, 23)
    assert cell_of_pixel(21.4, 21.3) == (1, 0)  # int(row*24/512)
    assert nearest_cell(503, 410) == (23, 19)


def test_geogrid_round_trips():
    g = GeoGrid(BOUNDS)
    for cell in [(0, 0), (5, 17), (23, 23)]:
        lat, lon = g.cell_to_latlon(cell)
        assert g.latlon_to_cell(lat, lon) == cell
        e, n = g.latlon_to_local(lat, lon)
        assert np.allclose(g.local_to_latlon(e, n), (lat, lon), atol=1e-9)
    w, h = g.size_m()
    assert 2500 < w < 2620 and 2500 < h < 2620  # ~2.56 km tiles
    assert g.latlon_to_cell(0.0, 0.0) is None
    # north-west corner is row 0, col 0; local metres: x east, y north
    e, n = g.latlon_to_local(*g.cell_to_latlon((0, 0)))
    assert e < 0 < n


@pytest.mark.parametrize("bad", [(1, 0, 0, 1), (0, 1, 2, 1), (float("nan"), 1, 0, 1), (-91, 0, 0, 1)])
def test_bounds_validation(bad):
    with pytest.raises(ValueError):
        GeoBounds(*bad)
