"""Safety pieces without flying: the fence with home and its corridor, and the reaction table."""

from __future__ import annotations

import json

import pytest

from onboard.core.grid import GeoGrid
from onboard.runtime.safety import REACTIONS, Geofence, Reaction, Reason, fault_reason, reaction_for
from onboard.vehicle.base import (
    GeoPoint,
    VehicleError,
    VehicleFailsafe,
    VehicleLinkLost,
    VehicleModeTakeover,
    VehicleWatchdogExpired,
)
from tests.fakes.mission import BOUNDS


def test_fence_grows_to_hold_home_and_the_corridor():
    grid = GeoGrid(BOUNDS)
    fence = Geofence(grid, margin_m=30.0, max_altitude_m=120.0)
    w, h = grid.size_m()
    home = grid.local_to_latlon(w / 2 + 800.0, 0.0)  # 800 m east of the area's east edge
    corridor = grid.local_to_latlon(w / 2 + 400.0, 0.0)
    assert fence.violation(GeoPoint(*home, 60.0)) is not None
    assert fence.violation(GeoPoint(*corridor, 60.0)) is not None
    fence.include(*home)
    assert fence.includes_home
    assert fence.clearance_m(*home) == pytest.approx(30.0, abs=0.5)
    assert fence.violation(GeoPoint(*corridor, 60.0)) is None
    for corner in grid.bounds.polygon():  # the area keeps its margin
        assert fence.clearance_m(*corner) == pytest.approx(30.0, abs=0.5)
    beyond = grid.local_to_latlon(w / 2 + 900.0, 0.0)
    assert "outside the search area and home plus 30 m" in fence.violation(GeoPoint(*beyond, 60.0))
    assert "altitude" in fence.violation(GeoPoint(*grid.bounds.centre, 121.0))
    poly = fence.polygon()
    assert len(poly) >= 5 and all(len(p) == 2 for p in poly)  # a convex hull, as uploaded to PX4


@pytest.mark.parametrize(
    "reason, in_air, reaction",
    [
        (Reason.LOW_BATTERY, True, Reaction.RETURN),
        (Reason.BUDGET_END, True, Reaction.RETURN),
        (Reason.MODE_TAKEOVER, True, Reaction.YIELD),
        (Reason.PX4_FAILSAFE, True, Reaction.YIELD),
        (Reason.WATCHDOG, True, Reaction.HOLD_THEN_RETURN),
        (Reason.LINK_LOST, True, Reaction.HOLD_THEN_RETURN),
        (Reason.GEOFENCE_BREACH, True, Reaction.HOLD_THEN_RETURN),
        (Reason.PLANNER_STALL, True, Reaction.HOLD_THEN_RETURN),
        (Reason.RUNTIME_ERROR, True, Reaction.HOLD_THEN_RETURN),
        (Reason.PREFLIGHT_REFUSED, True, Reaction.DISARM),
        (Reason.PREFLIGHT_REFUSED, False, Reaction.DISARM),
        (Reason.LOW_BATTERY, False, Reaction.DISARM),  # on the ground there is nothing to bring back
        (Reason.WATCHDOG, False, Reaction.DISARM),
    ],
)
def test_reaction_table(reason, in_air, reaction):
    assert reaction_for(reason, in_air) is reaction


def test_every_reason_has_its_row_and_reads_as_its_name():
    assert set(REACTIONS) == set(Reason)  # a new reason is a decision, not a default
    assert Reason("link_lost") is Reason.LINK_LOST and str(Reason.LINK_LOST) == "link_lost"
    assert f"{Reason.GEOFENCE_BLOCK}" == "geofence_block" and json.dumps(Reason.WATCHDOG) == '"watchdog"'
    with pytest.raises(ValueError):
        Reason("safety")


@pytest.mark.parametrize(
    "fault, reason",
    [
        (VehicleWatchdogExpired("starved"), Reason.WATCHDOG),
        (VehicleFailsafe("RTL"), Reason.PX4_FAILSAFE),
        (VehicleModeTakeover("POSCTL"), Reason.MODE_TAKEOVER),
        (VehicleLinkLost("no heartbeat"), Reason.LINK_LOST),
        (VehicleError("refused"), None),  # an ordinary command failure is no sticky verdict
    ],
)
def test_fault_reasons_subclasses_first(fault, reason):
    assert fault_reason(fault) is reason
