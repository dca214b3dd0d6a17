"""Pinhole georeferencing onto flat ground with the vehicle attitude."""

from __future__ import annotations

import math

import pytest
from pyproj import Geod

from onboard.config import CameraConfig
from onboard.perception.georef import pixel_ground_offset, pixel_to_latlon

CAM = CameraConfig(fx=1000.0, fy=1000.0, cx=640.0, cy=360.0)


def test_principal_point_is_straight_below_when_level():
    assert pixel_ground_offset(640, 360, CAM, 50.0, (0, 0, 0)) == pytest.approx((0.0, 0.0))


def test_image_top_is_ahead_and_right_is_starboard():
    north, east = pixel_ground_offset(640, 360 - 100, CAM, 50.0, (0, 0, 0))  # 100 px up, heading north
    assert north == pytest.approx(5.0) and east == pytest.approx(0.0, abs=1e-9)  # 50 m * 100/1000
    north, east = pixel_ground_offset(640 + 200, 360, CAM, 50.0, (0, 0, 90))  # 200 px right, heading east
    assert north == pytest.approx(-10.0) and east == pytest.approx(0.0, abs=1e-9)  # right of east is south


def test_pitch_and_roll_tilt_the_ray():
    north, east = pixel_ground_offset(640, 360, CAM, 50.0, (0, 10, 0))  # nose up: the belly faces forward
    assert north == pytest.approx(50.0 * math.tan(math.radians(10))) and east == pytest.approx(0.0, abs=1e-9)
    north, east = pixel_ground_offset(640, 360, CAM, 50.0, (10, 0, 0))  # right wing down: ray goes left
    assert east == pytest.approx(-50.0 * math.tan(math.radians(10)))


def test_rays_that_miss_the_ground():
    assert pixel_ground_offset(640, 360, CAM, 50.0, (0, 95, 0)) is None  # camera looks above the horizon
    assert pixel_ground_offset(640, 360, CAM, 0.0, (0, 0, 0)) is None


def test_latlon_matches_geodesic_offset():
    lat, lon = pixel_to_latlon(640 + 300, 360 - 400, CAM, -33.8, 151.2, 60.0, (0, 0, 30))
    _, _, dist = Geod(ellps="WGS84").inv(151.2, -33.8, lon, lat)
    assert dist == pytest.approx(60.0 * math.hypot(0.3, 0.4), rel=1e-6)
