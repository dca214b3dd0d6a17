"""Fault and mode monitor for MavsdkVehicle: link loss in flight, PX4 leaving the commanded mode.

Faults are sticky: once PX4 leaves the mode we commanded (failsafe, pilot on the RC) or the link
is lost in flight, every further command raises instead of fighting the pilot or PX4. One way
back: when the link returns and PX4 is still in a mode we commanded or one of its own autonomous
modes (HOLD, RETURN_TO_LAUNCH, LAND - what its link-loss failsafe uses), safety commands (hold,
return, land) go through again, so the application can still bring the vehicle home. Mission
commands (goto) stay refused.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from onboard.vehicle.base import (  # noqa: F401  (VehicleWatchdogExpired re-exported for the adapter)
    VehicleError,
    VehicleFailsafe,
    VehicleLinkLost,
    VehicleModeTakeover,
    VehicleWatchdogExpired,
)
from onboard.vehicle.mavsdk_telemetry import TelemetryStreams

log = logging.getLogger(__name__)
PX4_AUTONOMOUS_MODES = frozenset({"HOLD", "RETURN_TO_LAUNCH", "LAND"})
PX4_FAILSAFE_MODES = frozenset({"RETURN_TO_LAUNCH", "LAND"})  # only PX4 itself picks these unasked
GROUND_M = 1.0  # below this height above home a mode change is PX4's landing business, not a takeover
FAILSAFE_TEXT_S = 3.0  # a "Failsafe activated" STATUSTEXT this recent explains a switch to HOLD too


class FaultMonitor:
    """Watches the telemetry for link loss and mode takeovers; `on_fault(fault)` runs once per fault."""

    def __init__(
        self,
        streams: TelemetryStreams,
        link_timeout_s: float,
        mode_grace_s: float,
        link_settle_s: float,
        on_fault: Callable[[VehicleError], None],
    ) -> None:
        self.streams = streams
        self.link_timeout_s, self.mode_grace_s, self.link_settle_s = (
            link_timeout_s,
            mode_grace_s,
            link_settle_s,
        )
        self.on_fault = on_fault
        self.fault: VehicleError | None = None
        self.expected: frozenset[str] | None = None  # modes PX4 may show after our last command
        self._expected_since = 0.0
        self._expected_seen = False
        self._expected_at_loss: frozenset[str] = frozenset()
        self._regained = False  # link back after a loss: safety commands allowed, modes watched again
        self._connected_since = self.streams.wall()
        self._was_connected = True  # connect() starts connected (first_autopilot saw a heartbeat)

    # ----- expectations -----
    def expect(self, modes: set[str]) -> None:
        """Modes PX4 may show after the command about to be sent. A mode not shown yet gets
        `mode_grace_s` to appear; one PX4 already shows (a goto from HOLD stays in HOLD) counts as
        seen at once, so leaving it right after the command is a takeover without the grace."""
        self.expected = frozenset(modes)
        self._expected_since = self.streams.wall()
        self._expected_seen = self.streams.telem.flight_mode in self.expected

    def on_change(self, kind: str) -> None:
        """Telemetry callback (flight_mode / armed / connection updates)."""
        telem = self.streams.telem
        if kind == "flight_mode":
            self.check_mode()
        elif kind == "armed" and not telem.armed:
            self.expected = None  # on the ground PX4 may show any mode
        elif kind == "connection":
            if telem.connected and not self._was_connected:
                self._connected_since = self.streams.wall()
            self._was_connected = telem.connected
            self.check_link()

    # ----- checks -----
    def link_ok(self) -> bool:
        """Heartbeats for link_settle_s and fresh position: the vehicle answers and its mode is current."""
        telem = self.streams.telem
        settled = self.streams.wall() - self._connected_since >= self.link_settle_s
        return telem.connected and settled and self.streams.position_silent_s() <= self.link_timeout_s

    def check_link(self) -> None:
        telem = self.streams.telem
        silent = self.streams.position_silent_s()
        lost = not telem.connected or silent > self.link_timeout_s
        if not (lost and telem.armed):
            return
        why = "no heartbeat" if not telem.connected else f"no telemetry for {silent:.1f} s"
        if self.fault is None:
            self._expected_at_loss = self.expected or frozenset()
            self.set_fault(VehicleLinkLost(f"link to the vehicle lost in flight ({why}); stopped commanding"))
        elif self._regained:
            self._regained = False
            self.expected = None
            log.error("link to the vehicle lost again (%s)", why)

    def check_mode(self) -> None:
        telem = self.streams.telem
        expected, mode = self.expected, telem.flight_mode
        if expected is None or (self.fault is not None and not self._regained):
            return
        if not telem.armed or not telem.connected:
            return  # without heartbeats the mode is stale: that is link loss, not a takeover
        pos = telem.position
        if not telem.in_air or (pos is not None and pos.rel_alt_m < GROUND_M):
            # On (or at touchdown, within GROUND_M of) the ground - before take-off, landing, PX4's
            # post-landing failsafe Hold - PX4 may show any mode. The HEARTBEAT with that Hold can
            # arrive before the extended state that says "on ground", so altitude decides too.
            return
        if mode in expected:
            self._expected_seen = True
            return
        if self._expected_seen or self.streams.wall() - self._expected_since > self.mode_grace_s:
            self._regained = False
            commanded = "/".join(sorted(expected))
            if mode in PX4_FAILSAFE_MODES or self.streams.failsafe_text_age_s() < FAILSAFE_TEXT_S:
                self.set_fault(
                    VehicleFailsafe(
                        f"PX4 failsafe switched to {mode} (commanded {commanded}){self.streams.last_text()}; "
                        "stopped commanding"
                    )
                )
                return
            self.set_fault(
                VehicleModeTakeover(
                    f"PX4 switched to {mode} (commanded {commanded}): pilot takeover; stopped commanding"
                )
            )

    def set_fault(self, fault: VehicleError) -> None:
        self.fault = fault
        self.expected = None
        log.error("%s", fault)
        self.on_fault(fault)

    def guard(self, safety_command: bool = False) -> None:
        """Raise the sticky fault, if any (a copy, so each caller gets its own traceback)."""
        fault = self.fault
        if fault is None or safety_command and self._regained:
            return
        if safety_command and isinstance(fault, VehicleWatchdogExpired):
            return  # the application woke up and wants to hold / return / land: let it
        if safety_command and isinstance(fault, VehicleLinkLost) and self.link_ok():
            mode = self.streams.telem.flight_mode
            if mode in self._expected_at_loss | PX4_AUTONOMOUS_MODES:
                self._regained = True
                log.warning("link to the vehicle regained (PX4 in %s): safety commands allowed again", mode)
                return
            self.set_fault(
                VehicleModeTakeover(
                    f"link regained with PX4 in {mode} (failsafe or pilot takeover); stopped commanding"
                )
            )
            fault = self.fault
        assert fault is not None  # set_fault just set it
        raise type(fault)(str(fault))
