"""Detections from an external detector process: JSON lines over UDP on 127.0.0.1.

One JSON object per line (a datagram may carry several lines):
  {"t": 12.5, "conf": 0.91, "lat": -33.81, "lon": 151.20, "id": "car-3"}
or, for a detection in image space with the camera pose at capture,
  {"t": 12.5, "conf": 0.91, "pixel": [u, v],
   "pose": {"lat": .., "lon": .., "rel_alt_m": 60, "roll_deg": 0, "pitch_deg": 0, "yaw_deg": 90}}
("id" optional; "camera": {"fx", "fy", "cx", "cy"} optional, else the mission's camera).
Lines that are not such objects are counted as garbage and ignored: a bad detector can never
stop the mission.
"""

from __future__ import annotations

import asyncio
import errno
import json
import math
import socket
from typing import Any

from onboard.config import CameraConfig
from onboard.errors import UserError
from onboard.perception.detections import Detection, DetectionSource
from onboard.perception.georef import pixel_to_latlon
from onboard.vehicle.base import Telemetry

MAX_PENDING = 10_000  # bound the buffer if nobody collects (oldest dropped)
BIND_ERRORS = {
    errno.EADDRINUSE: "is already in use by another process",
    errno.EACCES: "is not allowed for this user",
}


def _finite(x: object) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise ValueError(f"not a finite number: {x!r}")
    return float(x)


def parse_detection_line(line: str, camera: CameraConfig) -> Detection:
    """One JSON line -> Detection (raises ValueError on anything malformed)."""
    obj = json.loads(line)
    if not isinstance(obj, dict):
        raise ValueError("not a JSON object")
    conf = _finite(obj.get("conf"))
    stamp = _finite(obj.get("t"))
    track = obj.get("id")
    track = None if track is None else str(track)
    if "lat" in obj or "lon" in obj:
        lat, lon = _finite(obj.get("lat")), _finite(obj.get("lon"))
    else:
        pixel, pose = obj.get("pixel"), obj.get("pose")
        if not (isinstance(pixel, list) and len(pixel) == 2 and isinstance(pose, dict)):
            raise ValueError("needs lat/lon, or pixel [u, v] with pose")
        cam = obj.get("camera")
        if cam is not None:
            if not isinstance(cam, dict):
                raise ValueError("camera must be an object")
            camera = CameraConfig(**{k: _finite(cam.get(k)) for k in ("fx", "fy", "cx", "cy")})
            if not (camera.fx > 0 and camera.fy > 0):
                raise ValueError("camera fx and fy must be > 0")
        roll, pitch, yaw = (_finite(pose.get(k, 0.0)) for k in ("roll_deg", "pitch_deg", "yaw_deg"))
        u, v = _finite(pixel[0]), _finite(pixel[1])
        at = {k: _finite(pose.get(k)) for k in ("lat", "lon", "rel_alt_m")}
        ll = pixel_to_latlon(u, v, camera, at["lat"], at["lon"], at["rel_alt_m"], (roll, pitch, yaw))
        if ll is None:
            raise ValueError("pixel ray does not reach the ground")
        lat, lon = ll
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise ValueError("lat/lon out of range")
    return Detection(lat, lon, conf, stamp, track)


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, source: UdpDetectionSource) -> None:
        self.source = source

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        self.source.feed(data)


class UdpDetectionSource(DetectionSource):
    """Listens on 127.0.0.1:`port` (port 0 picks a free one; see `.port` after `bind` or start).

    `bind()` takes the port at once, so a port in use is a one-line `UserError` before the flight
    (`searchtta run` calls it while assembling the mission); `start` binds if nobody did.
    """

    def __init__(self, port: int, camera: CameraConfig, host: str = "127.0.0.1") -> None:
        super().__init__()
        self.host, self.port, self.camera = host, port, camera
        self._pending: list[Detection] = []
        self._transport: asyncio.DatagramTransport | None = None
        self._sock: socket.socket | None = None

    def bind(self) -> None:
        """Open and bind the UDP socket now; a port in use (or not allowed) is a UserError naming it."""
        if self._sock is not None or self._transport is not None:
            return
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((self.host, self.port))
        except OSError as exc:
            sock.close()
            why = BIND_ERRORS.get(exc.errno or 0, f"cannot be bound ({exc.strerror or exc})")
            raise UserError(
                f"detections.udp_port: UDP port {self.port} on {self.host} {why}; stop that process or "
                "choose another detections.udp_port"
            ) from None
        sock.setblocking(False)
        self._sock = sock
        self.port = sock.getsockname()[1]

    def close(self) -> None:
        """Release a socket that `bind` took but no `start` used (idempotent)."""
        if self._sock is not None and self._transport is None:
            self._sock.close()
        self._sock = None

    def feed(self, data: bytes) -> None:
        for raw in data.splitlines():
            if not raw.strip():
                continue
            try:
                det = parse_detection_line(raw.decode("utf-8"), self.camera)
            except (ValueError, TypeError, UnicodeDecodeError):
                self.stats.garbage += 1
                continue
            self.stats.received += 1
            self._pending.append(det)
        if len(self._pending) > MAX_PENDING:
            del self._pending[: len(self._pending) - MAX_PENDING]

    async def start(self) -> None:
        self.bind()
        loop = asyncio.get_running_loop()
        self._transport, _ = await loop.create_datagram_endpoint(lambda: _Protocol(self), sock=self._sock)

    async def stop(self) -> None:
        if self._transport is not None:
            self._transport.close()  # closes the socket too
            self._transport = None
        self._sock = None

    async def collect(self, telemetry: Telemetry) -> list[Detection]:
        out, self._pending = self._pending, []
        return out
