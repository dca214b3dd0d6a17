"""Every loop period and poll of the runtime and the vehicle adapters, in one place.

Each periodic loop keeps its period with an `onboard.clock.Ticker` (a rate keeper: fixed
deadlines, lag measured); the polls below are the waits between checks of a condition. "clock"
seconds are the mission clock's (simulated and sped up with a simulated vehicle), "wall" seconds
real time: compute budgets, MAVLink timeouts and the stall watchdog are wall time.
"""

from __future__ import annotations

# mission loop (onboard.runtime.flight_ops)
ARRIVAL_POLL_MIN_S = 0.25  # clock seconds between arrival checks near the target ...
ARRIVAL_POLL_MAX_S = 2.0  # ... and at most this far from it
LANDING_POLL_S = 1.0  # clock seconds between checks while PX4 returns and lands on its own
RTL_RETRY_S = 1.0  # clock seconds between RTL attempts while the link is down ...
RTL_RETRY_FOR_S = 60.0  # ... for this long (PX4's failsafe acts too)
COMMAND_PROMISE_S = 15.0  # wall seconds a vehicle command may take (MAVSDK retries, then our timeout)

# periodic tasks of the runtime
WATCH_PERIOD_S = 0.5  # clock seconds between telemetry samples (onboard.runtime.safety.TelemetryWatch)
FEED_PERIOD_S = 0.25  # wall seconds between watchdog feeds (onboard.runtime.liveness)
LAG_INTERVAL_S = 0.005  # wall seconds the loop-lag probe sleeps (onboard.runtime.lag)

# vehicle adapters
MAVSDK_POLL_S = 0.05  # wall seconds: MavsdkVehicle's fault monitor and its waits for a state
STALL_WATCHDOG_PERIOD_S = 0.05  # wall seconds between the stall watchdog thread's checks
GCS_TICK_S = 0.05  # wall seconds the ground-station thread waits for its queue when nothing wakes it
SIM_VEHICLE_POLL_S = 0.25  # clock seconds between SimVehicle's checks while waiting for take-off
# (the offboard carrot's cadence is MavsdkVehicleConfig.offboard_rate_hz; sitl-lite, the test vehicle,
# keeps its own simulation tick)
