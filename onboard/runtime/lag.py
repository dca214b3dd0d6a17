"""Loop-lag monitor: how long the asyncio loop was blocked, measured on the real clock.

A task sleeps a fixed short interval and measures how late it wakes up. Any stretch in which
the loop ran something without yielding (a slow callback, GIL contention with the TTA worker)
shows up as overshoot. It always uses real time, whatever Clock the mission runs on, because a
blocked loop is a real-time problem (telemetry and commands stall).

For the worst samples it also records the CPU time the loop thread and the whole process used
in that stretch, which tells the causes apart: loop CPU ~ lag means our own code blocked;
process CPU ~ lag with little loop CPU means another of our threads held the GIL; both far below
the lag means the OS ran other processes (a shared or overloaded machine). `loop_cpu_max_ms`
is the most CPU the loop thread used within one interval over the whole run: the longest
stretch our own loop code blocked, whatever the machine's load.
"""

from __future__ import annotations

import time
from typing import Any

from onboard.clock import RealClock
from onboard.periods import LAG_INTERVAL_S as INTERVAL_S

WORST_KEPT = 5


class LoopLagMonitor:
    def __init__(self, interval_s: float = INTERVAL_S) -> None:
        self.interval_s = interval_s
        self.max_lag_s = 0.0
        self.samples = 0
        self.over_50ms = 0
        self.max_loop_cpu_s = 0.0  # most CPU the loop thread itself used within one interval
        self._sum = 0.0
        self._clock = RealClock()
        self.worst: list[tuple[float, float, float, float]] = []  # lag, wall, loop cpu, process cpu

    async def run(self) -> None:
        while True:
            t0, c0, p0 = time.perf_counter(), time.thread_time(), time.process_time()
            await self._clock.sleep(self.interval_s)
            lag = max(0.0, time.perf_counter() - t0 - self.interval_s)
            loop_cpu = time.thread_time() - c0
            self.max_loop_cpu_s = max(self.max_loop_cpu_s, loop_cpu)
            self.samples += 1
            self._sum += lag
            self.max_lag_s = max(self.max_lag_s, lag)
            self.over_50ms += lag > 0.05
            if len(self.worst) < WORST_KEPT or lag > self.worst[-1][0]:
                sample = (lag, time.time(), loop_cpu, time.process_time() - p0)
                self.worst = sorted([*self.worst, sample], reverse=True)[:WORST_KEPT]

    @property
    def mean_lag_s(self) -> float:
        return self._sum / self.samples if self.samples else 0.0

    def report(self) -> dict[str, Any]:
        return {
            "loop_lag_max_ms": round(1000.0 * self.max_lag_s, 3),
            "loop_lag_mean_ms": round(1000.0 * self.mean_lag_s, 3),
            "loop_lag_samples": self.samples,
            "loop_lag_over_50ms": self.over_50ms,
            "loop_cpu_max_ms": round(1000.0 * self.max_loop_cpu_s, 3),
            "loop_lag_worst": [
                {
                    "ms": round(1000 * lag, 3),
                    "wall": round(t, 4),
                    "loop_cpu_ms": round(1000 * c, 3),
                    "process_cpu_ms": round(1000 * p, 3),
                }
                for lag, t, c, p in self.worst
            ],
        }
