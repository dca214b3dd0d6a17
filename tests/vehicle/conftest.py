"""Fixtures for the vehicle tests: free loopback ports and sitl-lite vehicles that always stop."""

from __future__ import annotations

import socket
import sys
from pathlib import Path

import pytest

from onboard.vehicle.sitl_lite import SitlLite

# The vehicle tests import helpers as `tests.vehicle.conftest` / `tests.runtime.*`: make the repo root
# importable under plain `pytest` too (not only `python -m pytest`, which adds the working directory).
REPO_ROOT = str(Path(__file__).resolve().parents[2])
if REPO_ROOT not in sys.path:
    sys.path.insert(0, REPO_ROOT)


def pytest_configure(config) -> None:
    config.addinivalue_line(
        "markers", "mavlink: talks MAVLink over UDP on 127.0.0.1 (real MAVSDK / sitl-lite)"
    )


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def udp_port_is_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def sitl_starter() -> tuple[list[SitlLite], object]:
    """(started list, start(**kwargs) -> a running SitlLite on a free port); the caller stops them."""
    started: list[SitlLite] = []

    def start(**kwargs) -> SitlLite:
        kwargs.setdefault("target_port", free_udp_port())
        sitl = SitlLite(**kwargs).start()
        started.append(sitl)
        return sitl

    return started, start


@pytest.fixture
def sitl_factory():
    """start(**kwargs) -> a running SitlLite on a free port (its .target_port); all are stopped after the test."""
    started, start = sitl_starter()
    yield start
    for sitl in started:
        sitl.stop()
        assert sitl._thread is None
        with pytest.raises(OSError):
            sitl.link.sock.getsockname()  # socket closed
