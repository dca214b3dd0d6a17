"""Fusion: duplicates count once; outside, low-confidence and non-finite detections are dropped."""

from __future__ import annotations

import math

from onboard.core.grid import GeoBounds, GeoGrid
from onboard.perception.detections import Detection
from onboard.perception.fusion import Fusion

GRID = GeoGrid(GeoBounds(-33.81, -33.79, 151.19, 151.21))


def det(lat, lon, conf=0.9, track=None):
    return Detection(lat, lon, conf, 0.0, track)


def test_a_target_seen_twice_counts_once():
    f = Fusion(GRID, min_confidence=0.5, dedupe_radius_m=5.0)
    m1 = f.fuse([det(-33.80, 151.20), det(-33.80 + 1e-5, 151.20)], step=1, cell=(12, 12))  # ~1 m apart
    m2 = f.fuse([det(-33.80, 151.20 + 2e-5)], step=2, cell=(12, 12))  # ~2 m away, later step
    m3 = f.fuse([det(-33.80 + 1e-3, 151.20)], step=3, cell=(11, 12))  # ~111 m away: a new target
    assert (m1.new_targets, m2.new_targets, m3.new_targets) == (1, 0, 1)
    assert f.stats.duplicates == 2 and f.stats.accepted == 2


def test_track_ids_dedupe_regardless_of_distance():
    f = Fusion(GRID)
    assert f.fuse([det(-33.80, 151.20, track="a")], 1, (0, 0)).new_targets == 1
    assert f.fuse([det(-33.805, 151.205, track="a")], 2, (0, 0)).new_targets == 0
    assert f.fuse([det(-33.80, 151.20, track="b")], 3, (0, 0)).new_targets == 1  # same place, other id


def test_dropped_detections_are_counted_by_reason():
    f = Fusion(GRID, min_confidence=0.5)
    dropped = [
        det(-33.80, 151.20, conf=0.3),  # low confidence
        det(-33.70, 151.20),  # outside the area
        det(math.nan, 151.2),  # invalid
        det(-33.80, 151.20, conf=math.inf),  # invalid
    ]
    m = f.fuse(dropped, 1, (12, 12))
    assert m.new_targets == 0
    assert (f.stats.low_confidence, f.stats.outside_area, f.stats.invalid) == (1, 1, 2)
