"""Pre-flight checks before arming: is the vehicle near the search area, and does the flight fit
the battery? Pure functions of the mission, the grid and the vehicle's telemetry.

The flight-time model is PX4's multicopter in HOLD/reposition (the model sitl-lite and SimVehicle
fly): every leg starts and ends at rest (the vehicle stops over each cell to look), accelerating
at MPC_ACC_HOR to the mission speed; take-off climbs at MPC_TKO_SPEED; RTL flies home at the
mission speed and lands at MPC_Z_VEL_MAX_DN (MPC_LAND_SPEED for the last metres). The return is
sized for the farthest corner of the area, since where the budget ends is not known beforehand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from onboard.config import MissionConfig
from onboard.core.grid import GeoGrid

ACCEL_M_S2 = 3.0  # PX4 MPC_ACC_HOR default
CLIMB_M_S = 2.0  # PX4 take-off climb, as recorded (MPC_TKO_SPEED)
DESCENT_M_S, LAND_M_S, LAND_SLOW_BELOW_M = 1.5, 0.7, 3.0  # MPC_Z_VEL_MAX_DN, MPC_LAND_SPEED
LEG_OVERHEAD_S = 1.0  # settling under the sensing speed, sensing, planning, command round trips
GROUND_S = 10.0  # wait for health, fence check, arming


def leg_time_s(length_m: float, speed_m_s: float, accel_m_s2: float = ACCEL_M_S2) -> float:
    """Time of a rest-to-rest leg with a trapezoidal (or, if short, triangular) speed profile."""
    if length_m <= 0:
        return 0.0
    if length_m >= speed_m_s**2 / accel_m_s2:
        return length_m / speed_m_s + speed_m_s / accel_m_s2
    return 2.0 * math.sqrt(length_m / accel_m_s2)


def landing_time_s(altitude_m: float) -> float:
    fast = max(0.0, altitude_m - LAND_SLOW_BELOW_M)
    return fast / DESCENT_M_S + min(altitude_m, LAND_SLOW_BELOW_M) / LAND_M_S


@dataclass(frozen=True)
class FlightEstimate:
    budget: int
    takeoff_s: float
    transit_s: float
    legs_s: float
    return_s: float
    landing_s: float

    @property
    def total_s(self) -> float:
        return GROUND_S + self.takeoff_s + self.transit_s + self.legs_s + self.return_s + self.landing_s


def cell_step_m(grid: GeoGrid, connectivity: int) -> float:
    """Length of one move (the diagonal where the planner may move diagonally)."""
    w, h = grid.size_m()
    step = max(w, h) / grid.n
    return step * math.sqrt(2.0) if connectivity == 8 else step


def estimate_flight(
    cfg: MissionConfig,
    grid: GeoGrid,
    start_cell: tuple[int, int],
    connectivity: int,
    vehicle: tuple[float, float],
    home: tuple[float, float],
    budget: int,
) -> FlightEstimate:
    f = cfg.flight
    start = grid.cell_to_latlon(start_cell)
    corners = grid.bounds.polygon()
    farthest = max(grid.distance_m(home, c) for c in corners)
    return FlightEstimate(
        budget=budget,
        takeoff_s=f.altitude_m / CLIMB_M_S,
        transit_s=leg_time_s(grid.distance_m(vehicle, start), f.speed_m_s),
        legs_s=budget * (leg_time_s(cell_step_m(grid, connectivity), f.speed_m_s) + LEG_OVERHEAD_S),
        return_s=leg_time_s(farthest, f.speed_m_s),
        landing_s=landing_time_s(f.altitude_m),
    )


def usable_flight_s(cfg: MissionConfig, battery_pct: float | None) -> float:
    """Flight seconds from the charge at start down to the reserve, at flight.endurance_min."""
    charge = 100.0 if battery_pct is None else battery_pct
    usable = max(0.0, charge - cfg.safety.battery_reserve_pct) / 100.0
    return usable * cfg.flight.endurance_min * 60.0


def max_budget(
    cfg: MissionConfig,
    grid: GeoGrid,
    start_cell: tuple[int, int],
    connectivity: int,
    vehicle: tuple[float, float],
    home: tuple[float, float],
    battery_pct: float | None,
) -> int:
    """The largest budget whose estimated flight fits the usable battery (0 if none does)."""
    one = estimate_flight(cfg, grid, start_cell, connectivity, vehicle, home, 1)
    zero = one.total_s - one.legs_s
    per_leg = one.legs_s
    return max(0, int((usable_flight_s(cfg, battery_pct) - zero) // per_leg))


def distance_to_area_m(grid: GeoGrid, point: tuple[float, float]) -> float:
    """Horizontal distance from (lat, lon) to the search area's rectangle (0 inside)."""
    w, h = grid.size_m()
    e, n = grid.latlon_to_local(*point)
    de, dn = max(0.0, abs(e) - w / 2.0), max(0.0, abs(n) - h / 2.0)
    if de == 0.0 and dn == 0.0:
        return 0.0
    if math.hypot(de, dn) < 50_000.0:
        return math.hypot(de, dn)
    # Far away the local projection bends the box: take the geodesic to the nearest corner instead.
    return min(grid.distance_m(point, c) for c in grid.bounds.polygon())


def format_distance(metres: float) -> str:
    return f"{metres / 1000.0:,.1f} km" if metres >= 10_000 else f"{metres:,.0f} m"


def area_problem(
    grid: GeoGrid, max_transit_m: float, vehicle: tuple[float, float] | None, home: tuple[float, float] | None
) -> str | None:
    """Why the vehicle must not arm for this area, or None."""
    for what, point in (("vehicle", vehicle), ("home", home)):
        if point is None:
            continue
        d = distance_to_area_m(grid, point)
        if d > max_transit_m:
            return (
                f"the {what} is {format_distance(d)} from the search area (flight.max_transit_m is "
                f"{format_distance(max_transit_m)}); refusing to arm"
            )
    if vehicle is None:
        return "the vehicle reports no position; refusing to arm"
    return None
