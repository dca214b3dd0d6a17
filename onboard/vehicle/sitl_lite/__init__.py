"""sitl-lite: a PX4-compatible MAVLink test vehicle (pymavlink over UDP on 127.0.0.1).

Real MAVSDK talks to it as to PX4 SITL; see `SitlLite` (Python API) and `searchtta sitl-lite`.
"""

from onboard.vehicle.sitl_lite.server import PX4_SITL_HOME, SitlLite, SitlState

__all__ = ["PX4_SITL_HOME", "SitlLite", "SitlState"]
