"""PacedSimClock: simulated time for a sped-up SimVehicle that never runs away during stalls.

`onboard.clock.SimClock` derives simulated time from wall time, so at a speed-up of S every
millisecond the process is not scheduled (a loaded machine, GIL contention with the TTA worker)
becomes S milliseconds in which the simulated drone hovers and drains its battery: at S=50 a
100 ms hiccup per step costs 5 simulated seconds per step. Here simulated time advances only
when a sleeping task wakes, and only to that task's own deadline; the sleeps themselves are
paced at 1/S of real time. Time spent computing between sleeps is therefore free in simulated
time (as it nearly is on a real vehicle flying in real time), while real-time budgets (TTA
deadline, planner stall, loop lag) are still measured on the wall clock.
"""

from __future__ import annotations

import asyncio
import math

from onboard.clock import Clock


class PacedSimClock(Clock):
    def __init__(self, speedup: float = 50.0, start: float = 0.0) -> None:
        if not (speedup > 0 and math.isfinite(speedup)):
            raise ValueError(f"speedup must be a finite number > 0, got {speedup}")
        self.speedup = speedup
        self._t = float(start)

    def now(self) -> float:
        return self._t

    async def sleep(self, seconds: float) -> None:
        seconds = max(0.0, seconds)
        deadline = self._t + seconds
        await asyncio.sleep(seconds / self.speedup)
        self._t = max(self._t, deadline)
