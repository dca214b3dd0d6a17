"""PX4 flight modes as they appear on MAVLink: HEARTBEAT.custom_mode = main << 16 | sub << 24.

Names follow MAVSDK's `telemetry.FlightMode` member names, so the test vehicle, the MAVSDK
adapter and the runtime all speak of the same strings (HOLD, OFFBOARD, RETURN_TO_LAUNCH, ...).
"""

from __future__ import annotations

# PX4 main modes (px4_custom_mode.h)
MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7

# PX4 AUTO sub modes
SUB_AUTO_READY = 1
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_MISSION = 4
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6

# name -> (main, sub)
MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (MAIN_MANUAL, 0),
    "ALTCTL": (MAIN_ALTCTL, 0),
    "POSCTL": (MAIN_POSCTL, 0),
    "ACRO": (MAIN_ACRO, 0),
    "STABILIZED": (MAIN_STABILIZED, 0),
    "OFFBOARD": (MAIN_OFFBOARD, 0),
    "READY": (MAIN_AUTO, SUB_AUTO_READY),
    "TAKEOFF": (MAIN_AUTO, SUB_AUTO_TAKEOFF),
    "HOLD": (MAIN_AUTO, SUB_AUTO_LOITER),
    "MISSION": (MAIN_AUTO, SUB_AUTO_MISSION),
    "RETURN_TO_LAUNCH": (MAIN_AUTO, SUB_AUTO_RTL),
    "LAND": (MAIN_AUTO, SUB_AUTO_LAND),
}
_BY_PAIR = {pair: name for name, pair in MODES.items()}


def custom_mode(name: str) -> int:
    main, sub = MODES[name]
    return (main << 16) | (sub << 24)


def mode_name(custom: int) -> str:
    main = (custom >> 16) & 0xFF
    sub = (custom >> 24) & 0xFF
    if main != MAIN_AUTO:
        sub = 0
    return _BY_PAIR.get((main, sub), "UNKNOWN")


def mode_from_main_sub(main: int, sub: int) -> str | None:
    """Mode named by DO_SET_MODE params 2/3 (None when PX4 has no such mode)."""
    if main != MAIN_AUTO:
        sub = 0
    return _BY_PAIR.get((int(main), int(sub)))
