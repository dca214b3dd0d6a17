"""Georeferencing an image pixel onto flat ground with a pinhole camera and the vehicle attitude.

Frames: camera (x right, y down in the image, z along the optical axis); body FRD (x nose,
y right wing, z down); NED. The camera is mounted nadir with the image top towards the nose,
so camera x = body y, camera y = -body x, camera z = body z. Body -> NED is the usual
yaw-pitch-roll (Z-Y-X) rotation. Ground is flat at the home altitude (rel_alt_m above it).
"""

from __future__ import annotations

import math

import numpy as np
from pyproj import Geod

from onboard.config import CameraConfig

_GEOD = Geod(ellps="WGS84")


def body_to_ned(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    r, p, y = (math.radians(a) for a in (roll_deg, pitch_deg, yaw_deg))
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    rotation: np.ndarray = rz @ ry @ rx
    return rotation


def pixel_ground_offset(
    u: float, v: float, camera: CameraConfig, rel_alt_m: float, rpy_deg: tuple[float, float, float]
) -> tuple[float, float] | None:
    """(north_m, east_m) from the point under the camera to where pixel (u, v) meets the ground,
    or None when the ray does not reach the ground (at or above the horizon, or alt <= 0)."""
    if rel_alt_m <= 0:
        return None
    ray_cam = np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0])
    ray_body = np.array([-ray_cam[1], ray_cam[0], ray_cam[2]])
    ray_ned = body_to_ned(*rpy_deg) @ ray_body
    if ray_ned[2] <= 1e-6:
        return None
    t = rel_alt_m / ray_ned[2]
    return float(t * ray_ned[0]), float(t * ray_ned[1])


def pixel_to_latlon(
    u: float,
    v: float,
    camera: CameraConfig,
    lat: float,
    lon: float,
    rel_alt_m: float,
    rpy_deg: tuple[float, float, float],
) -> tuple[float, float] | None:
    """Ground lat/lon seen at pixel (u, v) from a camera at (lat, lon, rel_alt_m) with attitude rpy."""
    off = pixel_ground_offset(u, v, camera, rel_alt_m, rpy_deg)
    if off is None:
        return None
    north, east = off
    dist = math.hypot(north, east)
    if dist < 1e-9:
        return lat, lon
    lon2, lat2, _ = _GEOD.fwd(lon, lat, math.degrees(math.atan2(east, north)), dist)
    return float(lat2), float(lon2)
