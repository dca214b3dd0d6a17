from onboard.core.sensor import is_on_border, observed_mask, observing_cells, sensor_window


def test_window_is_22px_around_centre():
    rs, cs = sensor_window((0, 0))
    assert (rs.start, rs.stop, cs.start, cs.stop) == (0, 22, 0, 22)
    rs, cs = sensor_window((23, 6))
    assert (rs.start, rs.stop) == (489, 511) and (cs.start, cs.stop) == (127, 149)


def test_border_never_observed():
    assert is_on_border(1, 300) and is_on_border(300, 510) and not is_on_border(2, 2)
    assert observing_cells(1, 300) == []
    assert observing_cells(1, 300, border=0) == [(0, 14)]


def test_windows_overlap_by_one_pixel():
    # centres 53 and 75: windows [42, 64) and [64, 86) touch; 32 and 53: [21, 43) and [42, 64) overlap at 42
    assert observing_cells(42, 100) == [(1, 4), (2, 4)]
    assert observing_cells(64, 100) == [(3, 4)]


def test_observed_mask_counts_revisits_once():
    m = observed_mask([(0, 0), (0, 0), (0, 1)])
    assert m.sum() == 22 * 22 + 22 * 22 - 22 * 1  # windows [0,22) and [21,43) share column 21
