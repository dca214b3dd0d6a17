"""External detector over UDP (127.0.0.1): JSON lines, lat/lon or pixel + pose; garbage is counted."""

from __future__ import annotations

import asyncio
import json
import socket

import pytest

from onboard.config import CameraConfig
from onboard.perception.georef import pixel_to_latlon
from onboard.perception.udp_source import UdpDetectionSource, parse_detection_line
from onboard.vehicle.base import Telemetry

CAM = CameraConfig(fx=1000.0, fy=1000.0, cx=640.0, cy=360.0)


def test_parse_latlon_and_pixel_lines():
    d = parse_detection_line('{"t": 1.5, "conf": 0.8, "lat": -33.8, "lon": 151.2, "id": 7}', CAM)
    assert (d.lat, d.lon, d.confidence, d.stamp, d.track_id) == (-33.8, 151.2, 0.8, 1.5, "7")
    pose = {
        "lat": -33.8,
        "lon": 151.2,
        "rel_alt_m": 40.0,
        "roll_deg": 2.0,
        "pitch_deg": -3.0,
        "yaw_deg": 45.0,
    }
    d = parse_detection_line(json.dumps({"t": 2, "conf": 0.9, "pixel": [700, 300], "pose": pose}), CAM)
    assert (d.lat, d.lon) == pytest.approx(
        pixel_to_latlon(700, 300, CAM, -33.8, 151.2, 40.0, (2.0, -3.0, 45.0))
    )


MALFORMED_LINES = [
    "not json",
    "[1, 2]",
    '{"conf": 0.9, "lat": 1, "lon": 2}',
    '{"t": 1, "conf": "high", "lat": 1, "lon": 2}',
    '{"t": 1, "conf": 0.9, "lat": NaN, "lon": 2}',
    '{"t": 1, "conf": 0.9, "lat": 91, "lon": 2}',
    '{"t": 1, "conf": 0.9, "pixel": [1, 2]}',
    '{"t": 1, "conf": 0.9, "pixel": [640, 360], "pose": {"lat": 1, "lon": 2, "rel_alt_m": 30, "pitch_deg": 100}}',
    # a camera with fx 0 used to raise ZeroDivisionError out of feed() and lose the datagram
    '{"t": 1, "conf": 0.9, "pixel": [640, 360], "pose": {"lat": 1, "lon": 2, "rel_alt_m": 30},'
    ' "camera": {"fx": 0, "fy": 1000, "cx": 640, "cy": 360}}',
]


@pytest.mark.parametrize("line", MALFORMED_LINES)
def test_malformed_lines_raise_value_error(line):
    with pytest.raises((ValueError, TypeError)):
        parse_detection_line(line, CAM)


def test_udp_source_receives_and_counts_garbage():
    async def main():
        src = UdpDetectionSource(port=0, camera=CAM)
        async with src:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                good = json.dumps({"t": 1.0, "conf": 0.9, "lat": -33.8, "lon": 151.2})
                sock.sendto(f"{good}\ngarbage\n\n{good}".encode(), ("127.0.0.1", src.port))
                sock.sendto(b"\xff\xfe not utf8", ("127.0.0.1", src.port))
            finally:
                sock.close()
            for _ in range(200):
                if src.stats.received + src.stats.garbage >= 4:
                    break
                await asyncio.sleep(0.01)
            first = await src.collect(Telemetry())
            second = await src.collect(Telemetry())
        return src, first, second

    src, first, second = asyncio.run(main())
    assert len(first) == 2 and second == []
    assert src.stats.received == 2 and src.stats.garbage == 2
    assert src._transport is None  # closed
