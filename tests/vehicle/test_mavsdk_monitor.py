"""FaultMonitor on hand-fed telemetry: link loss, takeovers, sticky faults and the way back for
safety commands once the link returns (no MAVLink here; the MAVLink tests fly the same paths)."""

from __future__ import annotations

import pytest

from onboard.clock import RealClock
from onboard.vehicle.base import GeoPoint, VehicleLinkLost, VehicleModeTakeover
from onboard.vehicle.mavsdk_monitor import FaultMonitor, VehicleWatchdogExpired
from onboard.vehicle.mavsdk_telemetry import TelemetryStreams
from tests.fakes.clock import FakeClock  # MAVLink's time base, advanced by the test (no sleeps)


def flying(settle_s: float = 0.0, grace_s: float = 3.5):
    faults = []
    streams = TelemetryStreams(RealClock(), on_change=lambda kind: None, wall=FakeClock())
    mon = FaultMonitor(
        streams, link_timeout_s=3.0, mode_grace_s=grace_s, link_settle_s=settle_s, on_fault=faults.append
    )
    streams.on_change = mon.on_change
    t = streams.telem
    t.connected, t.armed, t.in_air, t.flight_mode = True, True, True, "HOLD"
    t.position = GeoPoint(1.0, 2.0, 20.0)
    streams.last_position_wall = streams.wall()
    return streams, mon, faults


def heartbeat(streams, connected: bool, mode: str | None = None) -> None:
    if mode is not None:
        streams._on_flight_mode(type("Mode", (), {"name": mode})())
    streams._on_connected(connected)
    streams.last_position_wall = streams.wall()


def test_mode_left_after_it_was_shown_is_a_sticky_takeover():
    streams, mon, faults = flying()
    mon.expect({"HOLD"})
    mon.check_mode()
    heartbeat(streams, True, "POSCTL")
    assert isinstance(mon.fault, VehicleModeTakeover) and "POSCTL" in str(mon.fault)
    assert faults == [mon.fault] and mon.expected is None
    for safety in (False, True):
        with pytest.raises(VehicleModeTakeover):
            mon.guard(safety_command=safety)


def test_leaving_a_commanded_mode_already_shown_is_a_takeover_without_grace():
    """A goto from HOLD keeps HOLD: a pilot switch right after it (before any mode poll) trips at
    once, not after the grace period a mode change would get."""
    streams, mon, _ = flying(grace_s=60.0)
    mon.expect({"HOLD"})
    heartbeat(streams, True, "POSCTL")
    assert isinstance(mon.fault, VehicleModeTakeover) and "POSCTL" in str(mon.fault)


def test_commanded_mode_not_shown_yet_gets_a_grace_period():
    streams, mon, _ = flying(grace_s=0.05)
    streams.telem.flight_mode = "TAKEOFF"
    mon.expect({"RETURN_TO_LAUNCH"})
    mon.check_mode()
    assert mon.fault is None  # PX4 may not have switched yet
    streams.wall.advance(0.06)
    mon.check_mode()
    assert isinstance(mon.fault, VehicleModeTakeover)


def test_stale_mode_without_heartbeat_is_link_loss_not_takeover():
    streams, mon, _ = flying()
    mon.expect({"HOLD"})
    mon.check_mode()
    streams.telem.flight_mode = "POSCTL"
    heartbeat(streams, False)
    assert isinstance(mon.fault, VehicleLinkLost) and "no heartbeat" in str(mon.fault)


def test_silent_telemetry_in_flight_is_link_loss_but_not_on_the_ground():
    streams, mon, _ = flying()
    streams.last_position_wall -= 10.0
    streams.telem.armed = False
    mon.check_link()
    assert mon.fault is None
    streams.telem.armed = True
    mon.check_link()
    assert isinstance(mon.fault, VehicleLinkLost) and "no telemetry for" in str(mon.fault)


def test_link_back_lets_safety_commands_through_not_gotos():
    streams, mon, _ = flying(settle_s=0.05)
    mon.expect({"HOLD"})
    mon.check_mode()
    heartbeat(streams, False)
    with pytest.raises(VehicleLinkLost):
        mon.guard(safety_command=True)  # still down
    heartbeat(streams, True, "HOLD")
    with pytest.raises(VehicleLinkLost):
        mon.guard(safety_command=True)  # back, but not settled yet: the mode may be stale
    streams.wall.advance(0.06)
    heartbeat(streams, True, "HOLD")
    mon.guard(safety_command=True)  # RTL / hold / land allowed
    with pytest.raises(VehicleLinkLost):
        mon.guard()  # mission commands stay refused
    # modes are watched again: a pilot switch after the return is a takeover
    mon.expect({"RETURN_TO_LAUNCH", "LAND"})
    heartbeat(streams, True, "RETURN_TO_LAUNCH")
    heartbeat(streams, True, "POSCTL")
    assert isinstance(mon.fault, VehicleModeTakeover)
    with pytest.raises(VehicleModeTakeover):
        mon.guard(safety_command=True)


def test_link_back_with_the_pilot_in_control_stays_hands_off():
    streams, mon, _ = flying()
    mon.expect({"HOLD"})
    mon.check_mode()
    heartbeat(streams, False)
    heartbeat(streams, True, "POSCTL")  # the pilot took over while we could not see it
    with pytest.raises(VehicleModeTakeover, match="link regained with PX4 in POSCTL"):
        mon.guard(safety_command=True)
    assert isinstance(mon.fault, VehicleModeTakeover)


def test_px4_failsafe_rtl_during_the_loss_is_accepted():
    streams, mon, _ = flying()
    mon.expect({"HOLD"})
    heartbeat(streams, False)
    heartbeat(streams, True, "RETURN_TO_LAUNCH")  # NAV_DLL_ACT brought it home meanwhile
    mon.guard(safety_command=True)


def test_watchdog_fault_blocks_gotos_only():
    _, mon, _ = flying()
    mon.fault = VehicleWatchdogExpired("stalled")
    mon.guard(safety_command=True)
    with pytest.raises(VehicleWatchdogExpired):
        mon.guard()


def test_hold_at_touchdown_is_not_a_takeover_even_before_the_landed_state_arrives():
    """Recorded C3: PX4's post-landing failsafe Hold; its HEARTBEAT can come before the extended
    state that says "on ground". Within GROUND_M of the ground it is PX4's own business."""
    streams, mon, faults = flying()
    mon.expect({"RETURN_TO_LAUNCH", "LAND"})
    heartbeat(streams, True, "RETURN_TO_LAUNCH")
    streams.telem.position = GeoPoint(1.0, 2.0, 0.3)  # touching down, in_air still True
    heartbeat(streams, True, "HOLD")
    assert mon.fault is None and faults == []
    streams.telem.position = GeoPoint(1.0, 2.0, 20.0)  # the same switch in the air is a takeover
    heartbeat(streams, True, "POSCTL")
    assert isinstance(mon.fault, VehicleModeTakeover)
